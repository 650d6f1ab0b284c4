"""Detection figures on the real M0609 logs: events as the labels count them, operating points by FP budget.

An *event* on a real log is a labelled run of the collision switch in its file, whatever the
observer restarts (``seg_break``) inside it: the logs' README counts them so (log 7: 154), while
the generic contract, which ends a run at every segment start, would count a run cut by a restart
twice. Scores are evaluated on the file's timeline with no segment cuts; a learned detector
already scores 0 in the first 40 ms after each restart, so no alarm run straddles one.

Detectors are compared at an equal false-alarm rate, not at one threshold: ``threshold_for_budget``
finds the lowest threshold whose FPn per free-motion hour stays within a budget on given logs
(free motion = outside every event's detection window), so a calibration on training logs can be
judged on validation logs, and ``at_budget`` reports DD/DF where each detector spends the same
false alarms on the logs themselves.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict

from pipelines.data.recording import Recording
from pipelines.evaluate import DetectionReport, evaluate_many

__all__ = ["ONSET_TOLERANCE_MS", "GRACE_MS", "CF_MS", "DF_GOAL", "RealFigures", "at_budget", "at_miss_budget",
           "figures", "least_missed", "miss_curve", "real_report", "threshold_for_budget"]

#: Labels come from a hand-held switch and rise 0–20 samples (≤ 200 ms) before the torque response.
ONSET_TOLERANCE_MS = 200.0
GRACE_MS = 50.0
#: The continuous filter reported beside no filter (t_c = 30 ms: 3 samples at 100 Hz).
CF_MS = 30.0
#: The goal's detection-failure rate (missed / events) for the shipped recipe on the real validation logs.
DF_GOAL = 0.025
#: Thresholds the miss curve is read at: 0.25 steps in logit from p = 4.5e-5 to 1 − 8.3e-7 (float32-distinct).
MISS_GRID = (1.0 / (1.0 + np.exp(-np.arange(-10.0, 14.0 + 1e-9, 0.25)))).astype(np.float32)


class RealFigures(BaseModel):
    """One detector's figures on real logs at one threshold and CF (delays in ms, rates per free hour)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    threshold: float
    cf_ms: float
    events: int
    missed: int
    dd_median_ms: float | None
    dd_p95_ms: float | None
    false_positives: int
    free_motion_hours: float
    fpn_per_hour: float | None
    roc_auc: float | None


def real_report(scores: Sequence[np.ndarray], recordings: Sequence[Recording], threshold: float,
                cf_ms: float = 0.0) -> DetectionReport:
    """Evaluate per-sample scores in [0, 1] of real logs: one timeline per file, events = labelled runs."""
    dt_s = 1.0 / recordings[0].header.rate_hz
    parts = [(np.asarray(s, dtype=np.float32), r.collision, r.header.tool_mass_kg, None)
             for s, r in zip(scores, recordings, strict=True)]
    return evaluate_many(parts, threshold=threshold, cf_ms=max(cf_ms, dt_s * 1e3), grace_ms=GRACE_MS,
                         onset_tolerance_ms=ONSET_TOLERANCE_MS, dt_s=dt_s)


def figures(scores: Sequence[np.ndarray], recordings: Sequence[Recording], threshold: float,
            cf_ms: float = 0.0) -> RealFigures:
    """Return missed/events, DD median and p95, FPn/h and ROC-AUC at `threshold` and CF `cf_ms` (ms)."""
    rep = real_report(scores, recordings, threshold, cf_ms)
    delay = rep.detection_delay_ms
    return RealFigures(threshold=threshold, cf_ms=cf_ms, events=rep.events, missed=rep.missed,
                       dd_median_ms=delay.median, dd_p95_ms=delay.p95, false_positives=rep.false_positives,
                       free_motion_hours=rep.free_motion_hours, fpn_per_hour=rep.fpn_per_hour,
                       roc_auc=rep.roc_auc)


def _candidates(scores: Sequence[np.ndarray], recordings: Sequence[Recording]) -> np.ndarray:
    """Distinct score values seen outside labelled collisions, ascending (where FPn can change)."""
    free = np.concatenate([np.asarray(s, dtype=np.float32)[~np.asarray(r.collision, dtype=bool)]
                           for s, r in zip(scores, recordings, strict=True)])
    values = np.unique(free)
    return values[(values > 0) & (values < 1)]


def threshold_for_budget(scores: Sequence[np.ndarray], recordings: Sequence[Recording], budget_per_h: float,
                         cf_ms: float = 0.0) -> float:
    """Return the lowest threshold whose FPn per free-motion hour on these logs is ≤ `budget_per_h`.

    Bisection over the distinct free-motion score values (FPn falls as the threshold rises, up
    to the odd non-monotone step); when no value keeps the budget the highest one is returned.
    """
    values = _candidates(scores, recordings)
    if values.size == 0:
        return 0.5
    lo, hi = 0, values.size - 1
    while lo < hi:
        mid = (lo + hi) // 2
        rate = real_report(scores, recordings, float(values[mid]), cf_ms).fpn_per_hour or 0.0
        if rate <= budget_per_h:
            hi = mid
        else:
            lo = mid + 1
    return float(values[lo])


def at_budget(scores: Sequence[np.ndarray], recordings: Sequence[Recording], budget_per_h: float,
              cf_ms: float = 0.0) -> RealFigures:
    """Return the figures at the threshold that spends `budget_per_h` false alarms on these same logs."""
    return figures(scores, recordings, threshold_for_budget(scores, recordings, budget_per_h, cf_ms), cf_ms)


def miss_curve(scores: Sequence[np.ndarray], recordings: Sequence[Recording],
               cf_ms: float = 0.0) -> list[RealFigures]:
    """Return the figures at every threshold of MISS_GRID, ascending.

    Misses do not fall monotonically as the threshold drops: below some threshold the score sits
    above it through free motion, alarm runs start before an event's window and the event is
    missed again. So the goal's points are read off the whole curve, not bisected.
    """
    return [figures(scores, recordings, float(t), cf_ms) for t in MISS_GRID]


def least_missed(curve: Sequence[RealFigures]) -> RealFigures:
    """Return the point with the fewest misses; of equals, the highest threshold (fewest false alarms)."""
    fewest = min(f.missed for f in curve)
    return max((f for f in curve if f.missed == fewest), key=lambda f: f.threshold)


def at_miss_budget(curve: Sequence[RealFigures], df: float = DF_GOAL) -> RealFigures | None:
    """Return the highest-threshold point that misses at most ⌊df · events⌋ events, None if no threshold does."""
    within = [f for f in curve if f.missed <= int(df * f.events + 1e-9)]
    return max(within, key=lambda f: f.threshold) if within else None
