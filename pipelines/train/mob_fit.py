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

import numpy as np

from pipelines.data.recording import Recording
from pipelines.evaluate import evaluate_many
from pipelines.models.base import DetectorError
from pipelines.models.mob import P_AT_THRESHOLD, MOBConfig, MOBFrictionDetector, probability_from_ratio


def fit_mob(detector: MOBFrictionDetector, recordings: Sequence[Recording], **options: Any) -> dict[str, Any]:
    """Fit friction, σ and the thresholds of the detector's policy; return the fit summary.

    The summary's `training` says what the fitted thresholds detect on these recordings (events,
    detected, false positives, FPn/h), judged as `choose_k` judges a k, so a policy that keeps its
    false-alarm budget by detecting almost nothing shows it at once; None for recordings of several
    rates (one timeline needs one rate).
    """
    if options:
        raise DetectorError(f"unknown fit options for 'mob': {sorted(options)}")
    summary = detector.fit_friction(recordings)
    table: list[dict[str, Any]] = []
    training: dict[str, Any] | None = None
    if detector.cfg.policy != "paper":
        k, table = choose_k(detector, recordings)
        if detector.cfg.policy == "budget":
            k = budget_k(table, detector.cfg.fp_budget_per_h)
        detector.set_k(k)
        training = _without(next(row for row in table if row["k"] == k), "k", "event_f1")
    elif len({r.header.rate_hz for r in recordings}) == 1:
        training = _judged([(detector.settled_ratio(r), r) for r in recordings], detector.cfg)
    state = detector.state
    assert state is not None
    return {**summary, "state": state.to_json(), "k_search": table, "training": training}


def _without(row: dict[str, Any], *keys: str) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k not in keys}


def _judged(ratios: Sequence[tuple[np.ndarray, Recording]], cfg: MOBConfig) -> dict[str, Any]:
    """Events, detected, false positives, FPn/h of threshold ratios (alarm at ratio ≥ 1) on recordings of one rate."""
    dt_s = 1.0 / ratios[0][1].header.rate_hz
    parts = [(probability_from_ratio(m, r.segment_start), r.collision, r.header.tool_mass_kg, r.segment_start)
             for m, r in ratios]
    report = evaluate_many(parts, threshold=P_AT_THRESHOLD, cf_ms=dt_s * 1e3, grace_ms=cfg.grace_ms,
                           onset_tolerance_ms=cfg.onset_tolerance_ms, dt_s=dt_s)
    return {"events": report.events, "detected": report.detected, "false_positives": report.false_positives,
            "fpn_per_hour": report.fpn_per_hour or 0.0}


def choose_k(detector: MOBFrictionDetector, recordings: Sequence[Recording]) -> tuple[float, list[dict[str, Any]]]:
    """Pick k on the grid: best event F1, then fewest false alarms, then the smallest (most sensitive).

    Expects thresholds at 1 σ (`set_k(1)`); returns k and one row per grid value.
    """
    rates = {r.header.rate_hz for r in recordings}
    if len(rates) != 1:
        raise DetectorError(f"ksigma needs training recordings of one rate, got {sorted(rates)} Hz")
    ratios = [(detector.settled_ratio(r), r) for r in recordings]
    table = []
    for k in detector.cfg.k_grid:
        row = _judged([(m / k, r) for m, r in ratios], detector.cfg)
        denom = 2 * row["detected"] + (row["events"] - row["detected"]) + row["false_positives"]
        table.append({"k": k, **row, "event_f1": 2 * row["detected"] / denom if denom else 0.0})
    best = max(table, key=lambda row: (row["event_f1"], -row["false_positives"], -row["k"]))
    return float(best["k"]), table


def budget_k(table: Sequence[dict[str, Any]], budget_per_h: float) -> float:
    """Return the smallest k of a `choose_k` table whose training FPn per free-motion hour is ≤ the budget.

    When no k on the grid keeps the budget, the largest k (fewest false alarms) is returned.
    """
    within = [row["k"] for row in table if row["fpn_per_hour"] <= budget_per_h]
    return float(min(within)) if within else float(max(row["k"] for row in table))
