"""The evaluation contract: DD / DF / FPn, per-sample quality and bounds (DESIGN §3.4).

For each collision event (a run of label == 1, onset at sample ``o``, label back to 0 at sample
``e``) the *detection window* is samples [o − tolerance, e + grace), clipped to the event's
segment. The event is detected when an alarm run *starts* inside its window; DD is that start
minus the onset in ms (an alarm inside the early tolerance counts as DD = 0). An alarm run that
is already on when the window opens belongs to the earlier alarm, so it does not detect the
event. Every alarm run that starts outside all windows is one false positive (the robot stops at
its first sample), and free motion is the time outside all windows. Everything is vectorized:
the cost is a few passes over the samples plus two sorts for the AUCs.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from pipelines.evaluate._checks import as_label, as_members, check_dt, check_threshold, samples_from_ms
from pipelines.evaluate.bounds import clopper_pearson_upper, poisson_rate_upper
from pipelines.evaluate.errors import EvaluationInputError
from pipelines.evaluate.events import Runs, runs_of, segment_bounds, segment_start_mask
from pipelines.evaluate.ranking import confusion_at, ranking_aucs
from pipelines.evaluate.report import DelayStats, DetectionReport, SampleMetrics
from pipelines.evaluate.streaming import continuous_filter

__all__ = ["EventOutcome", "RecordingScores", "evaluate_detection", "evaluate_many", "event_outcome"]


class RecordingScores(NamedTuple):
    """One recording's scores: probability [n] (or [K, n] ensemble members), label [n], tool mass."""

    probability: ArrayLike
    label: ArrayLike
    tool_kg: float
    segments: ArrayLike | None = None


@dataclass(frozen=True)
class EventOutcome:
    """Event-level result on one timeline: events, first alarm per event (−1 = missed), FPn."""

    events: Runs
    first_alarm: np.ndarray
    false_positives: int
    free_samples: int

    @property
    def detected(self) -> np.ndarray:
        """Return a bool per event: an alarm started inside its detection window."""
        return self.first_alarm >= 0

    def delays_samples(self) -> np.ndarray:
        """Return the detection delay of each detected event in samples (never negative)."""
        hit = self.detected
        return np.maximum(self.first_alarm[hit] - self.events.start[hit], 0)


@dataclass(frozen=True)
class _Settings:
    threshold: float
    cf_ms: float
    grace_ms: float
    onset_tolerance_ms: float
    dt_s: float
    cf_samples: int
    grace_samples: int
    tolerance_samples: int
    sample_thresholds: tuple[float, ...]


def _settings(threshold: float, cf_ms: float, grace_ms: float, onset_tolerance_ms: float,
              dt_s: float, sample_thresholds: Sequence[float]) -> _Settings:
    dt = check_dt(dt_s)
    return _Settings(
        threshold=check_threshold(threshold), cf_ms=float(cf_ms), grace_ms=float(grace_ms),
        onset_tolerance_ms=float(onset_tolerance_ms), dt_s=dt,
        cf_samples=samples_from_ms(cf_ms, dt, "cf_ms", minimum=1),
        grace_samples=samples_from_ms(grace_ms, dt, "grace_ms"),
        tolerance_samples=samples_from_ms(onset_tolerance_ms, dt, "onset_tolerance_ms"),
        sample_thresholds=tuple(sorted(check_threshold(t) for t in sample_thresholds)),
    )


def _union_cover(win_lo: np.ndarray, win_hi: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, int]:
    """Return (is each point inside some window, total samples covered) for windows sorted by start."""
    if win_lo.size == 0:
        return np.zeros(points.shape[0], dtype=bool), 0
    reach = np.maximum.accumulate(win_hi)  # furthest window end among windows opened so far
    before = np.concatenate([[win_lo[0]], reach[:-1]])
    covered = int(np.sum(np.maximum(win_hi - np.maximum(win_lo, before), 0)))
    k = np.searchsorted(win_lo, points, side="right") - 1
    inside = (k >= 0) & (reach[np.maximum(k, 0)] > points)
    return inside, covered


