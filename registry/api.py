"""The registry's Python API, used by the fleet service and the `fleet registry` CLI.

A `Registry` lives in one directory (`HOME/registry`): `registry.sqlite` (metadata), blobs (local
directory or the object store named in `config.toml`), and `keys/` (the Ed25519 key pair).

    reg = Registry.open_home(None)                       # --home / FLEET_HOME / user data dir
    m = reg.publish(Path("model.onnx"), name="unit/UR5-0042", kind="unit", serial="UR5-0042", extra=…)
    reg.set_alias(m.ref, "candidate", reason="passed gates")
    data = reg.read_artifact("unit/UR5-0042@candidate")  # bytes, checked against the sha256
"""

from __future__ import annotations

import getpass
import importlib.metadata as md
import os
import platform
import sqlite3
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from pydantic import BaseModel, ConfigDict, ValidationError

from registry import db
from registry.artifact import checked_contract, inspect_onnx
from registry.config import load_config, open_blob_store
from registry.db import AuditEvent, MetadataDB, ModelRow, Signer, utc_now
from registry.diff import ManifestDiff, diff_manifests
from registry.errors import (
    AliasHistoryError,
    DuplicateArtifactError,
    InvalidReferenceError,
    ManifestError,
    NotFoundError,
    RegistryMissingError,
    StorageError,
)
from registry.home import registry_root, resolve_home
from registry.maintenance import (
    ExportResult,
    GcReport,
    VerifyReport,
    collect_garbage,
    export_model,
    verify_models,
)
from registry.manifest import (
    ArtifactRef,
    Manifest,
    ManifestExtra,
    ModelKind,
    check_kind,
    describe_validation_error,
    load_manifest,
    manifest_json,
)
from registry.policy import ReleasePolicy, check_promotion, load_policy
from registry.refs import ModelRef, check_alias, check_name, parse_alias_ref, parse_ref
from registry.signing import KeyInfo, KeyStore, sign_bytes, sign_manifest
from registry.store import BlobInfo, BlobStore


def default_actor() -> str:
    """Return who is acting, for the audit log: the operating-system user name."""
    try:
        return getpass.getuser()
    except (OSError, KeyError):
        return f"uid-{os.getuid()}" if hasattr(os, "getuid") else "unknown"


def publisher_software() -> dict[str, str]:
    """Return the versions of the software doing the publishing (the training side may add its own)."""
    versions = {"python": platform.python_version()}
    for package in ("cobot-fleet", "pydantic", "cryptography"):
        try:
            versions[package] = md.version(package)
        except md.PackageNotFoundError:
            versions[package] = "not installed"
    return versions


class ModelSummary(BaseModel):
    """One row of `fleet registry list`: a model version and the aliases pointing at it."""

    model_config = ConfigDict(frozen=True)

    name: str
    version: int
    kind: str
    serial: str | None
    sha256: str
    size: int
    published_at: str
    published_by: str
    aliases: list[str]


def _as_ref(ref: str | ModelRef) -> ModelRef:
    return ref if isinstance(ref, ModelRef) else parse_ref(ref)


def _alias_stack(moves: list[AuditEvent]) -> list[int]:
    """Replay an alias's moves into the stack of targets a rollback walks back through."""
    stack: list[int] = []
    for move in moves:
        if move.action in ("set_alias", "override") and move.to_version is not None:
            stack.append(move.to_version)
        elif move.action == "rollback" and stack:
            stack.pop()
    return stack


