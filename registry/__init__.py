"""registry: the versioned model store of Cobot Fleet.

Signed ONNX models addressed by sha256, with manifests (lineage, datasets, hyper-parameters, metrics,
gate verdicts, the artifact contract checked against the file), monotonic versions per name, aliases
moved under a release policy, a hash-chained signed audit log and a CLI (`fleet registry …`). It
imports nothing from `fleet` or `pipelines`.
"""

from registry.api import ModelSummary, Registry, default_actor
from registry.db import AuditEvent
from registry.diff import DiffEntry, ManifestDiff
from registry.errors import (
    AliasHistoryError,
    ArtifactError,
    ConfigError,
    DatabaseSchemaError,
    DuplicateArtifactError,
    IntegrityError,
    InvalidReferenceError,
    ManifestError,
    NotFoundError,
    PolicyError,
    RegistryError,
    RegistryMissingError,
    SignatureError,
    SigningKeyError,
    StorageError,
    UnknownSchemaVersionError,
)
from registry.home import registry_root, resolve_home
from registry.maintenance import ExportResult, GcReport, Problem, VerifyReport, verify_export
from registry.manifest import (
    SCHEMA_VERSION,
    ArtifactContract,
    ArtifactRef,
    DatasetRef,
    HyperParameters,
    Manifest,
    ManifestExtra,
    ParentRef,
    Signature,
    load_manifest,
    load_manifest_extra,
)
from registry.policy import PolicyRule, ReleasePolicy, gate_state, load_policy
from registry.refs import ModelRef, parse_ref, unit_model_name
from registry.signing import KeyInfo, verify_signed_artifact

__all__ = [
    "SCHEMA_VERSION",
    "AliasHistoryError",
    "ArtifactContract",
    "ArtifactError",
    "ArtifactRef",
    "AuditEvent",
    "ConfigError",
    "DatabaseSchemaError",
    "DatasetRef",
    "DuplicateArtifactError",
    "DiffEntry",
    "ExportResult",
    "GcReport",
    "HyperParameters",
    "IntegrityError",
    "InvalidReferenceError",
    "KeyInfo",
    "Manifest",
    "ManifestDiff",
    "ManifestError",
    "ManifestExtra",
    "ModelRef",
    "ModelSummary",
    "NotFoundError",
    "ParentRef",
    "PolicyError",
    "PolicyRule",
    "Problem",
    "Registry",
    "RegistryError",
    "RegistryMissingError",
    "ReleasePolicy",
    "Signature",
    "SignatureError",
    "SigningKeyError",
    "StorageError",
    "UnknownSchemaVersionError",
    "VerifyReport",
    "default_actor",
    "gate_state",
    "load_manifest",
    "load_manifest_extra",
    "load_policy",
    "parse_ref",
    "registry_root",
    "resolve_home",
    "unit_model_name",
    "verify_export",
    "verify_signed_artifact",
]