def event_outcome(alarms: np.ndarray, label: np.ndarray, segment_start: np.ndarray,
                  grace_samples: int, tolerance_samples: int) -> EventOutcome:
    """Match alarm runs to collision events on one timeline and count the false positives."""
    n = label.shape[0]
    events = runs_of(label, segment_start)
    seg_lo, seg_hi = segment_bounds(events.start, segment_start)
    win_lo = np.maximum(events.start - tolerance_samples, seg_lo)  # non-decreasing with the onsets
    win_hi = np.minimum(events.stop + grace_samples, seg_hi)
    alarm_starts = runs_of(alarms, segment_start).start
    # first alarm start at or after each window opens; the sentinel n never falls inside a window
    candidate = np.append(alarm_starts, n)[np.searchsorted(alarm_starts, win_lo, side="left")]
    hit = candidate < win_hi
    first_alarm = np.where(hit, candidate, -1).astype(np.int64)
    inside, covered = _union_cover(win_lo, win_hi, alarm_starts)
    return EventOutcome(events, first_alarm, int(np.count_nonzero(~inside)), n - covered)


def _delay_stats(delays_ms: np.ndarray) -> DelayStats:
    if delays_ms.size == 0:
        return DelayStats(mean=None, median=None, p95=None, max=None)
    return DelayStats(mean=float(delays_ms.mean()), median=float(np.median(delays_ms)),
                      p95=float(np.percentile(delays_ms, 95)), max=float(delays_ms.max()))


def _sample_metrics(
    score: np.ndarray, label: np.ndarray, thresholds: tuple[float, ...]
) -> list[SampleMetrics]:
    out = []
    for t in thresholds:
        c = confusion_at(score, label, t)
        out.append(SampleMetrics(threshold=t, tp=c.tp, fp=c.fp, fn=c.fn, tn=c.tn,
                                 precision=c.precision, recall=c.recall, f1=c.f1))
    return out


def _report(score: np.ndarray, label: np.ndarray, segment_start: np.ndarray, s: _Settings,
            members: int, recordings: int, tool_kg: float | None) -> DetectionReport:
    """Evaluate one (possibly concatenated) timeline of AND-ensemble scores."""
    alarms = continuous_filter(score > s.threshold, s.cf_samples, segment_start)
    outcome = event_outcome(alarms, label, segment_start, s.grace_samples, s.tolerance_samples)
    events = outcome.events.size
    detected = int(np.count_nonzero(outcome.detected))
    missed = events - detected
    hours = outcome.free_samples * s.dt_s / 3600.0
    fp = outcome.false_positives
    roc, pr = ranking_aucs(score, label)
    return DetectionReport(
        threshold=s.threshold, cf_ms=s.cf_ms, grace_ms=s.grace_ms,
        onset_tolerance_ms=s.onset_tolerance_ms, dt_s=s.dt_s, ensemble_members=members,
        tool_kg=tool_kg, recordings=recordings, samples=int(label.shape[0]),
        collision_samples=int(np.count_nonzero(label)), events=events, detected=detected,
        missed=missed, df_rate=missed / events if events else None,
        df_rate_upper95=clopper_pearson_upper(missed, events),
        detection_delay_ms=_delay_stats(outcome.delays_samples() * (s.dt_s * 1e3)),
        false_positives=fp, free_motion_hours=hours, fpn_per_hour=fp / hours if hours > 0 else None,
        fpn_per_hour_upper95=poisson_rate_upper(fp, hours),
        per_sample=_sample_metrics(score, label, s.sample_thresholds), roc_auc=roc, pr_auc=pr,
    )


