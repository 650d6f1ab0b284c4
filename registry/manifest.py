"""The model manifest: what a signed ONNX model is, where it came from and how good it was.

A `Manifest` is stored beside every published artifact; `ManifestExtra` is the training-side part
(parent baseline, datasets, hyper-parameters, metrics, gate verdict, software versions) that the
fine-tune job or `fleet registry publish --manifest extra.json` supplies. Both carry a
`schema_version`; a version this registry does not know is refused with UnknownSchemaVersionError.
Regenerate the committed JSON Schemas with `python -m registry.manifest`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    JsonValue,
    StringConstraints,
    ValidationError,
    field_validator,
    model_validator,
)

from registry.errors import ManifestError, UnknownSchemaVersionError
from registry.refs import UNIT_PREFIX, check_name

SCHEMA_VERSION: Literal[2] = 2
KNOWN_SCHEMA_VERSIONS = frozenset({1, SCHEMA_VERSION})  # 1: before the artifact contract existed
SIGNING_CONTEXT = b"cobot-fleet/registry/manifest/v1\n"
SCHEMA_DIR = Path(__file__).resolve().parent / "schemas"

Sha256Hex = Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{64}$")]
ModelKind = Literal["baseline", "unit"]
JsonDict = dict[str, JsonValue]
_JSON_TYPE_TAGS = frozenset({"dict", "list", "str", "int", "float", "bool"})  # pydantic's union-branch locs


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class ArtifactRef(_Strict):
    """The ONNX file itself, addressed by content."""

    sha256: Sha256Hex = Field(description="sha256 of the artifact bytes, lower-case hex")
    size: int = Field(ge=0, description="artifact size in bytes")
    media_type: str = "application/onnx"
    filename: str | None = Field(default=None, description="file name the artifact was published from")
    onnx_metadata: dict[str, str] = Field(
        default_factory=dict, description="the ONNX metadata_props, when onnx was importable at publish"
    )


class Signature(_Strict):
    """An Ed25519 signature over the manifest (which names the artifact's sha256 and size)."""

    algorithm: Literal["ed25519"] = "ed25519"
    key_id: Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{16}$")] = Field(
        description="first 16 hex digits of sha256 of the raw 32-byte public key"
    )
    value: str = Field(description="base64 of the 64-byte signature")


class ParentRef(_Strict):
    """The baseline a model was fine-tuned from."""

    name: str
    version: int = Field(ge=1)

    @field_validator("name")
    @classmethod
    def _valid_name(cls, name: str) -> str:
        return check_name(name)


class DatasetRef(_Strict):
    """One data set a model was trained or evaluated on, pinned by its content hash."""

    name: str = Field(min_length=1, description="e.g. 'target-free-motion', 'source-collisions'")
    sha256: Sha256Hex
    role: str | None = Field(default=None, description="e.g. train, validation, holdout")
    uri: str | None = None
    rows: int | None = Field(default=None, ge=0, description="samples in the data set")


class HyperParameters(_Strict):
    """Training hyper-parameters; `extra` holds anything else (batch size, optimizer, …)."""

    r_col: float | None = Field(default=None, gt=0, le=1, description="collision ratio of the mixture")
    learning_rate: float | None = Field(default=None, gt=0)
    epochs: int | None = Field(default=None, ge=0)
    seed: int | None = None
    extra: JsonDict = Field(default_factory=dict)


class ArtifactContract(_Strict):
    """What the training side says the ONNX file is; the registry checks its metadata_props against it."""

    model_version: str = Field(min_length=1, description="metadata_props model_version")
    threshold: float = Field(gt=0, lt=1, description="alarm threshold on P(collision) it was accepted with")
    input_layout: str = Field(min_length=1, description="metadata_props input_layout")
    feature_version: str = Field(min_length=1, description="input version, e.g. ver4")


class _Versioned(_Strict):
    """The schema version every persisted manifest carries first."""

    schema_version: Literal[1, 2] = SCHEMA_VERSION


class _TrainingSide(_Versioned):
    """Fields shared by the full manifest and the training-side extra manifest."""

    parent: ParentRef | None = None
    datasets: list[DatasetRef] = Field(default_factory=list)
    hyperparameters: HyperParameters = Field(default_factory=HyperParameters)
    metrics: JsonDict = Field(default_factory=dict, description="e.g. df, dd_mean_ms, fpn_per_h")
    gate: JsonDict | None = Field(default=None, description="acceptance gate verdict with reasons")
    software: dict[str, str] = Field(default_factory=dict, description="package -> version that made it")
    description: str | None = None
    contract: ArtifactContract | None = Field(
        default=None, description="model version, threshold, input layout, feature version of the ONNX file")

    @field_validator("datasets")
    @classmethod
    def _unique_datasets(cls, value: list[DatasetRef]) -> list[DatasetRef]:
        names = [d.name for d in value]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"dataset names must be unique; repeated: {', '.join(duplicates)}")
        return value


class ManifestExtra(_TrainingSide):
    """What the training side knows about a model; the registry adds name, version, artifact, signature.

    `name`, `kind` and `serial` may be given, but must then agree with what is being published.
    """

    name: str | None = None
    kind: ModelKind | None = None
    serial: str | None = None
    created_at: AwareDatetime | None = Field(default=None, description="when training finished (UTC)")


