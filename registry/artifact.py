"""The checks a file must pass before the registry signs it as a model.

A model is a loadable single-file ONNX (no external data; `onnx.checker` and onnxruntime both
accept it) whose `metadata_props` carry the keys the release policy requires and agree with the
manifest's artifact contract (model version, threshold, input layout, feature version), its
`metrics.threshold` and, for a unit model, its serial. onnx and onnxruntime are imported only here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from registry.errors import ArtifactError
from registry.manifest import ArtifactContract, ManifestExtra

MAX_ARTIFACT_BYTES = 256 << 20
CONTRACT_KEYS = ("model_version", "threshold", "input_layout", "feature_version")


def _load(artifact: Path | bytes, what: str) -> Any:
    import onnx

    size = artifact.stat().st_size if isinstance(artifact, Path) else len(artifact)
    if size > MAX_ARTIFACT_BYTES:
        raise ArtifactError(f"{what} is {size} bytes; a model artifact is at most {MAX_ARTIFACT_BYTES} bytes")
    data = artifact.read_bytes() if isinstance(artifact, Path) else artifact
    try:
        model = onnx.load_model_from_string(data)
    except Exception as exc:  # noqa: BLE001 - protobuf's DecodeError has no stable import path
        raise ArtifactError(f"{what} is not an ONNX model ({type(exc).__name__}: {exc})") from None
    if not model.graph.node and not model.graph.output:
        raise ArtifactError(f"{what} is not an ONNX model (it parses to an empty graph)")
    return model, data


def _check_single_file(model: Any, what: str) -> None:
    import onnx

    external = [t.name for t in model.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL]
    if external:
        raise ArtifactError(f"{what} keeps tensors in external files ({', '.join(external[:3])}); "
                            "a model artifact must be a single file")


def inspect_onnx(artifact: Path | bytes, what: str = "artifact") -> dict[str, str]:
    """Check that `artifact` is a loadable single-file ONNX model and return its metadata_props.

    ArtifactError names the problem: not ONNX, external data, refused by onnx.checker or by onnxruntime.
    """
    try:
        import onnx
        import onnxruntime as ort
    except ImportError:
        raise ArtifactError(f"cannot check {what}: onnx and onnxruntime are needed to publish a model "
                            "(pip install onnx onnxruntime)") from None
    model, data = _load(artifact, what)
    _check_single_file(model, what)
    try:
        onnx.checker.check_model(model)
    except Exception as exc:  # noqa: BLE001 - ValidationError lives in a private module
        raise ArtifactError(f"{what} is not a valid ONNX model: {exc}") from None
    try:
        ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own private exception types
        raise ArtifactError(f"{what} cannot be loaded by onnxruntime: {exc}") from None
    return {prop.key: prop.value for prop in model.metadata_props}


def _number(text: str | None) -> float | None:
    try:
        value = float(text) if text is not None else None
    except ValueError:
        return None
    return value if value is not None and math.isfinite(value) else None


def contract_from_metadata(metadata: dict[str, str], what: str) -> ArtifactContract:
    """Read the artifact contract from ONNX metadata; ArtifactError if a key is missing or malformed."""
    missing = [k for k in CONTRACT_KEYS if not metadata.get(k)]
    if missing:
        raise ArtifactError(f"{what} has no ONNX metadata {', '.join(missing)}; a model artifact names its "
                            "model_version, threshold, input_layout and feature_version")
    threshold = _number(metadata["threshold"])
    if threshold is None or not 0 < threshold < 1:
        raise ArtifactError(f"{what}: ONNX metadata threshold {metadata['threshold']!r} is not a number in (0, 1)")
    return ArtifactContract(model_version=metadata["model_version"], threshold=threshold,
                            input_layout=metadata["input_layout"], feature_version=metadata["feature_version"])


def contract_mismatches(stated: ArtifactContract, actual: ArtifactContract) -> list[str]:
    """Return every field where the manifest's contract and the file's metadata disagree."""
    problems = []
    for field in CONTRACT_KEYS:
        a, b = getattr(stated, field), getattr(actual, field)
        same = math.isclose(a, b, rel_tol=0, abs_tol=1e-12) if field == "threshold" else \
            (a.lower() == b.lower() if field == "feature_version" else a == b)
        if not same:
            problems.append(f"{field}: the manifest says {a!r}, the ONNX metadata says {b!r}")
    return problems


def checked_contract(metadata: dict[str, str], extra: ManifestExtra, serial: str | None,
                     required: Sequence[str], what: str) -> ArtifactContract:
    """Return the contract to record, after checking the file's metadata against the manifest.

    ArtifactError lists every disagreement: a required metadata key missing, the contract, the
    `metrics.threshold`, or a unit serial in the metadata that is not the one being published.
    """
    missing = [k for k in required if k not in metadata]
    if missing:
        raise ArtifactError(f"{what} lacks ONNX metadata the release policy requires: {', '.join(missing)}")
    actual = contract_from_metadata(metadata, what)
    problems = contract_mismatches(extra.contract, actual) if extra.contract is not None else []
    stated = extra.metrics.get("threshold")
    if isinstance(stated, int | float) and not isinstance(stated, bool) and \
            not math.isclose(float(stated), actual.threshold, rel_tol=0, abs_tol=1e-12):
        problems.append(f"metrics.threshold: the manifest says {stated!r}, the ONNX metadata says "
                        f"{actual.threshold!r}")
    if serial is not None and metadata.get("serial") not in (None, serial):
        problems.append(f"serial: published as {serial!r}, the ONNX metadata says {metadata['serial']!r}")
    if problems:
        raise ArtifactError(f"{what} does not match its manifest: " + "; ".join(problems))
    return extra.contract or actual
