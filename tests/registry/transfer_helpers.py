"""Helpers shared by the tests that publish a real fine-tune job: gate files, the baseline in a registry."""

from __future__ import annotations

import json
from pathlib import Path

LENIENT_GATES = (Path(__file__).resolve().parents[1] / "lenient_gates.toml").read_text()
#: the same, but asking for more collisions than any test set has: every job is rejected
STRICT_GATES = LENIENT_GATES.replace("min_collisions = 1", "min_collisions = 100000")


def write_gates(folder: Path, text: str, name: str = "gates.toml") -> Path:
    """Write a gate file and return its path."""
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def publish_fixture_baseline(registry, baseline_dir: Path, recordings: list[Path], out: Path) -> str:
    """Export the shared fixture's baseline MNN to ONNX and publish it as mnn-ur5@production; return its ref."""
    from fleet.publish import publish_baseline
    from pipelines.data.recording import read_recording
    from pipelines.export import export_detector
    from pipelines.models import load_detector

    hashes = [d["content_sha256"] for d in json.loads((baseline_dir / "train_config.json").read_text())["data"]]
    onnx = export_detector(load_detector(baseline_dir), out / "baseline.onnx",
                           [read_recording(p) for p in recordings[:2]], model_version="mnn-ur5", threshold=0.99,
                           cf_ms=3.0, training_data_sha256=hashes)
    manifest = publish_baseline(registry, onnx, baseline_dir, name="mnn-ur5", actor="trainer",
                                training_data_sha256=hashes, model_version="mnn-ur5", threshold=0.99,
                                alias="production", reason="fixture baseline")
    return manifest.ref