class _Identity(_Versioned):
    """What the registry assigns: name, kind, version, artifact digest, signature, time."""

    name: str = Field(description="e.g. 'mnn-ur5' (baseline) or 'unit/UR5-0042' (unit model)")
    kind: ModelKind
    version: int = Field(ge=1, description="monotonic per name, assigned by the registry")
    serial: str | None = Field(default=None, description="unit serial number, for unit models only")
    artifact: ArtifactRef
    signature: Signature | None = None
    created_at: AwareDatetime

    @field_validator("name")
    @classmethod
    def _valid_name(cls, name: str) -> str:
        return check_name(name)

    @field_validator("created_at")
    @classmethod
    def _utc(cls, value: datetime) -> datetime:
        return value.astimezone(UTC)


class Manifest(_TrainingSide, _Identity):
    """The registry's record of one published model version."""

    @model_validator(mode="after")
    def _kind_matches_name(self) -> Manifest:
        check_kind(self.name, self.kind, self.serial)
        return self

    @property
    def ref(self) -> str:
        """The exact reference of this manifest, `NAME:VERSION`."""
        return f"{self.name}:{self.version}"


def check_kind(name: str, kind: str, serial: str | None) -> None:
    """Raise ValueError unless a unit model is named `unit/<serial>` and a baseline has no serial."""
    if kind == "unit":
        if not serial:
            raise ValueError("a unit model needs the unit's serial number")
        if name != UNIT_PREFIX + serial:
            raise ValueError(f"a unit model for serial {serial!r} must be named {UNIT_PREFIX + serial!r}, "
                             f"not {name!r}")
    elif serial is not None:
        raise ValueError("a baseline model has no unit serial")
    elif name.startswith(UNIT_PREFIX):
        raise ValueError(f"names under {UNIT_PREFIX!r} are for unit models; {name!r} cannot be a baseline")


def canonical_json(value: Any) -> bytes:
    """Return the canonical UTF-8 JSON of a value: sorted keys, no spaces, no NaN."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=False).encode("utf-8")


def signing_payload(manifest: Manifest) -> bytes:
    """Return the bytes an Ed25519 signature covers: a context tag plus the manifest without signature.

    The manifest names the artifact's sha256 and size, so the signature binds both.
    """
    excluded = {"signature"} | ({"contract"} if manifest.contract is None else set())  # v1 payloads unchanged
    return SIGNING_CONTEXT + canonical_json(manifest.model_dump(mode="json", exclude=excluded))


def describe_validation_error(error: ValidationError) -> str:
    """Summarize a pydantic ValidationError as `field: problem` pairs a person can read."""
    parts = []
    for item in error.errors():
        where = ".".join(str(p) for p in item["loc"] if p not in _JSON_TYPE_TAGS) or "manifest"
        message = item["msg"]
        if item["type"] == "extra_forbidden":
            message = "is not a known manifest field"
        elif item["type"] == "finite_number":
            message += " (manifests hold finite numbers only; use null for 'not measured')"
        parts.append(f"{where}: {message}")
    return "; ".join(parts)


def _as_mapping(data: str | bytes | Mapping[str, Any], what: str) -> Mapping[str, Any]:
    """Parse JSON text into a mapping and check its schema_version before anything else."""
    if isinstance(data, str | bytes):
        try:
            data = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ManifestError(f"{what} is not valid JSON: {exc}") from None
    if not isinstance(data, Mapping):
        raise ManifestError(f"{what} must be a JSON object, not {type(data).__name__}")
    version = data.get("schema_version", SCHEMA_VERSION if what == "extra manifest" else None)
    if version is None:
        raise ManifestError(f"{what} has no schema_version")
    if isinstance(version, bool) or version not in KNOWN_SCHEMA_VERSIONS:
        known = ", ".join(str(v) for v in sorted(KNOWN_SCHEMA_VERSIONS))
        raise UnknownSchemaVersionError(
            f"{what} has schema_version {version!r}, which this registry does not know (it reads {known}); "
            "it was probably written by a newer cobot-fleet: upgrade to read it"
        )
    return data


def load_manifest(data: str | bytes | Mapping[str, Any]) -> Manifest:
    """Parse and validate a stored manifest (JSON text or dict); ManifestError saying what is wrong."""
    mapping = _as_mapping(data, "manifest")
    try:
        return Manifest.model_validate(mapping)
    except ValidationError as exc:
        raise ManifestError(f"manifest is not valid: {describe_validation_error(exc)}") from None


def load_manifest_extra(data: str | bytes | Mapping[str, Any]) -> ManifestExtra:
    """Parse and validate a training-side extra manifest; schema_version defaults to the current one."""
    mapping = _as_mapping(data, "extra manifest")
    try:
        return ManifestExtra.model_validate(mapping)
    except ValidationError as exc:
        raise ManifestError(f"extra manifest is not valid: {describe_validation_error(exc)}") from None


def manifest_json(manifest: Manifest, *, indent: int | None = None) -> str:
    """Return a manifest as JSON text (compact by default, `indent` for files people read)."""
    return manifest.model_dump_json(indent=indent)


def json_schemas() -> dict[str, dict[str, Any]]:
    """Return the JSON Schemas of the manifest and the extra manifest, by file name."""
    return {
        f"manifest.v{SCHEMA_VERSION}.schema.json": Manifest.model_json_schema(),
        f"manifest-extra.v{SCHEMA_VERSION}.schema.json": ManifestExtra.model_json_schema(),
    }


def write_schemas(directory: Path = SCHEMA_DIR) -> list[Path]:
    """Write the committed JSON Schema files (run `python -m registry.manifest` after a schema change)."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for filename, schema in json_schemas().items():
        path = directory / filename
        path.write_text(json.dumps(schema, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        written.append(path)
    return written


if __name__ == "__main__":
    for written_path in write_schemas():
        print(written_path)