class Registry:
    """Versioned, signed model store: publish, resolve, aliases with history, verify, gc, export."""

    def __init__(self, root: Path, *, blob_store: BlobStore | None = None, create: bool = True,
                 policy: Path | ReleasePolicy | None = None) -> None:
        self.root = Path(root)
        if not create and not (self.root / db.DB_FILE).is_file():
            raise RegistryMissingError(
                f"no registry at {self.root} (nothing was created): check --home / FLEET_HOME, "
                "or run `fleet registry keygen` there to start one")
        self.policy = policy if isinstance(policy, ReleasePolicy) else load_policy(policy, self.root)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StorageError(f"cannot create the registry directory {self.root}: {exc.strerror}") from None
        if blob_store is None:
            blob_store = open_blob_store(load_config(self.root), self.root)
        self.store = blob_store
        self.db = MetadataDB(self.root / db.DB_FILE)
        self.keys = KeyStore(self.root / "keys")

    @classmethod
    def open_home(cls, home: Path | None = None, *, create: bool = True) -> Registry:
        """Open the registry under a fleet state directory (`--home`, else FLEET_HOME, else default)."""
        return cls(registry_root(resolve_home(home)), create=create)

    def event_signer(self) -> Signer | None:
        """Sign audit events with the registry key (None before a key exists)."""
        if not self.keys.exists():
            return None
        key = self.keys.private_key()
        return lambda payload: sign_bytes(key, payload)

    def close(self) -> None:
        """Close the metadata database."""
        self.db.close()

    def __enter__(self) -> Registry:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def keygen(self, *, force: bool = False, actor: str | None = None) -> KeyInfo:
        """Generate the registry's Ed25519 key pair (rotate with force=True); logged in the audit log."""
        info = self.keys.generate(force=force)
        with self.db.write() as conn:
            reason = f"key {info.key_id}"
            if info.replaced_key_id:
                reason += f" replaces {info.replaced_key_id}"
            db.log_event(conn, at=utc_now(), actor=actor or default_actor(), action="keygen", reason=reason,
                         signer=self.event_signer())
        return info

    def publish(self, artifact: Path | bytes, *, name: str, kind: ModelKind, serial: str | None = None,
                extra: ManifestExtra | None = None, actor: str | None = None) -> Manifest:
        """Store an ONNX artifact, assign the next version of `name`, sign and record its manifest.

        The blob is written first (atomically); the manifest becomes visible only when the metadata
        transaction commits, so a crash in between leaves an unreferenced blob that `gc` removes.
        """
        extra = extra if extra is not None else ManifestExtra()
        _check_identity(name, kind, serial, extra)
        private_key = self.keys.private_key()
        what = str(artifact) if isinstance(artifact, Path) else "the artifact"
        metadata = inspect_onnx(artifact, what)
        contract = checked_contract(metadata, extra, serial, self.policy.rule_for(name).required_metadata, what)
        extra = extra.model_copy(update={"contract": contract})
        with self.db.read() as conn:  # models are never deleted, so a parent checked here stays valid
            self._check_parent(conn, extra)
        blob = self._put(artifact)
        artifact_ref = ArtifactRef(sha256=blob.sha256, size=blob.size,
                                   filename=artifact.name if isinstance(artifact, Path) else None,
                                   onnx_metadata=metadata)
        actor = actor or default_actor()
        with self.db.write() as conn:
            _refuse_duplicate(conn, name, blob.sha256)
            if self.store.size(blob.sha256) != blob.size:  # removed by a gc that ran meanwhile
                self._put(artifact)
            version = db.next_version(conn, name)
            unsigned = _build_manifest(name, kind, serial, version, artifact_ref, extra)
            manifest = sign_manifest(unsigned, private_key)
            now = utc_now()
            db.insert_model(conn, ModelRow(name, version, kind, serial, blob.sha256, blob.size,
                                           manifest_json(manifest), now.isoformat(), actor))
            db.log_event(conn, at=now, actor=actor, action="publish", name=name, to_version=version,
                         reason=f"artifact sha256 {blob.sha256}", signer=self.event_signer())
        return manifest

    def _put(self, artifact: Path | bytes) -> BlobInfo:
        return self.store.put_file(artifact) if isinstance(artifact, Path) else self.store.put_bytes(artifact)

    def _check_parent(self, conn: sqlite3.Connection, extra: ManifestExtra) -> None:
        """Refuse a parent that is not a published baseline."""
        if extra.parent is None:
            return
        row = db.get_model(conn, extra.parent.name, extra.parent.version)
        if row is None:
            raise ManifestError(f"parent {extra.parent.name}:{extra.parent.version} is not in the registry")
        if row.kind != "baseline":
            raise ManifestError(f"parent {extra.parent.name}:{extra.parent.version} is a {row.kind} model, "
                                "not a baseline")

    def resolve(self, ref: str | ModelRef) -> Manifest:
        """Return the manifest a reference names: `NAME` (latest), `NAME@ALIAS` or `NAME:VERSION`."""
        with self.db.read() as conn:
            row = db.resolve_row(conn, _as_ref(ref))
        return load_manifest(row.manifest_json)

    def set_alias(self, target: str | ModelRef, alias: str, *, actor: str | None = None,
                  reason: str = "", override: bool = False) -> AuditEvent | None:
        """Point `NAME@alias` at the version `target` names (`NAME:VERSION` or `NAME@OTHER`), logging who,
        when, from, to, why; return None ("no change") when it already points there.

        The release policy decides: a gated alias needs a passed gate verdict, or `override=True` by an
        actor the policy names, with a reason (logged as an `override` event). PolicyError if not.
        """
        ref = _as_ref(target)
        if ref.version is None and ref.alias is None:
            raise InvalidReferenceError(f"promote names one version: {ref.name}:VERSION or {ref.name}@ALIAS, "
                                        f"not {ref.name} alone (which would silently mean the latest)")
        check_alias(alias)
        actor = actor or default_actor()
        signer = self.event_signer()
        with self.db.write() as conn:
            row = db.resolve_row(conn, ref)
            current = db.get_alias(conn, ref.name, alias)
            if current == row.version:
                return None
            overridden = check_promotion(self.policy, load_manifest(row.manifest_json), alias, actor=actor,
                                         override=override, reason=reason)
            now = utc_now()
            db.put_alias(conn, ref.name, alias, row.version, now)
            return db.log_event(conn, at=now, actor=actor, action="override" if overridden else "set_alias",
                                name=ref.name, alias=alias, from_version=current, to_version=row.version,
                                reason=reason, signer=signer)

    def rollback(self, alias_ref: str | ModelRef, *, actor: str | None = None,
                 reason: str = "") -> AuditEvent:
        """Move `NAME@ALIAS` back to its previous target in its history, and log the rollback."""
        ref = parse_alias_ref(str(alias_ref))
        assert ref.alias is not None
        with self.db.write() as conn:
            moves = db.events(conn, ref.name, ref.alias)
            if not moves:
                raise NotFoundError(f"{ref} has never been set, so there is nothing to roll back")
            stack = _alias_stack(moves)
            if len(stack) < 2:
                raise AliasHistoryError(f"{ref} has no earlier target in its history to roll back to")
            current, previous = stack[-1], stack[-2]
            now = utc_now()
            db.put_alias(conn, ref.name, ref.alias, previous, now)
            return db.log_event(conn, at=now, actor=actor or default_actor(), action="rollback",
                                name=ref.name, alias=ref.alias, from_version=current, to_version=previous,
                                reason=reason, signer=self.event_signer())

    def history(self, ref: str | ModelRef) -> list[AuditEvent]:
        """Return an alias's moves (`NAME@ALIAS`), or every event of a name (`NAME`), oldest first."""
        parsed = _as_ref(ref)
        if parsed.version is not None:
            parsed = ModelRef(parsed.name)
        with self.db.read() as conn:
            found = db.events(conn, parsed.name, parsed.alias)
        if not found:
            raise NotFoundError(f"no history for {parsed}: it has never been set"
                                if parsed.alias else f"no model named {parsed.name!r} in the registry")
        return found

    def audit_log(self) -> list[AuditEvent]:
        """Return the whole audit log (publishes, alias moves, rollbacks, gc, keygen), oldest first."""
        with self.db.read() as conn:
            return db.events(conn)

    def aliases(self, name: str) -> dict[str, int]:
        """Return {alias: version} for one model name."""
        with self.db.read() as conn:
            return {alias: v for (_, alias), v in db.aliases_of(conn, name).items()}

    def list_models(self, prefix: str | None = None) -> list[ModelSummary]:
        """Return every published version (names starting with `prefix`, if given) with its aliases."""
        with self.db.read() as conn:
            rows = db.list_models(conn, prefix)
            aliases = db.aliases_of(conn)
        by_version: dict[tuple[str, int], list[str]] = {}
        for (name, alias), version in aliases.items():
            by_version.setdefault((name, version), []).append(alias)
        return [ModelSummary(name=r.name, version=r.version, kind=r.kind, serial=r.serial,
                             sha256=r.artifact_sha256, size=r.artifact_size, published_at=r.published_at,
                             published_by=r.published_by, aliases=by_version.get((r.name, r.version), []))
                for r in rows]

    def open_artifact(self, ref: str | ModelRef) -> BinaryIO:
        """Open the ONNX artifact a reference names, as a binary stream (not re-hashed)."""
        return self.store.open(self.resolve(ref).artifact.sha256)

    def read_artifact(self, ref: str | ModelRef) -> bytes:
        """Return the ONNX artifact's bytes, checked against the manifest's sha256 (IntegrityError if not)."""
        return self.store.read_verified(self.resolve(ref).artifact.sha256)

    def verify(self, refs: str | ModelRef | Sequence[str | ModelRef] | None = None) -> VerifyReport:
        """Check model versions (all, or those the references name: `NAME` is every version of it)
        against blob digest, signature and record, and the audit log's hash chain."""
        if refs is None:
            return verify_models(self, None)
        items = [refs] if isinstance(refs, str | ModelRef) else list(refs)
        return verify_models(self, [_as_ref(r) for r in items])

    def gc(self, *, dry_run: bool = False, actor: str | None = None) -> GcReport:
        """Remove blobs no model version references; never a referenced one."""
        return collect_garbage(self, dry_run=dry_run, actor=actor or default_actor())

    def export(self, ref: str | ModelRef, directory: Path) -> ExportResult:
        """Write a verified model's ONNX file, manifest JSON and public key into `directory`."""
        return export_model(self, _as_ref(ref), directory)

    def diff(self, a: str | ModelRef, b: str | ModelRef) -> ManifestDiff:
        """Compare two models' manifests: hyper-parameters, datasets, metrics, gate verdicts."""
        return diff_manifests(self.resolve(a), self.resolve(b))

    def public_key_pem(self) -> bytes:
        """Return the registry's current public key (PEM), the one thing a unit needs to verify models."""
        return self.keys.public_key_pem()


