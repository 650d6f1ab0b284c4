"""Input validation shared by the evaluation modules: one clear error per kind of bad input."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from pipelines.evaluate.errors import EvaluationInputError


def as_probability(probability: ArrayLike, name: str = "probability") -> np.ndarray:
    """Return a 1-D floating array of collision probabilities in [0, 1], or raise."""
    p = np.asarray(probability)
    if p.dtype == object or not (np.issubdtype(p.dtype, np.number) or p.dtype == np.bool_):
        raise EvaluationInputError(f"{name} must be numeric, got dtype {p.dtype}")
    if not np.issubdtype(p.dtype, np.floating):
        p = p.astype(np.float32)
    if p.ndim != 1:
        raise EvaluationInputError(f"{name} must be 1-D (one value per sample), got shape {p.shape}")
    if p.size == 0:
        raise EvaluationInputError(f"{name} is empty: a recording needs at least one sample")
    if not np.isfinite(p).all():
        bad = int(np.flatnonzero(~np.isfinite(p))[0])
        raise EvaluationInputError(f"{name} has a non-finite value at sample {bad}")
    lo, hi = float(p.min()), float(p.max())
    if lo < 0.0 or hi > 1.0:
        raise EvaluationInputError(f"{name} must lie in [0, 1], got values in [{lo:g}, {hi:g}]")
    return p


def as_members(members: ArrayLike) -> np.ndarray:
    """Return ensemble member probabilities as a [K, n] array (K >= 1), or raise."""
    try:
        stacked = np.asarray(members)
    except ValueError as exc:  # ragged lists of arrays
        raise EvaluationInputError(f"ensemble members must all have the same length ({exc})") from None
    if stacked.dtype == object:
        raise EvaluationInputError("ensemble members must all have the same length")
    if stacked.ndim == 1:
        stacked = stacked[None, :]
    if stacked.ndim != 2 or stacked.shape[0] == 0:
        raise EvaluationInputError(f"ensemble members must be a [K, n] array, got shape {stacked.shape}")
    for k in range(stacked.shape[0]):
        as_probability(stacked[k], name=f"ensemble member {k}")
    if not np.issubdtype(stacked.dtype, np.floating):
        stacked = stacked.astype(np.float32)
    return stacked


def as_label(label: ArrayLike, n: int) -> np.ndarray:
    """Return the collision label (switch state) as a bool array of length n, or raise."""
    y = np.asarray(label)
    if y.ndim != 1 or y.shape[0] != n:
        raise EvaluationInputError(f"label must be 1-D with {n} samples (as the probability), got {y.shape}")
    if y.dtype == np.bool_:
        return y
    if not np.issubdtype(y.dtype, np.number):
        raise EvaluationInputError(f"label must be bool or 0/1, got dtype {y.dtype}")
    if not np.isin(y, (0, 1)).all():
        raise EvaluationInputError("label must contain only 0 and 1 (collision switch off/on)")
    return y.astype(bool)


def check_dt(dt_s: float) -> float:
    """Return the sample period in seconds after checking it is finite and positive."""
    if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0):
        raise EvaluationInputError(f"dt_s (sample period, s) must be a positive number, got {dt_s!r}")
    return float(dt_s)


def check_threshold(threshold: float) -> float:
    """Return the alarm threshold after checking it is a probability in [0, 1]."""
    if not (isinstance(threshold, int | float) and 0.0 <= threshold <= 1.0):
        raise EvaluationInputError(f"threshold must be a probability in [0, 1], got {threshold!r}")
    return float(threshold)


def samples_from_ms(duration_ms: float, dt_s: float, name: str, minimum: int = 0) -> int:
    """Convert a duration in ms to a whole number of samples; raise if it is not a whole number."""
    if not (isinstance(duration_ms, int | float) and math.isfinite(duration_ms)):
        raise EvaluationInputError(f"{name} must be a finite number of ms, got {duration_ms!r}")
    exact = duration_ms * 1e-3 / dt_s
    samples = round(exact)
    if abs(exact - samples) > 1e-6 * max(1.0, abs(exact)):
        raise EvaluationInputError(
            f"{name} = {duration_ms} ms is not a whole number of samples at dt_s = {dt_s} s"
        )
    if samples < minimum:
        raise EvaluationInputError(f"{name} = {duration_ms} ms is below the minimum of {minimum} sample(s)")
    return int(samples)
