"""Fitting the model-based detector (MOB + friction, reference/003 eq. 18) on training recordings.

The friction model and the per-joint residual statistics are the detector's own least-squares fit
(`MOBFrictionDetector.fit_friction`); the 'ksigma' policy then picks k from a grid for the best
event F1 on the training recordings, the 'budget' policy the smallest k whose false alarms per
free-motion hour there stay within the budget, both judged by the evaluation contract
(pipelines.evaluate).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pipelines.data.recording import Recording
from pipelines.evaluate import evaluate_many
from pipelines.models.base import DetectorError
from pipelines.models.mob import P_AT_THRESHOLD, MOBFrictionDetector, probability_from_ratio


def fit_mob(detector: MOBFrictionDetector, recordings: Sequence[Recording], **options: Any) -> dict[str, Any]:
    """Fit friction, σ and the thresholds of the detector's policy; return the fit summary."""
    if options:
        raise DetectorError(f"unknown fit options for 'mob': {sorted(options)}")
    summary = detector.fit_friction(recordings)
    table: list[dict[str, Any]] = []
    if detector.cfg.policy != "paper":
        k, table = choose_k(detector, recordings)
        if detector.cfg.policy == "budget":
            k = budget_k(table, detector.cfg.fp_budget_per_h)
        detector.set_k(k)
    state = detector.state
    assert state is not None
    return {**summary, "state": state.to_json(), "k_search": table,
            "training": training_detection(detector, recordings)}


def training_detection(detector: MOBFrictionDetector, recordings: Sequence[Recording]) -> dict[str, Any] | None:
    """Return what the fitted thresholds detect on the recordings they were fitted on (events, detected, FPn/h).

    Judged as `choose_k` judges a k (the config's onset tolerance and grace), so a policy that keeps
    its false-alarm budget by detecting almost nothing shows it at once. None for recordings of
    several rates (one timeline needs one rate).
    """
    rates = {r.header.rate_hz for r in recordings}
    if len(rates) != 1:
        return None
    dt_s = 1.0 / rates.pop()
    cfg = detector.cfg
    parts = [(probability_from_ratio(detector.settled_ratio(r), r.segment_start), r.collision, r.header.tool_mass_kg,
              r.segment_start) for r in recordings]
    report = evaluate_many(parts, threshold=P_AT_THRESHOLD, cf_ms=dt_s * 1e3, grace_ms=cfg.grace_ms,
                           onset_tolerance_ms=cfg.onset_tolerance_ms, dt_s=dt_s)
    return {"events": report.events, "detected": report.detected, "fpn_per_hour": report.fpn_per_hour,
            "free_motion_hours": report.free_motion_hours}


def choose_k(detector: MOBFrictionDetector, recordings: Sequence[Recording]) -> tuple[float, list[dict[str, Any]]]:
    """Pick k on the grid: best event F1, then fewest false alarms, then the smallest (most sensitive).

    Expects thresholds at 1 σ (`set_k(1)`); returns k and one row per grid value.
    """
    rates = {r.header.rate_hz for r in recordings}
    if len(rates) != 1:
        raise DetectorError(f"ksigma needs training recordings of one rate, got {sorted(rates)} Hz")
    dt_s = 1.0 / rates.pop()
    cfg = detector.cfg
    ratios = [(detector.settled_ratio(r), r) for r in recordings]
    table = []
    for k in cfg.k_grid:
        parts = [(probability_from_ratio(m / k, r.segment_start), r.collision, r.header.tool_mass_kg,
                  r.segment_start) for m, r in ratios]
        report = evaluate_many(parts, threshold=P_AT_THRESHOLD, cf_ms=dt_s * 1e3, grace_ms=cfg.grace_ms,
                               onset_tolerance_ms=cfg.onset_tolerance_ms, dt_s=dt_s)
        denom = 2 * report.detected + report.missed + report.false_positives
        table.append({"k": k, "events": report.events, "detected": report.detected,
                      "false_positives": report.false_positives, "fpn_per_hour": report.fpn_per_hour or 0.0,
                      "event_f1": 2 * report.detected / denom if denom else 0.0})
    best = max(table, key=lambda row: (row["event_f1"], -row["false_positives"], -row["k"]))
    return float(best["k"]), table


def budget_k(table: Sequence[dict[str, Any]], budget_per_h: float) -> float:
    """Return the smallest k of a `choose_k` table whose training FPn per free-motion hour is ≤ the budget.

    When no k on the grid keeps the budget, the largest k (fewest false alarms) is returned.
    """
    within = [row["k"] for row in table if row["fpn_per_hour"] <= budget_per_h]
    return float(min(within)) if within else float(max(row["k"] for row in table))