def _refuse_duplicate(conn: sqlite3.Connection, name: str, sha256: str) -> None:
    """Refuse to publish bytes that are already a version of `name` (it would look like a new model)."""
    same = [r.version for r in db.list_models(conn, name) if r.name == name and r.artifact_sha256 == sha256]
    if same:
        raise DuplicateArtifactError(f"this file is already {name}:{same[0]} (sha256 {sha256}); not published "
                                     f"again: promote {name}:{same[0]} instead")


def _check_identity(name: str, kind: str, serial: str | None, extra: ManifestExtra) -> None:
    """Refuse a name/kind/serial that disagree with each other or with the extra manifest."""
    for field, given in (("name", name), ("kind", kind), ("serial", serial)):
        stated = getattr(extra, field)
        if stated is not None and stated != given:
            raise ManifestError(f"the extra manifest says {field} {stated!r}, "
                                f"but {given!r} is being published")
    check_name(name)
    try:
        check_kind(name, kind, serial)
    except ValueError as exc:
        raise ManifestError(str(exc)) from None


def _build_manifest(name: str, kind: ModelKind, serial: str | None, version: int, artifact: ArtifactRef,
                    extra: ManifestExtra) -> Manifest:
    """Assemble a manifest from registry-assigned fields and the training side's; normalized for signing."""
    training = extra.model_dump(exclude={"name", "kind", "serial", "created_at", "schema_version"})
    fields = dict(training, name=name, kind=kind, serial=serial, version=version,
                  artifact=artifact.model_dump(), created_at=extra.created_at or utc_now(),
                  software={**publisher_software(), **extra.software})
    try:
        manifest = Manifest.model_validate(fields)
    except ValidationError as exc:
        problems = describe_validation_error(exc)
        raise ManifestError(f"manifest for {name}:{version} is not valid: {problems}") from None
    return load_manifest(manifest_json(manifest))
