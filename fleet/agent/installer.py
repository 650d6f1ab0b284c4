"""The unit's model installer: verify a signed model offer, install it atomically, keep the previous one.

State under the agent's `--state DIR`:

    models/{version}/model.onnx, manifest.json   one folder per installed version (current, previous)
    current.json                                  the pointer: {current, previous} versions
    installed.json                                history of installs and rollbacks, oldest first

An offer is installed only after every check passed: the registry manifest parses, is signed by a
trusted Ed25519 key, names the artifact's sha256 and size, is a unit model for this unit's serial,
is newer than the current model (older ones go back only through `rollback`), and the artifact is a
loadable single-file ONNX whose metadata is the one the registry recorded at publication. The
version folder is written under a temporary name, fsynced and renamed; then the pointer file is
replaced (tmp + fsync + rename). A crash at any step leaves either the old or the new model
current, never half of one; leftovers of an interrupted install are removed on the next start.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pipelines.atomic import write_text_atomic
from registry.errors import ManifestError, SignatureError, SigningKeyError
from registry.manifest import Manifest, load_manifest
from registry.signing import key_id, load_public_key, verify_manifest_signature

MODELS_DIR = "models"
MODEL_FILE = "model.onnx"
MANIFEST_FILE = "manifest.json"
POINTER_FILE = "current.json"
HISTORY_FILE = "installed.json"
_STAGING_PREFIX = ".staging-"

#: Every code an InstallRefused carries.
REFUSAL_CODES = ("bad_manifest", "unsigned", "untrusted_key", "signature", "checksum", "wrong_serial",
                 "older_version", "version_conflict", "not_onnx", "metadata_mismatch", "no_previous",
                 "bad_state")


class InstallRefused(Exception):
    """A model offer (or a rollback) the installer refused; the model that was current stays current."""

    def __init__(self, code: str, reason: str) -> None:
        super().__init__(f"{code}: {reason}")
        self.code = code
        self.reason = reason


class _Versioned(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_version: Literal[1] = 1


class InstalledModel(_Versioned):
    """One model version installed on the unit: its identity and where its files are."""

    name: str = Field(description="registry name, 'unit/{serial}'")
    version: int = Field(ge=1)
    serial: str | None
    sha256: str = Field(description="sha256 of model.onnx, lower-case hex")
    size: int = Field(ge=0, description="bytes of model.onnx")
    key_id: str = Field(description="id of the trusted key the manifest was signed with")
    model_dir: Path

    @property
    def model_path(self) -> Path:
        """Path of the installed ONNX artifact."""
        return self.model_dir / MODEL_FILE

    def manifest(self) -> Manifest:
        """Return the signed registry manifest stored beside the artifact."""
        return load_manifest((self.model_dir / MANIFEST_FILE).read_text(encoding="utf-8"))


class Pointer(_Versioned):
    """The content of current.json: which version is active and which one a rollback returns to."""

    current: int = Field(ge=1)
    previous: int | None = Field(default=None, ge=1)
    updated_at: datetime


class HistoryEvent(_Versioned):
    """One line of installed.json: an install or a rollback, when, from which version to which."""

    action: Literal["install", "rollback"]
    version: int
    from_version: int | None
    sha256: str
    at: datetime


class History(_Versioned):
    """installed.json: every install and rollback on this unit, oldest first."""

    events: list[HistoryEvent] = Field(default_factory=list)


def load_trusted_keys(source: Mapping[str, Ed25519PublicKey] | str | Path) -> dict[str, Ed25519PublicKey]:
    """Return trusted public keys by key id from a mapping, a PEM file, or a folder of `*.pub` PEM files."""
    if isinstance(source, Mapping):
        return dict(source)
    path = Path(source)
    files = sorted(path.glob("*.pub")) if path.is_dir() else [path]
    try:
        keys = [load_public_key(f.read_bytes()) for f in files]
    except (OSError, SigningKeyError) as exc:
        raise ValueError(f"cannot read trusted keys from {path}: {exc}") from None
    if not keys:
        raise ValueError(f"no trusted public keys (*.pub) in {path}")
    return {key_id(k): k for k in keys}


def _now() -> datetime:
    return datetime.now(UTC)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_synced(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


class ModelInstaller:
    """Installs signed unit models into a state folder; `current()`, `install()`, `rollback()`.

    `trusted_keys`: key id → Ed25519 public key, or a PEM file / folder of them (the registry's
    `keys/trusted/`). `serial`: this unit's serial; a model for another unit is refused (None: not
    checked). `allow_downgrade`: accept an offer older than the current model (default: refused).
    """

    def __init__(self, state_dir: str | Path, trusted_keys: Mapping[str, Ed25519PublicKey] | str | Path, *,
                 serial: str | None = None, allow_downgrade: bool = False) -> None:
        self.state_dir = Path(state_dir)
        self.trusted_keys = load_trusted_keys(trusted_keys)
        self.serial = serial
        self.allow_downgrade = allow_downgrade
        self.models_dir.mkdir(parents=True, exist_ok=True)
        self._remove_staging()

    @property
    def models_dir(self) -> Path:
        """Folder holding one sub-folder per installed version."""
        return self.state_dir / MODELS_DIR

    def _remove_staging(self) -> None:
        for leftover in self.models_dir.glob(f"{_STAGING_PREFIX}*"):
            shutil.rmtree(leftover, ignore_errors=True)

    # ---- reading state -------------------------------------------------------------------------

    def pointer(self) -> Pointer | None:
        """Return current.json, or None before the first install; InstallRefused('bad_state') if unreadable."""
        path = self.state_dir / POINTER_FILE
        if not path.exists():
            return None
        try:
            return Pointer.model_validate_json(path.read_text(encoding="utf-8"))
        except (OSError, ValidationError) as exc:
            raise InstallRefused("bad_state", f"{path} is not a readable model pointer: {exc}") from None

    def installed(self, version: int) -> InstalledModel:
        """Return the installed model of `version` from its folder's manifest."""
        folder = self.models_dir / str(version)
        try:
            manifest = load_manifest((folder / MANIFEST_FILE).read_text(encoding="utf-8"))
        except (OSError, ManifestError) as exc:
            raise InstallRefused("bad_state", f"installed model {version} in {folder} is unreadable: {exc}") from None
        return _installed(manifest, folder)

    def current(self) -> InstalledModel | None:
        """Return the active model, or None when nothing is installed yet."""
        pointer = self.pointer()
        return None if pointer is None else self.installed(pointer.current)

    def previous(self) -> InstalledModel | None:
        """Return the model a rollback would activate, or None."""
        pointer = self.pointer()
        return None if pointer is None or pointer.previous is None else self.installed(pointer.previous)

    def history(self) -> list[HistoryEvent]:
        """Return installed.json's events, oldest first (empty before the first install)."""
        path = self.state_dir / HISTORY_FILE
        if not path.exists():
            return []
        return History.model_validate_json(path.read_text(encoding="utf-8")).events

    # ---- changing state ------------------------------------------------------------------------

    def install(self, artifact: bytes, manifest_json: str | bytes) -> InstalledModel:
        """Verify a model offer (artifact bytes + signed registry manifest) and make it the current model.

        Raises InstallRefused(code, reason) with a code from REFUSAL_CODES; the current model stays.
        Offering the version that is already current returns it unchanged (offers may repeat).
        """
        manifest = self.verify(artifact, manifest_json)
        pointer = self.pointer()
        if pointer is not None and pointer.current == manifest.version:
            return self.installed(manifest.version)
        folder = self._store(artifact, manifest)
        installed = _installed(manifest, folder)
        self._switch(manifest.version, None if pointer is None else pointer.current)
        self._record("install", manifest.version, None if pointer is None else pointer.current, installed.sha256)
        self._prune()
        return installed

    def rollback(self) -> InstalledModel:
        """Make the previous model current again (the one replaced by the last install)."""
        pointer = self.pointer()
        if pointer is None or pointer.previous is None:
            raise InstallRefused("no_previous", "there is no previous model to roll back to")
        target = self.installed(pointer.previous)
        self._switch(target.version, None)
        self._record("rollback", target.version, pointer.current, target.sha256)
        return target

    def verify(self, artifact: bytes, manifest_json: str | bytes) -> Manifest:
        """Run every check of an offer without installing it; return its manifest or raise InstallRefused."""
        manifest = self._verified_manifest(artifact, manifest_json)
        self._check_unit(manifest)
        self._check_version(manifest)
        _check_onnx(artifact, manifest, self.models_dir)
        return manifest

    def _verified_manifest(self, artifact: bytes, manifest_json: str | bytes) -> Manifest:
        try:
            manifest = load_manifest(manifest_json)
        except ManifestError as exc:
            raise InstallRefused("bad_manifest", str(exc)) from None
        if manifest.signature is None:
            raise InstallRefused("unsigned", f"manifest {manifest.ref} carries no signature")
        if manifest.signature.key_id not in self.trusted_keys:
            trusted = ", ".join(sorted(self.trusted_keys)) or "none"
            raise InstallRefused("untrusted_key", f"manifest {manifest.ref} is signed by key "
                                 f"{manifest.signature.key_id}, not a trusted one (trusted: {trusted})")
        try:
            verify_manifest_signature(manifest, self.trusted_keys)
        except SignatureError as exc:
            raise InstallRefused("signature", str(exc)) from None
        digest = hashlib.sha256(artifact).hexdigest()
        if digest != manifest.artifact.sha256 or len(artifact) != manifest.artifact.size:
            raise InstallRefused("checksum", f"artifact sha256 {digest} ({len(artifact)} bytes) does not match "
                                 f"the manifest's {manifest.artifact.sha256} ({manifest.artifact.size} bytes)")
        return manifest

    def _check_unit(self, manifest: Manifest) -> None:
        if manifest.kind != "unit":
            raise InstallRefused("wrong_serial", f"{manifest.ref} is a {manifest.kind} model, not a unit model")
        if self.serial is not None and manifest.serial != self.serial:
            raise InstallRefused("wrong_serial", f"{manifest.ref} is for unit {manifest.serial}, "
                                 f"this unit is {self.serial}")

    def _check_version(self, manifest: Manifest) -> None:
        pointer = self.pointer()
        existing = self.models_dir / str(manifest.version)
        if existing.exists():
            held = self.installed(manifest.version)
            if held.sha256 != manifest.artifact.sha256 or held.name != manifest.name:
                raise InstallRefused("version_conflict", f"version {manifest.version} is installed as {held.name} "
                                     f"with sha256 {held.sha256}; the offer's is {manifest.artifact.sha256}")
        if pointer is not None and manifest.version < pointer.current and not self.allow_downgrade:
            raise InstallRefused("older_version", f"offer {manifest.ref} is older than the current version "
                                 f"{pointer.current}; use rollback to go back")

    def _store(self, artifact: bytes, manifest: Manifest) -> Path:
        """Write models/{version}/ under a staging name, fsync, rename; return the final folder."""
        final = self.models_dir / str(manifest.version)
        if final.exists():  # an earlier install wrote it but crashed before switching
            return final
        staging = Path(tempfile.mkdtemp(prefix=f"{_STAGING_PREFIX}{manifest.version}-", dir=self.models_dir))
        try:
            _write_synced(staging / MODEL_FILE, artifact)
            _write_synced(staging / MANIFEST_FILE, manifest.model_dump_json(indent=2).encode())
            _fsync_dir(staging)
            os.replace(staging, final)
            _fsync_dir(self.models_dir)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        return final

    def _switch(self, current: int, previous: int | None) -> None:
        pointer = Pointer(current=current, previous=previous, updated_at=_now())
        write_text_atomic(self.state_dir / POINTER_FILE, pointer.model_dump_json(indent=2))

    def _record(self, action: Literal["install", "rollback"], version: int, from_version: int | None,
                sha256: str) -> None:
        event = HistoryEvent(action=action, version=version, from_version=from_version, sha256=sha256, at=_now())
        history = History(events=[*self.history(), event])
        write_text_atomic(self.state_dir / HISTORY_FILE, history.model_dump_json(indent=2))

    def _prune(self) -> None:
        """Remove installed versions other than current and previous (a unit keeps two)."""
        pointer = self.pointer()
        keep = set() if pointer is None else {str(pointer.current), str(pointer.previous)}
        for folder in self.models_dir.iterdir():
            if folder.is_dir() and not folder.name.startswith(_STAGING_PREFIX) and folder.name not in keep:
                shutil.rmtree(folder, ignore_errors=True)


