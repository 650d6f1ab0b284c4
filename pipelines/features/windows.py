"""Time windows of 5 steps spaced 10 ms (k−40, k−30, k−20, k−10, k at 1 kHz), DESIGN §3.2.

A window ending at sample k holds, for each joint, the features of the samples k − (4 − s)·d for
steps s = 0 … 4 (oldest first, reference/003 eq. 15), d = 10 ms × rate (10 at 1 kHz, 1 at 100 Hz).
Layout: float32 [windows, 6 joints, 5 steps × F features], index step·F + feature. A window is
valid only when all its samples lie in the segment of k (no observer restart, no recording
boundary in between); invalid windows are masked, never filled with samples of another segment.

Training windows sit on a 100 Hz grid aligned per segment (every d-th sample counted from the
segment's first sample), so consecutive training windows are 5 consecutive 100 Hz samples; scoring
windows end at every sample. Everything is built with numpy stride tricks, no per-sample Python.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from pipelines.features.inputs import FeatureError, buffer_view

N_STEPS = 5
STEP_S = 0.010


def window_spacing(rate_hz: float, step_s: float = STEP_S) -> int:
    """Return the samples between window steps, 10 ms × rate: 10 at 1 kHz, 1 at 100 Hz."""
    spacing = rate_hz * step_s
    if spacing < 1 or abs(spacing - round(spacing)) > 1e-6:
        raise FeatureError(f"a rate of {rate_hz} Hz has no whole number of samples per {step_s * 1e3:g} ms "
                           f"window step; rates must be multiples of {1 / step_s:g} Hz")
    return int(round(spacing))


def window_span(spacing: int, steps: int = N_STEPS) -> int:
    """Return how many samples before k a window reaches back: (steps − 1) × spacing (40 at 1 kHz)."""
    return (steps - 1) * spacing


def samples_since_segment_start(segment_start: np.ndarray) -> np.ndarray:
    """Return, per sample, how many samples it lies after the first sample of its segment (int64 [n]).

    The first sample of the recording always starts a segment (a recording boundary).
    """
    starts = np.asarray(segment_start, dtype=bool).copy()
    if starts.size:
        starts[0] = True
    index = np.arange(starts.size, dtype=np.int64)
    first = np.maximum.accumulate(np.where(starts, index, 0))
    return index - first


def valid_window_mask(segment_start: np.ndarray, spacing: int, steps: int = N_STEPS) -> np.ndarray:
    """Return bool [n]: True where the window ending at that sample has its full history in its segment."""
    return samples_since_segment_start(segment_start) >= window_span(spacing, steps)


def decimation_mask(segment_start: np.ndarray, factor: int) -> np.ndarray:
    """Return bool [n]: the samples kept by decimating by `factor`, counted from each segment's start."""
    if factor < 1:
        raise FeatureError(f"decimation factor must be ≥ 1, got {factor}")
    return samples_since_segment_start(segment_start) % factor == 0


def training_window_ends(segment_start: np.ndarray, spacing: int, steps: int = N_STEPS) -> np.ndarray:
    """Return the end samples of the training windows: the per-segment 100 Hz grid with full history."""
    since = samples_since_segment_start(segment_start)
    keep = (since % spacing == 0) & (since >= window_span(spacing, steps))
    return np.flatnonzero(keep)


def window_view(features: np.ndarray, spacing: int, steps: int = N_STEPS) -> np.ndarray:
    """Return a zero-copy strided view [n − span, 6, steps, F] of the windows ending at samples span … n−1."""
    features = _check_features(features)
    span = window_span(spacing, steps)
    if len(features) <= span:
        return np.empty((0, features.shape[1], steps, features.shape[2]), dtype=features.dtype)
    view = sliding_window_view(features, span + 1, axis=0)[..., ::spacing]  # [n − span, 6, F, steps]
    return view.transpose(0, 1, 3, 2)


def windows_at(features: np.ndarray, ends: np.ndarray, spacing: int, steps: int = N_STEPS) -> np.ndarray:
    """Return the windows ending at samples `ends` as float32 [m, 6, steps × F] (caller masks validity)."""
    features = _check_features(features)
    ends = np.asarray(ends, dtype=np.int64)
    span = window_span(spacing, steps)
    if ends.size and (ends.min() < span or ends.max() >= len(features)):
        raise FeatureError(f"window ends must lie in [{span}, {len(features) - 1}] (full history)")
    gathered = window_view(features, spacing, steps)[ends - span]
    return _flatten(gathered)


def window_chunks(features: np.ndarray, spacing: int, chunk: int,
                  steps: int = N_STEPS) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (first end sample, windows [≤ chunk, 6, steps × F]) for windows ending at every sample ≥ span."""
    view = window_view(features, spacing, steps)
    span = window_span(spacing, steps)
    for start in range(0, len(view), chunk):
        yield start + span, _flatten(view[start:start + chunk])


def all_windows(features: np.ndarray, segment_start: np.ndarray, spacing: int,
                steps: int = N_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """Return windows ending at every sample, float32 [n, 6, steps × F], and the validity mask [n].

    Rows without full history (first `span` samples of each segment) are zero and masked False.
    """
    features = _check_features(features)
    n, joints, width = features.shape
    out = np.zeros((n, joints, steps * width), dtype=np.float32)
    for first, block in window_chunks(features, spacing, 1 << 16, steps):
        out[first:first + len(block)] = block
    valid = valid_window_mask(segment_start, spacing, steps)
    out[~valid] = 0.0
    return out, valid


def windows_feature_major(block: np.ndarray, spacing: int, steps: int = N_STEPS,
                          out: np.ndarray | None = None) -> np.ndarray:
    """Return the windows of a joint/feature-major block [6, F, L] as float32 [6, steps × F, L − span].

    Column i is the window ending at block sample span + i, with the same step·F + feature order
    as the [windows, 6, steps × F] layout; built by `steps` contiguous slice copies (into `out`,
    a reusable float32 buffer of at least 6·steps·F·(L − span) elements, when given).
    """
    joints, width, length = block.shape
    span = window_span(spacing, steps)
    m = max(0, length - span)
    shape = (joints, steps, width, m)
    out = np.empty(shape, dtype=np.float32) if out is None else buffer_view(out, shape)
    for s in range(steps):
        out[:, s] = block[:, :, s * spacing:s * spacing + m]
    return out.reshape(joints, steps * width, m)


def _flatten(windows: np.ndarray) -> np.ndarray:
    m, joints, steps, width = windows.shape
    return np.ascontiguousarray(windows, dtype=np.float32).reshape(m, joints, steps * width)


def _check_features(features: np.ndarray) -> np.ndarray:
    features = np.asarray(features)
    if features.ndim != 3:
        raise FeatureError(f"features must be [n, joints, F], got shape {features.shape}")
    return features
