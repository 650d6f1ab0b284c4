"""The data mixture of reference/003 §IV: target free motion (label 0) + source collisions (label 1).

Beyond the paper, an optional share of source free motion (label 0, from the same source collision
recordings) keeps the network from learning "looks like a source unit" as a sign of collision: a
shortcut that makes DD/DF measured on source collisions meaningless (alarms already on at onset).

The target's upload is split by time, never shuffled: the last `holdout_s` seconds are the
holdout that judges false alarms, the `select_s` before it a selection slice (collision-ratio
search, threshold calibration); only what precedes is trained on. Source collision recordings are
split by time too: their last share is held out to measure detection (DD, DF). The mixture holds
n_S = round(r_col · n_T) source collision windows for n_T target windows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from pipelines.data.recording import Recording, content_hash
from pipelines.features.scaler import MinMaxScaler
from pipelines.train.config import TrainConfigError
from pipelines.train.data import WindowSet, build_windows


class MixtureError(ValueError):
    """Inputs that cannot make a fine-tuning mixture (too short, labelled target, no collisions)."""


@dataclass
class TimeSplit:
    """Recordings cut by time into the part trained on and the parts only ever evaluated."""

    train: list[Recording]
    select: list[Recording] = field(default_factory=list)
    holdout: list[Recording] = field(default_factory=list)

    def hashes(self) -> dict[str, list[str]]:
        """Return the content sha256 of every slice, by role (the holdout-never-trained check)."""
        return {role: [content_hash(r) for r in getattr(self, role)] for role in ("train", "select", "holdout")}


def _cut_from_end(recordings: Sequence[Recording], seconds: float) -> tuple[list[Recording], list[Recording]]:
    """Return (before, last `seconds` of the upload), walking back from the last recording."""
    before: list[Recording] = list(recordings)
    tail: list[Recording] = []
    remaining = seconds
    while before and remaining > 0:
        rec = before.pop()
        n_tail = int(round(remaining * rec.header.rate_hz))
        if n_tail >= len(rec):
            tail.insert(0, rec)
            remaining -= rec.duration_s
            continue
        before.append(rec.slice(0, len(rec) - n_tail))
        tail.insert(0, rec.slice(len(rec) - n_tail, len(rec)))
        remaining = 0
    return before, tail


def split_target(recordings: Sequence[Recording], holdout_s: float, select_s: float = 0.0,
                 min_train_s: float = 60.0) -> TimeSplit:
    """Split a target upload (recordings in time order) into train / select / holdout by time."""
    for rec in recordings:
        if rec.collision.any():
            raise MixtureError(f"target recording of {rec.header.serial} ({rec.header.scenario}) has collision "
                               "labels; an EOL upload must be free motion only")
    before, holdout = _cut_from_end(recordings, holdout_s)
    train, select = _cut_from_end(before, select_s)
    trained = sum(r.duration_s for r in train)
    if trained < min_train_s:
        total = sum(r.duration_s for r in recordings)
        raise MixtureError(f"target upload of {total / 60:.1f} min leaves {trained / 60:.1f} min to train on after a "
                           f"{holdout_s / 60:g} min holdout and {select_s / 60:g} min selection slice; "
                           f"need at least {min_train_s / 60:g} min")
    return TimeSplit(train, select, holdout)


def free_cut(label: np.ndarray, index: int) -> int:
    """Return the first cut >= `index` that splits no collision event (label not on at both cut − 1 and cut)."""
    if index <= 0:
        return 0
    inside = label[index - 1:-1] & label[index:]
    free = np.flatnonzero(~inside)
    return index + int(free[0]) if len(free) else len(label)


def split_source(recordings: Sequence[Recording], holdout_fraction: float) -> TimeSplit:
    """Split each source collision recording by time: first part for the mixture, last part held out.

    The cut moves forward to the first moment no collision is running, so no event is split in two
    (a held-out event whose onset lies in the training part could be neither trained on nor detected).
    """
    if not 0 < holdout_fraction < 1:
        raise MixtureError(f"source holdout fraction must be in (0, 1), got {holdout_fraction}")
    train, holdout = [], []
    for rec in recordings:
        cut = free_cut(rec.collision, int(len(rec) * (1 - holdout_fraction)))
        if cut >= len(rec):
            raise MixtureError(f"source recording of {rec.header.serial} ({rec.header.scenario}) is in collision "
                               "from the holdout cut to its end; nothing to hold out")
        train.append(rec.slice(0, cut))
        holdout.append(rec.slice(cut, len(rec)))
    return TimeSplit(train, [], holdout)


def source_windows(recordings: Sequence[Recording], input_version: str,
                   scaler: MinMaxScaler) -> tuple[WindowSet, WindowSet]:
    """Return the scaled training-grid windows of source collision recordings: (collision, free motion)."""
    windows = build_windows(recordings, input_version, scaler)
    if len(windows) == 0 or not bool(windows.labels.any()):
        raise MixtureError("the source collision pool has no labelled collision window")
    hit = windows.labels == 1
    return WindowSet(windows.windows[hit], windows.labels[hit]), WindowSet(windows.windows[~hit], windows.labels[~hit])


def collision_windows(recordings: Sequence[Recording], input_version: str, scaler: MinMaxScaler) -> WindowSet:
    """Return the scaled training-grid windows of `recordings` whose label is collision."""
    return source_windows(recordings, input_version, scaler)[0]


def free_windows(recordings: Sequence[Recording], input_version: str, scaler: MinMaxScaler) -> WindowSet:
    """Return the scaled training-grid windows of target free motion, all labelled 0."""
    try:
        windows = build_windows(recordings, input_version, scaler)
    except TrainConfigError as exc:
        raise MixtureError(str(exc)) from None
    return WindowSet(windows.windows, torch.zeros(len(windows), dtype=torch.long))


def _draw(pool: WindowSet, n: int, generator: torch.Generator) -> WindowSet:
    """Return n windows of `pool`: without replacement while it is large enough, with replacement beyond."""
    index = torch.randperm(len(pool), generator=generator)[:n] if n <= len(pool) else \
        torch.randint(len(pool), (n,), generator=generator)
    return WindowSet(pool.windows[index], pool.labels[index])


def mix(target: WindowSet, collisions: WindowSet | None, collision_ratio: float, seed: int,
        source_free: WindowSet | None = None, source_free_ratio: float = 0.0) -> WindowSet:
    """Return target windows plus round(r_col · n_T) source collision windows drawn with `seed`.

    r_col = 0 is the free-motion-only variant. With `source_free`, round(source_free_ratio · n_T)
    source free-motion windows (label 0) are added too; they do not count in r_col.
    """
    if collision_ratio < 0:
        raise MixtureError(f"collision ratio must be >= 0, got {collision_ratio}")
    if source_free_ratio < 0:
        raise MixtureError(f"source free ratio must be >= 0, got {source_free_ratio}")
    generator = torch.Generator().manual_seed(int(seed))
    parts = [target]
    n_s = int(round(collision_ratio * len(target)))
    if n_s > 0 and collisions is not None:
        parts.append(_draw(collisions, n_s, generator))
    n_f = int(round(source_free_ratio * len(target)))
    if n_f > 0 and source_free is not None and len(source_free):
        parts.append(_draw(source_free, n_f, generator))
    if len(parts) == 1:
        return target
    return WindowSet(torch.cat([p.windows for p in parts]), torch.cat([p.labels for p in parts]))


def sample_count(windows: WindowSet) -> tuple[int, int]:
    """Return (target windows, collision windows) of a mixture: (label 0, label 1) counts."""
    ones = int(windows.labels.sum())
    return len(windows) - ones, ones


def describe(split: TimeSplit) -> dict[str, float]:
    """Return the minutes in each part of a split."""
    return {role: float(np.sum([r.duration_s for r in getattr(split, role)]) / 60)
            for role in ("train", "select", "holdout")}
