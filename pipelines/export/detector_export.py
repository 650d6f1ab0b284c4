"""Export a trained neural detector as the model artifact, and score recordings with an artifact.

The exported graph takes raw feature windows (the same [N, 6, 5F] layout, step·F + feature) and
applies the detector's min–max scaler inside, so a unit feeds it its own signals unchanged.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from pipelines.data.recording import Recording
from pipelines.export.onnx_artifact import OnnxDetector, ScoringGraph, export_onnx
from pipelines.features import (
    N_STEPS,
    STEP_S,
    feature_names,
    input_features,
    valid_window_mask,
    window_chunks,
    window_spacing,
    windows_at,
)
from pipelines.features.windows import training_window_ends
from pipelines.models.neural import NeuralDetector

INPUT_LAYOUT = "[batch, 6 joints, 5 steps x F features]; index step*F + feature; steps oldest first, 10 ms apart"


def scaling_affine(detector: NeuralDetector) -> tuple[np.ndarray, np.ndarray]:
    """Return (scale, offset) float32 [6, 5F] so that raw · scale + offset is the scaled window."""
    scaler = detector._scaler()
    scale = 1.0 / scaler.half_range
    offset = -scaler.center * scale
    return (np.tile(scale, (1, N_STEPS)).astype(np.float32), np.tile(offset, (1, N_STEPS)).astype(np.float32))


def parity_windows(recordings: Sequence[Recording], input_version: str, count: int = 4096,
                   seed: int = 0) -> np.ndarray:
    """Return up to `count` raw windows drawn (seeded) from real recordings, collisions included."""
    parts = []
    for rec in recordings:
        spacing = window_spacing(rec.header.rate_hz)
        ends = training_window_ends(rec.segment_start, spacing)
        if len(ends):
            parts.append(windows_at(input_features(rec, input_version), ends, spacing))
    windows = np.concatenate(parts)
    rng = np.random.default_rng(seed)
    return windows[np.sort(rng.choice(len(windows), size=min(count, len(windows)), replace=False))]


def export_detector(detector: NeuralDetector, path: str | Path, recordings: Sequence[Recording], *,
                    model_version: str, threshold: float, cf_ms: float,
                    training_data_sha256: Sequence[str], extra: Mapping[str, str] | None = None,
                    builder: str = "auto") -> Path:
    """Export `detector` as a single-file ONNX artifact, parity-checked on windows from `recordings`.

    `builder` (see `EXPORT_BUILDERS`): "auto" writes the folded Gemm graph for MNN and FC and the
    torch.onnx graph for CNN1D; either is checked against the torch `ScoringGraph`.
    """
    detector.network.eval()
    graph = ScoringGraph(detector.network, *scaling_affine(detector))
    metadata = {
        "model_version": str(model_version), "threshold": repr(float(threshold)), "cf_ms": repr(float(cf_ms)),
        "input_layout": INPUT_LAYOUT, "feature_version": detector.input_version,
        "feature_names": json.dumps(list(feature_names(detector.input_version))),
        "window_steps": str(N_STEPS), "window_step_ms": repr(STEP_S * 1e3),
        "training_data_sha256": json.dumps(sorted(training_data_sha256)), "detector": detector.type_name,
        **dict(extra or {}),
    }
    return export_onnx(graph, metadata, path, parity_windows(recordings, detector.input_version), builder=builder)


def score_recording_onnx(detector: OnnxDetector, recording: Recording, chunk: int = 65536) -> np.ndarray:
    """Return P(collision) per sample of `recording` from the ONNX artifact (0 without a full window)."""
    features = input_features(recording, detector.feature_version)
    spacing = window_spacing(recording.header.rate_hz)
    out = np.zeros(len(recording), dtype=np.float32)
    for first, block in window_chunks(features, spacing, chunk):
        out[first:first + len(block)] = detector.score_windows(block, batch=chunk)
    out[~valid_window_mask(recording.segment_start, spacing)] = 0.0
    return out
