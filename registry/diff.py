"""Side-by-side comparison of two manifests: hyper-parameters, datasets, metrics, gate verdicts."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

from pydantic import BaseModel, ConfigDict, JsonValue

from registry.manifest import Manifest

SECTIONS = ("model", "contract", "onnx", "hyperparameters", "datasets", "metrics", "gate", "software")


class DiffEntry(BaseModel):
    """One compared field: its section, dotted key, the value in A and in B, and B − A for numbers."""

    model_config = ConfigDict(frozen=True)

    section: str
    key: str
    a: JsonValue
    b: JsonValue
    changed: bool
    delta: float | None = None


class ManifestDiff(BaseModel):
    """The comparison of manifest A with manifest B (entries in section order, then key order)."""

    a: str
    b: str
    entries: list[DiffEntry]

    @property
    def changes(self) -> list[DiffEntry]:
        """Only the entries whose value differs between A and B."""
        return [e for e in self.entries if e.changed]


def flatten(value: Any, prefix: str = "") -> dict[str, JsonValue]:
    """Flatten nested mappings to dotted keys: `{'dd': {'mean': 12}}` -> `{'dd.mean': 12}`.

    Lists stay whole values.
    """
    if not isinstance(value, Mapping):
        return {prefix: value}
    flat: dict[str, JsonValue] = {}
    for key, item in value.items():
        flat.update(flatten(item, f"{prefix}.{key}" if prefix else str(key)))
    return flat


def _sections(manifest: Manifest) -> dict[str, dict[str, JsonValue]]:
    """Split a manifest into the flat key/value maps that `diff` compares, by section."""
    dumped = manifest.model_dump(mode="json")
    signature = dumped.get("signature") or {}
    model = {"name": dumped["name"], "version": dumped["version"], "kind": dumped["kind"],
             "serial": dumped["serial"], "parent": _ref_text(dumped["parent"]),
             "created_at": dumped["created_at"], "artifact.sha256": dumped["artifact"]["sha256"],
             "artifact.size": dumped["artifact"]["size"], "signature.key_id": signature.get("key_id")}
    datasets = {d["name"]: {k: v for k, v in d.items() if k != "name"} for d in dumped["datasets"]}
    return {"model": model, "contract": flatten(dumped.get("contract") or {}),
            "onnx": {k: _as_number(v) for k, v in dumped["artifact"]["onnx_metadata"].items()},
            "hyperparameters": flatten(dumped["hyperparameters"]),
            "datasets": flatten(datasets), "metrics": flatten(dumped["metrics"]),
            "gate": flatten(dumped["gate"] or {}), "software": flatten(dumped["software"])}


def _as_number(text: str) -> JsonValue:
    """Return ONNX metadata text as a float when it is a finite number (so a threshold shows its Δ)."""
    try:
        value = float(text)
    except ValueError:
        return text
    return value if math.isfinite(value) and text.strip() == text else text


def _ref_text(parent: Mapping[str, Any] | None) -> str | None:
    return None if parent is None else f"{parent['name']}:{parent['version']}"


def _delta(a: JsonValue, b: JsonValue) -> float | None:
    """Return b − a when both are numbers (not booleans), else None."""
    numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (a, b))
    return float(b) - float(a) if numbers else None  # type: ignore[arg-type]


def _same(a: JsonValue, b: JsonValue) -> bool:
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def diff_manifests(a: Manifest, b: Manifest) -> ManifestDiff:
    """Compare two manifests field by field (missing on one side shows as null)."""
    left, right = _sections(a), _sections(b)
    entries = []
    for section in SECTIONS:
        keys = sorted(set(left[section]) | set(right[section]))
        for key in keys:
            va, vb = left[section].get(key), right[section].get(key)
            entries.append(DiffEntry(section=section, key=key, a=va, b=vb, changed=not _same(va, vb),
                                     delta=_delta(va, vb)))
    return ManifestDiff(a=a.ref, b=b.ref, entries=entries)
