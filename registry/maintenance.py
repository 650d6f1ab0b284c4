"""Registry upkeep: verify every model (blob digest, signature, record), garbage-collect unreferenced
blobs, and export a model with what a unit needs to check it."""

from __future__ import annotations

import sqlite3
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
from pydantic import BaseModel, ConfigDict, computed_field

from registry import audit, db
from registry.db import ModelRow, utc_now
from registry.errors import IntegrityError, ManifestError, RegistryError, SignatureError
from registry.fsutil import atomic_write_bytes
from registry.manifest import Manifest, load_manifest, manifest_json
from registry.policy import gate_state
from registry.refs import ModelRef
from registry.signing import verify_manifest_signature, verify_signed_artifact
from registry.store import BlobStore

if TYPE_CHECKING:
    from registry.api import Registry

STALE_TEMP_AGE_S = 3600.0


class Problem(BaseModel):
    """One thing wrong with one model version: which (`ref`), what part, and what exactly."""

    model_config = ConfigDict(frozen=True)

    ref: str
    what: Literal["manifest", "record", "signature", "blob", "audit"]
    detail: str


class VerifyReport(BaseModel):
    """The result of `verify`: how many model versions were checked, and every problem found."""

    checked: int
    problems: list[Problem]
    events: int = 0
    unchained_events: int = 0

    @computed_field  # type: ignore[prop-decorator]
    @property
    def ok(self) -> bool:
        """True when no problem was found."""
        return not self.problems


class GcReport(BaseModel):
    """The result of `gc`: unreferenced blobs removed (or that would be, in a dry run)."""

    dry_run: bool
    removed: list[str]
    bytes_freed: int
    kept: int
    temp_removed: int


class ExportResult(BaseModel):
    """The files `export` wrote: the artifact, its manifest, and the public key that verifies it."""

    ref: str
    artifact: Path
    manifest: Path
    public_key: Path
    gate: Literal["accepted", "rejected", "missing"] = "missing"


def _record_mismatches(row: ModelRow, manifest: Manifest) -> list[str]:
    """Return the fields where a database row disagrees with the manifest it stores."""
    pairs = {"name": (row.name, manifest.name), "version": (row.version, manifest.version),
             "kind": (row.kind, manifest.kind), "serial": (row.serial, manifest.serial),
             "artifact sha256": (row.artifact_sha256, manifest.artifact.sha256),
             "artifact size": (row.artifact_size, manifest.artifact.size)}
    return [f"{field}: record says {a!r}, manifest says {b!r}" for field, (a, b) in pairs.items() if a != b]


def check_model(row: ModelRow, store: BlobStore, trusted: dict[str, Ed25519PublicKey],
                blob_cache: dict[tuple[str, int], str | None]) -> list[Problem]:
    """Check one model version: manifest readable, record consistent, signature valid, blob intact."""
    ref = f"{row.name}:{row.version}"
    problems: list[Problem] = []
    try:
        manifest: Manifest | None = load_manifest(row.manifest_json)
    except ManifestError as exc:
        manifest = None
        problems.append(Problem(ref=ref, what="manifest", detail=str(exc)))
    if manifest is not None:
        problems += [Problem(ref=ref, what="record", detail=d) for d in _record_mismatches(row, manifest)]
        try:
            verify_manifest_signature(manifest, trusted)
        except SignatureError as exc:
            problems.append(Problem(ref=ref, what="signature", detail=str(exc)))
    key = (row.artifact_sha256, row.artifact_size)
    if key not in blob_cache:
        try:
            store.check(*key)
            blob_cache[key] = None
        except RegistryError as exc:
            blob_cache[key] = str(exc)
    if blob_cache[key] is not None:
        problems.append(Problem(ref=ref, what="blob", detail=str(blob_cache[key])))
    return problems


def _rows_named(conn: sqlite3.Connection, refs: Sequence[ModelRef]) -> list[ModelRow]:
    """The rows the references name: `NAME` is every version of it, `NAME:V` and `NAME@A` one each."""
    rows: dict[tuple[str, int], ModelRow] = {}
    for ref in refs:
        if ref.version is None and ref.alias is None:
            db.resolve_row(conn, ref)  # NotFoundError (with suggestions) for an unknown name
            found = [r for r in db.list_models(conn, ref.name) if r.name == ref.name]
        else:
            found = [db.resolve_row(conn, ref)]
        rows.update({(r.name, r.version): r for r in found})
    return list(rows.values())