def _installed(manifest: Manifest, folder: Path) -> InstalledModel:
    assert manifest.signature is not None
    return InstalledModel(name=manifest.name, version=manifest.version, serial=manifest.serial,
                          sha256=manifest.artifact.sha256, size=manifest.artifact.size,
                          key_id=manifest.signature.key_id, model_dir=folder)


def _check_onnx(artifact: bytes, manifest: Manifest, scratch: Path) -> None:
    """Refuse an artifact that is not a loadable Cobot Fleet ONNX or whose metadata differs from the manifest's."""
    from pipelines.export.onnx_artifact import OnnxArtifactError, load_onnx_detector

    fd, tmp = tempfile.mkstemp(prefix=f"{_STAGING_PREFIX}check-", suffix=".onnx", dir=scratch)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(artifact)
        detector = load_onnx_detector(tmp)
    except OnnxArtifactError as exc:
        raise InstallRefused("not_onnx", f"{manifest.ref}: {exc}".replace(tmp, MODEL_FILE)) from None
    finally:
        Path(tmp).unlink(missing_ok=True)
    recorded = manifest.artifact.onnx_metadata
    if recorded and recorded != detector.metadata:
        differing = sorted(k for k in recorded.keys() | detector.metadata.keys()
                           if recorded.get(k) != detector.metadata.get(k))
        raise InstallRefused("metadata_mismatch", f"{manifest.ref}: ONNX metadata differs from the manifest's "
                             f"in {', '.join(differing)}")
    serial = detector.metadata.get("serial")
    if serial is not None and serial != manifest.serial:
        raise InstallRefused("metadata_mismatch", f"{manifest.ref}: the ONNX file says serial {serial!r}, "
                             f"the manifest {manifest.serial!r}")
    _check_contract(manifest, detector.metadata)


def _check_contract(manifest: Manifest, metadata: Mapping[str, str]) -> None:
    """Refuse a file whose model version, threshold, input layout or feature version differ from the signed contract."""
    contract = manifest.contract
    if contract is None:
        return
    stated = {"model_version": contract.model_version, "threshold": contract.threshold,
              "input_layout": contract.input_layout, "feature_version": contract.feature_version}
    found: dict[str, object] = {key: metadata.get(key) for key in stated}
    try:
        found["threshold"] = float(str(found["threshold"]))
    except ValueError:
        pass
    differing = [f"{key} {found[key]!r} (contract: {value!r})" for key, value in stated.items() if found[key] != value]
    if differing:
        raise InstallRefused("metadata_mismatch", f"{manifest.ref}: the ONNX file differs from the signed contract "
                             f"in {', '.join(differing)}")

