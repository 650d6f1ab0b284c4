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
from pipelines.models.base import load_detector
from pipelines.report.evidence import scored_events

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
    detector = load_detector(model_dir)
    out = []
    for part in scored_events(list(recordings), lambda r: np.asarray(detector.score(r), dtype=np.float32),
                              threshold, cf_ms, grace_ms):
        rec, events = part.recording, part.events.events
        dt_ms = 1e3 / rec.header.rate_hz
        for start, stop, delay in zip(events.start, events.stop, part.delays_ms(), strict=True):
            out.append(EventDelay(rec.header.tool_mass_kg, float(stop - start) * dt_ms, delay))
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