def verify_models(registry: Registry, refs: Sequence[ModelRef] | None = None) -> VerifyReport:
    """Check model versions (every one, or those `refs` name) against digest, signature and record,
    and the whole audit log: its hash chain and its agreement with the models and aliases."""
    trusted = registry.keys.trusted_keys()
    with registry.db.read() as conn:
        rows = db.list_models(conn) if refs is None else _rows_named(conn, refs)
        events, legacy, chain = audit.check_audit_log(conn, trusted)
        records = audit.check_records(conn)
    cache: dict[tuple[str, int], str | None] = {}
    problems = [p for row in rows for p in check_model(row, registry.store, trusted, cache)]
    problems += [Problem(ref="audit log", what="audit", detail=d) for d in chain + records]
    return VerifyReport(checked=len(rows), problems=problems, events=events, unchained_events=legacy)


def collect_garbage(registry: Registry, *, dry_run: bool, actor: str,
                    temp_older_than_s: float = STALE_TEMP_AGE_S) -> GcReport:
    """Remove blobs no model version references (never a referenced one), and stale temp files.

    Runs inside the database's write transaction, so no publish can commit a reference to a blob
    while it is being removed (publish re-checks its blob after taking the same lock).
    """
    with registry.db.write() as conn:
        referenced = db.referenced_digests(conn)
        removed, freed, kept = [], 0, 0
        for digest in list(registry.store.digests()):
            if digest in referenced:
                kept += 1
                continue
            freed += registry.store.size(digest) or 0
            removed.append(digest)
            if not dry_run:
                registry.store.delete(digest)
        temp_removed = 0 if dry_run else registry.store.remove_stale_temp(temp_older_than_s)
        if removed and not dry_run:
            db.log_event(conn, at=utc_now(), actor=actor, action="gc",
                         reason=f"removed {len(removed)} unreferenced blob(s), {freed} bytes",
                         signer=registry.event_signer())
    return GcReport(dry_run=dry_run, removed=removed, bytes_freed=freed, kept=kept, temp_removed=temp_removed)


def export_stem(manifest: Manifest) -> str:
    """Return the file-name stem of an exported model: `unit/SN` version 3 -> `unit-SN-v3`."""
    return f"{manifest.name.replace('/', '-')}-v{manifest.version}"


def export_model(registry: Registry, ref: ModelRef, directory: Path) -> ExportResult:
    """Write a model's artifact, manifest and public key to a directory, after verifying all three."""
    manifest = registry.resolve(ref)
    if manifest.signature is None:
        raise SignatureError(f"manifest {manifest.ref} is not signed; refusing to export it")
    public_pem = registry.keys.trusted_key_pem(manifest.signature.key_id)
    data = registry.store.read_verified(manifest.artifact.sha256)
    verify_signed_artifact(data, manifest, public_pem)
    stem = export_stem(manifest)
    directory.mkdir(parents=True, exist_ok=True)
    result = ExportResult(ref=manifest.ref, artifact=directory / f"{stem}.onnx",
                          manifest=directory / f"{stem}.manifest.json",
                          public_key=directory / f"registry-{manifest.signature.key_id}.pub",
                          gate=gate_state(manifest))
    atomic_write_bytes(result.artifact, data)
    atomic_write_bytes(result.manifest, (manifest_json(manifest, indent=2) + "\n").encode("utf-8"))
    atomic_write_bytes(result.public_key, public_pem)
    return result


def verify_export(artifact: Path, manifest: Path, public_key: Path) -> Manifest:
    """The unit-side check of exported files: IntegrityError or SignatureError if anything is off."""
    try:
        return verify_signed_artifact(artifact.read_bytes(), manifest.read_bytes(), public_key.read_bytes())
    except FileNotFoundError as exc:
        raise IntegrityError(f"exported file missing: {exc.filename}") from None
