"""Which collisions cost a unit model its delay: per-event delays on the gates' source holdout.

The gates' DD and DF come from the held-out last part of every source collision recording (the job's
own `split_source`). Each event there is classed by how long its label lasts (the twin's impacts last
10–50 ms, its pushes up to 2 s) and by tool; the table says where the misses and the slow detections are.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from pipelines.data.recording import Recording
from pipelines.evaluate.events import segment_start_mask
from pipelines.evaluate.metrics import alarm_outcome
from pipelines.evaluate.scoring import score_recordings
from pipelines.models.base import load_detector

#: Label-length classes (ms): impacts, short pushes, long pushes.
DURATION_BINS_MS = ((0.0, 60.0, "impact (< 60 ms)"), (60.0, 500.0, "short push (60–500 ms)"),
                    (500.0, float("inf"), "long push (≥ 500 ms)"))


class EventDelay(NamedTuple):
    """One held-out collision: tool, label length (ms) and delay (ms; None when missed)."""

    tool_kg: float
    duration_ms: float
    delay_ms: float | None


def event_delays(model_dir: Path, recordings: Sequence[Recording], threshold: float, cf_ms: float,
                 grace_ms: float) -> list[EventDelay]:
    """Return every collision event of `recordings` with the model's delay at the gates' settings."""
    out = []
    for rec, part in zip(recordings, score_recordings([load_detector(model_dir)], recordings), strict=True):
        dt_ms = 1e3 / rec.header.rate_hz
        start = segment_start_mask(part.segments, len(rec))
        outcome = alarm_outcome(np.asarray(part.probability), rec.collision.astype(bool), start, threshold,
                                max(1, round(cf_ms / dt_ms)), round(grace_ms / dt_ms), 0)
        for i in range(outcome.events.size):
            first = int(outcome.first_alarm[i])
            length = float(outcome.events.stop[i] - outcome.events.start[i]) * dt_ms
            delay = None if first < 0 else max(first - int(outcome.events.start[i]), 0) * dt_ms
            out.append(EventDelay(rec.header.tool_mass_kg, length, delay))
    return out


class DelayRow(NamedTuple):
    """Events of one label-length class: how many, how many missed, mean and p95 delay (ms)."""

    label: str
    events: int
    missed: int
    dd_mean_ms: float | None
    dd_p95_ms: float | None


def delay_table(events: Sequence[EventDelay]) -> list[DelayRow]:
    """Return one row per label-length class (all tools together) and one for all events."""
    rows = []
    for lo, hi, label in (*DURATION_BINS_MS, (0.0, float("inf"), "all")):
        chosen = [e for e in events if lo <= e.duration_ms < hi]
        delays = np.array([e.delay_ms for e in chosen if e.delay_ms is not None])
        rows.append(DelayRow(label, len(chosen), sum(e.delay_ms is None for e in chosen),
                             float(delays.mean()) if delays.size else None,
                             float(np.percentile(delays, 95)) if delays.size else None))
    return rows
