"""Collision events and alarm runs on a sampled timeline (1 kHz by default).

A *run* is a maximal stretch of consecutive True samples inside one segment; a segment break
(a new recording or a gap) always ends a run. A *collision event* is a run of label == 1.
Indices are sample numbers; ``stop`` is one past the last sample of the run.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from pipelines.evaluate._checks import as_label
from pipelines.evaluate.errors import EvaluationInputError

__all__ = ["Runs", "collision_events", "runs_of", "segment_bounds", "segment_start_mask"]


class Runs(NamedTuple):
    """Maximal runs of True samples: ``start[i]`` first sample, ``stop[i]`` one past the last."""

    start: np.ndarray
    stop: np.ndarray

    @property
    def size(self) -> int:
        """Return the number of runs."""
        return int(self.start.shape[0])


def segment_start_mask(segments: ArrayLike | None, n: int) -> np.ndarray:
    """Return a bool array of length n, True at the first sample of every segment (always at 0).

    ``segments`` is None (one segment), a bool array of length n (True where a segment starts),
    or a strictly increasing sequence of segment start offsets in [0, n).
    """
    mask = np.zeros(n, dtype=bool)
    if n:
        mask[0] = True
    if segments is None:
        return mask
    seg = np.asarray(segments)
    if seg.dtype == np.bool_:
        if seg.shape != (n,):
            raise EvaluationInputError(f"segment_start mask must have shape ({n},), got {seg.shape}")
        return mask | seg
    if seg.size == 0:
        return mask
    if seg.ndim != 1 or not np.issubdtype(seg.dtype, np.integer):
        raise EvaluationInputError("segments must be a bool mask or a 1-D list of integer sample offsets")
    if seg[0] < 0 or seg[-1] >= n or (seg.size > 1 and not (np.diff(seg) > 0).all()):
        raise EvaluationInputError(f"segment offsets must be strictly increasing within [0, {n})")
    mask[seg] = True
    return mask


def runs_of(mask: np.ndarray, segment_start: np.ndarray) -> Runs:
    """Return the maximal runs of True in ``mask``, split wherever ``segment_start`` is True."""
    m = np.asarray(mask, dtype=bool).view(np.int8)
    edges = np.diff(m, prepend=np.int8(0), append=np.int8(0))
    start, stop = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    cuts = np.flatnonzero(segment_start)
    cuts = cuts[cuts > 0]
    cuts = cuts[(m[cuts] & m[cuts - 1]).astype(bool)]  # segment starts that fall inside a run
    if cuts.size:
        start = np.sort(np.concatenate([start, cuts]))
        stop = np.sort(np.concatenate([stop, cuts]))
    return Runs(start, stop)


def segment_bounds(index: np.ndarray, segment_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (first sample, one past last sample) of the segment holding each sample index."""
    starts = np.flatnonzero(segment_start)
    stops = np.append(starts[1:], segment_start.shape[0])
    k = np.searchsorted(starts, index, side="right") - 1
    return starts[k], stops[k]


def collision_events(label: ArrayLike, segments: ArrayLike | None = None) -> Runs:
    """Return the collision events: maximal runs of label == 1 (tool switch pressed) per segment."""
    y = np.asarray(label)
    if y.ndim != 1 or y.shape[0] == 0:
        raise EvaluationInputError(f"label must be a non-empty 1-D array, got shape {y.shape}")
    y = as_label(y, y.shape[0])
    return runs_of(y, segment_start_mask(segments, y.shape[0]))