def _prepare(part: RecordingScores, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Validate one recording; return (AND-ensemble score, label, segment starts, K members)."""
    try:
        members = as_members(part.probability)
        label = as_label(part.label, members.shape[1])
        segment_start = segment_start_mask(part.segments, members.shape[1])
    except EvaluationInputError as exc:
        raise EvaluationInputError(f"recording {index}: {exc}") from None
    score = members[0] if members.shape[0] == 1 else members.min(axis=0)
    return score, label, segment_start, int(members.shape[0])


def evaluate_detection(
    probability: ArrayLike,
    label: ArrayLike,
    *,
    threshold: float = 0.99,
    cf_ms: float = 1,
    grace_ms: float = 50,
    onset_tolerance_ms: float = 0,
    dt_s: float = 1e-3,
    segments: ArrayLike | None = None,
    tool_kg: float | None = None,
    sample_thresholds: Sequence[float] = (0.5, 0.99),
) -> DetectionReport:
    """Return DD (ms), DF, FPn per free-motion hour and per-sample quality of one recording.

    ``probability`` is the per-sample collision probability [n] at period ``dt_s`` s, or a
    [K, n] stack (list) of K ensemble members combined by AND. ``cf_ms`` is the continuous
    filter t_c (1 = none), ``grace_ms`` the time after the label falls in which an alarm still
    detects, ``onset_tolerance_ms`` how early before the labelled onset an alarm may start and
    still count. ``segments`` (bool mask or start offsets) splits the timeline into recordings.
    """
    if tool_kg is not None:
        return evaluate_many([RecordingScores(probability, label, tool_kg, segments)], threshold=threshold,
                             cf_ms=cf_ms, grace_ms=grace_ms, onset_tolerance_ms=onset_tolerance_ms,
                             dt_s=dt_s, sample_thresholds=sample_thresholds)
    s = _settings(threshold, cf_ms, grace_ms, onset_tolerance_ms, dt_s, sample_thresholds)
    score, y, seg, k = _prepare(RecordingScores(probability, label, math.nan, segments), 0)
    return _report(score, y, seg, s, k, 1, None)


def _as_record(part: RecordingScores | tuple, index: int) -> RecordingScores:
    try:
        return RecordingScores(*part)
    except TypeError:
        raise EvaluationInputError(
            f"recording {index} must be (probability, label, tool_kg[, segments]), got {type(part).__name__}"
        ) from None


def _check_tool(tool_kg: float, index: int) -> float:
    if not (isinstance(tool_kg, int | float) and math.isfinite(tool_kg) and tool_kg >= 0):
        raise EvaluationInputError(f"recording {index}: tool_kg must be a mass >= 0 kg, got {tool_kg!r}")
    return float(tool_kg)


def _concatenate(
    prepared: list[tuple[np.ndarray, np.ndarray, np.ndarray, int]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    score = np.concatenate([p[0] for p in prepared])
    label = np.concatenate([p[1] for p in prepared])
    seg = np.concatenate([p[2] for p in prepared])  # each recording's own mask starts True
    return score, label, seg


def evaluate_many(
    parts: Iterable[RecordingScores | tuple],
    *,
    threshold: float = 0.99,
    cf_ms: float = 1,
    grace_ms: float = 50,
    onset_tolerance_ms: float = 0,
    dt_s: float = 1e-3,
    sample_thresholds: Sequence[float] = (0.5, 0.99),
) -> DetectionReport:
    """Return the report over several recordings, with the same report per tool mass in ``per_tool``.

    Each part is a ``RecordingScores`` or a tuple (probability, label, tool_kg[, segments]).
    The recordings are joined with a segment break between them, so counts, free-motion hours
    and events add up exactly, DD statistics run over all detected events and FPn per hour over
    the total free-motion time. All parts must have the same number of ensemble members.
    """
    s = _settings(threshold, cf_ms, grace_ms, onset_tolerance_ms, dt_s, sample_thresholds)
    records = [_as_record(part, i) for i, part in enumerate(parts)]
    if not records:
        raise EvaluationInputError("evaluate_many needs at least one recording")
    tools = [_check_tool(r.tool_kg, i) for i, r in enumerate(records)]
    prepared = [_prepare(r, i) for i, r in enumerate(records)]
    members = {p[3] for p in prepared}
    if len(members) != 1:
        raise EvaluationInputError(f"recordings have different ensemble sizes {sorted(members)}")
    k = members.pop()
    per_tool = {}
    for kg in sorted(set(tools)):
        group = [p for p, t in zip(prepared, tools, strict=True) if t == kg]
        per_tool[kg] = _report(*_concatenate(group), s, k, len(group), kg)
    single_tool = tools[0] if len(per_tool) == 1 else None
    overall = _report(*_concatenate(prepared), s, k, len(prepared), single_tool)
    return overall.model_copy(update={"per_tool": per_tool})
