"""Publishing models to the registry through the one checked path.

`publish_unit_model` is what `fleet finetune --publish`, `fleet/demo.py` and the fleet service call
with an accepted fine-tune job: it refuses a rejected job or one without a model, records the parent
baseline (resolved in the registry), the job's data sets by content hash, its hyper-parameters,
metrics and gate verdict, and the artifact contract (model version, threshold, input layout,
feature version) that the registry checks against the ONNX metadata before it signs anything.
`publish_baseline` does the same for a baseline exported by `fleet train --export`.
Heavy imports (pipelines.jobs, pipelines.export) happen inside the functions.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from registry.api import Registry
from registry.errors import RegistryError
from registry.manifest import Manifest, load_manifest_extra
from registry.refs import parse_ref, unit_model_name

if TYPE_CHECKING:
    from pipelines.jobs.finetune_job import FinetuneJobSpec, FinetuneResult

DEFAULT_REASON = "passed its acceptance gates"


class PublishError(RegistryError):
    """A model that must not be published: a rejected job, no model file, a parent that is not a baseline."""


def _feature_version(detector_dir: Path) -> str:
    """Return the input version (ver1..ver4) a saved detector folder was trained with."""
    try:
        payload = json.loads((detector_dir / "detector.json").read_text(encoding="utf-8"))
        return str(payload["config"]["input_version"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise PublishError(f"{detector_dir}: cannot read the detector's input version ({exc})") from None


def _contract(model_version: str, threshold: float, feature_version: str) -> dict[str, Any]:
    from pipelines.export.detector_export import INPUT_LAYOUT

    return {"model_version": model_version, "threshold": float(threshold), "input_layout": INPUT_LAYOUT,
            "feature_version": feature_version}


def _parent(registry: Registry, baseline_ref: str) -> Manifest:
    """Resolve the baseline a unit model was fine-tuned from; PublishError unless it is a baseline."""
    parent = registry.resolve(parse_ref(baseline_ref))
    if parent.kind != "baseline":
        raise PublishError(f"{baseline_ref} resolves to {parent.ref}, a {parent.kind} model, not a baseline")
    return parent


def check_publishable(result: FinetuneResult) -> Path:
    """Return the job's model file; PublishError if the job was rejected or exported no model."""
    if not result.accepted:
        raise PublishError(f"the job in {result.out} was not accepted ({result.verdict.summary()}); "
                           "a model that fails its gates is never published")
    if result.model_path is None or not Path(result.model_path).is_file():
        raise PublishError(f"the job in {result.out} was accepted but has no model file "
                           f"({result.model_path or 'model_path is empty'}); nothing to publish")
    return Path(result.model_path)


def publish_unit_model(registry: Registry, result: FinetuneResult, spec: FinetuneJobSpec, *, baseline_ref: str,
                       actor: str, alias: str | None = "candidate", reason: str = DEFAULT_REASON) -> Manifest:
    """Publish an accepted fine-tune job's ONNX as the next version of `unit/<serial>`, then set `alias`.

    The manifest records the parent baseline (`baseline_ref`, e.g. `mnn-ur5@production`, resolved to
    NAME:VERSION now), the upload's and source collisions' content hashes by split, r_col and the
    other hyper-parameters, the holdout metrics and the gate verdict. The alias move goes through the
    release policy like any promotion. Raises PublishError (or another RegistryError) and publishes
    nothing when the job was rejected, has no model or the artifact does not match its manifest.
    """
    from pipelines.data.recording import read_header
    from pipelines.jobs.finetune_job import manifest_extra

    model_path = check_publishable(result)
    parent = _parent(registry, baseline_ref)
    serial = read_header(spec.target[0]).serial
    data = manifest_extra(result, spec, parent=(parent.name, parent.version))
    data["contract"] = _contract(spec.model_version, result.threshold, _feature_version(spec.out / "detector"))
    data["description"] = f"unit {serial} fine-tuned from {parent.ref} at r_col {result.collision_ratio:g}"
    extra = load_manifest_extra(data)
    manifest = registry.publish(model_path, name=unit_model_name(serial), kind="unit", serial=serial,
                                extra=extra, actor=actor)
    if alias is not None:
        registry.set_alias(manifest.ref, alias, actor=actor, reason=reason)
    return manifest


def publish_baseline(registry: Registry, onnx_path: Path, detector_dir: Path, *, name: str, actor: str,
                     training_data_sha256: Sequence[str], model_version: str, threshold: float,
                     alias: str | None = None, reason: str = "baseline") -> Manifest:
    """Publish a baseline ONNX exported from `detector_dir` as the next version of `name`, then set `alias`.

    The manifest records the training recordings' content hashes and the artifact contract; the
    registry checks the contract against the file's ONNX metadata before signing.
    """
    feature_version = _feature_version(detector_dir)
    config = json.loads((detector_dir / "detector.json").read_text(encoding="utf-8")).get("config", {})
    training = config.get("training", {}) if isinstance(config, dict) else {}
    extra = load_manifest_extra({
        "datasets": [{"name": f"baseline-training/{h[:12]}", "sha256": h, "role": "train"}
                     for h in dict.fromkeys(sorted(training_data_sha256))],
        "hyperparameters": {"epochs": training.get("epochs_run"), "seed": config.get("seed")},
        "contract": _contract(model_version, threshold, feature_version),
        "description": f"baseline trained in {detector_dir}"})
    manifest = registry.publish(onnx_path, name=name, kind="baseline", extra=extra, actor=actor)
    if alias is not None:
        registry.set_alias(manifest.ref, alias, actor=actor, reason=reason)
    return manifest
