"""Render the sim-to-real result (JSON) as Markdown: rows per seed, medians per recipe, the verdict, the data.

The verdict per recipe is computed, not written: the goal for a shipped recipe on the
real validation logs is, at ≤ 30 FPn/h, DF ≤ 2.5 % and median DD ≤ 50 ms; a recipe meets it when the
median over seeds of its equal-budget operating point does. Hand-written notes (what limits the
transfer, what was tried) live in `<out stem>.notes.md` beside the output and are included verbatim.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence

from pipelines.experiments.sim_to_real_results import (
    BUDGET_PER_HOUR,
    CF_MS,
    ONSET_TOLERANCE_MS,
    RealMetrics,
    ResidualRow,
    Row,
    SimToRealResult,
)

__all__ = ["GOAL_DF", "GOAL_DD_MS", "meets_goal", "recipe_summary", "render_sim_to_real"]

GOAL_DF = 0.025
GOAL_DD_MS = 50.0


def _f(value: float | None, digits: int = 0) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _cells(m: RealMetrics) -> list[str]:
    cells = [f"{m.missed}/{m.events}", _f(m.dd_median_ms), _f(m.dd_p95_ms), _f(m.fpn_per_hour),
             _f(m.fpn_per_hour_cf), _f(m.roc_auc, 3)]
    b = m.at_budget
    if b is None:
        return cells + ["–"] * 3
    if not _within(b.fpn_per_hour):
        return cells + [f"none ({_f(b.fpn_per_hour)}/h at {b.threshold:.7g})", "–", "–"]
    return cells + [f"{b.threshold:.6g}", f"{b.missed}/{m.events}", _f(b.dd_median_ms)]


def _within(fpn_per_hour: float | None) -> bool:
    return fpn_per_hour is not None and fpn_per_hour <= BUDGET_PER_HOUR + 1e-9


def _median(values: Sequence[float | None]) -> float | None:
    have = [v for v in values if v is not None]
    return statistics.median(have) if have else None


def meets_goal(rows: Sequence[Row]) -> bool:
    """Return whether the seeds' median operating point at the false-alarm budget meets the goal."""
    points = [r.real.at_budget for r in rows if r.real.at_budget is not None]
    if not points or not all(_within(p.fpn_per_hour) for p in points):
        return False
    events = rows[0].real.events
    missed = _median([p.missed for p in points])
    dd = _median([p.dd_median_ms for p in points])
    return missed is not None and dd is not None and missed <= GOAL_DF * events and dd <= GOAL_DD_MS


def _rows_table(rows: Sequence[Row]) -> list[str]:
    out = [f"| recipe | seed | missed / events | DD median ms | DD p95 ms | FPn/h | FPn/h CF {CF_MS:g} ms | ROC-AUC "
           f"| thr. at ≤ {BUDGET_PER_HOUR:g} FPn/h | missed there | DD median there |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append("| " + " | ".join([r.label, str(r.seed), *_cells(r.real)]) + " |")
    return out


def recipe_summary(rows: Sequence[Row]) -> list[str]:
    """Return the per-recipe table (medians over seeds) of sim-to-real rows, as Markdown lines."""
    out = ["| recipe | seeds | median missed | median DD ms | median FPn/h | median FPn/h CF | median ROC-AUC "
           f"| median missed at ≤ {BUDGET_PER_HOUR:g}/h | median DD there | meets the goal |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for label in dict.fromkeys(r.label for r in rows):
        group = [r for r in rows if r.label == label]
        m = [r.real for r in group]
        b = [x.at_budget for x in m if x.at_budget is not None and _within(x.at_budget.fpn_per_hour)]
        cells = [label, str(len(group)), f"{_f(_median([x.missed for x in m]))}/{m[0].events}",
                 _f(_median([x.dd_median_ms for x in m])), _f(_median([x.fpn_per_hour for x in m])),
                 _f(_median([x.fpn_per_hour_cf for x in m])), _f(_median([x.roc_auc for x in m]), 3),
                 _f(_median([p.missed for p in b])), _f(_median([p.dd_median_ms for p in b])),
                 "yes" if meets_goal(group) else "no"]
        out.append("| " + " | ".join(cells) + " |")
    return out


def _twin_table(rows: Sequence[Row]) -> list[str]:
    out = ["| recipe | seed | missed / events | DD median ms | DD p95 ms | FPn/h | FPn/h CF | ROC-AUC |",
           "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.twin is not None:
            out.append("| " + " | ".join([r.label, str(r.seed), *_cells(r.twin)[:6]]) + " |")
    return out


def _contrast(row: ResidualRow, j: int) -> str:
    if row.p95_collision_nm is None or row.p95_free_nm is None:
        return "–"
    return f"{row.p95_collision_nm[j]:.0f} / {row.p95_free_nm[j]:.1f}"


def _velocity(row: ResidualRow, j: int) -> str:
    if row.p95_dq_err_collision is None or row.p95_dq_err_free is None:
        return "–"
    return f"{row.p95_dq_err_collision[j] * 1e3:.1f} / {row.p95_dq_err_free[j] * 1e3:.1f}"


def _residual_table(rows: Sequence[ResidualRow]) -> list[str]:
    out = ["| recordings | free min | std j1 | j2 | j3 | j4 | j5 | j6 | p95 coll / free j1 | j2 | j3 "
           "| p95 q̇ err coll / free j1 | j2 | j3 |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    out += ["| " + " | ".join([r.name, f"{r.minutes:g}", *(f"{x:.2f}" for x in r.std_nm),
                               *(_contrast(r, j) for j in range(3)), *(_velocity(r, j) for j in range(3))]) + " |"
            for r in rows]
    return out


def _pair(collision: list[float] | None, free: list[float] | None, j: int, scale: float, digits: int) -> str:
    if free is None:
        return "–"
    left = "–" if collision is None else f"{collision[j] * scale:.{digits}f}"
    return f"{left} / {free[j] * scale:.{digits}f}"


def _drive_table(rows: Sequence[ResidualRow]) -> list[str]:
    out = ["| recordings | lag ms j1 | j2 | j3 | q err after the lag, p95 coll / free mrad j1 | j2 | j3 "
           "| events / min | event s, median | per-event peak, median Nm j1 | j2 | j3 |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.lag_ms is None:
            continue
        events = ["–"] * 5 if r.event_peak_median_nm is None else [
            f"{r.events_per_minute:.1f}", f"{r.event_median_s:.2f}", *(f"{x:.1f}" for x in r.event_peak_median_nm[:3])]
        out.append("| " + " | ".join([r.name, *(f"{x:.1f}" for x in r.lag_ms[:3]),
                                      *(_pair(r.p95_q_err_collision, r.p95_q_err_free, j, 1e3, 2) for j in range(3)),
                                      *events]) + " |")
    return out


def _provenance(result: SimToRealResult) -> list[str]:
    p = result.provenance
    out = ["## How these numbers were made", "", f"- command: `{p.command}`", f"- commit: `{p.commit}`, "
           f"generated {p.generated_utc}, {p.wall_s:.0f} s (with caches)",
           f"- twin fleet: `{p.twin_config}` (twin config sha256 `{p.twin_config_sha256[:16]}`)",
           "- settings: " + ", ".join(f"{k} = {v}" for k, v in p.settings.items()), "", "Data (sha256, first 16):", ""]
    out += [f"- real `{name}`: `{digest[:16]}`" for name, digest in p.real_files.items()]
    out += [f"- twin `{name}`: `{digest[:16]}`" for name, digest in p.twin_files.items()]
    return out


def render_sim_to_real(result: SimToRealResult, notes: str = "") -> str:
    """Return the Markdown page of a sim-to-real result (notes, if given, follow the tables)."""
    u = result.upload
    lines = ["# The real M0609 as a new unit: sim-to-real transfer", "",
             "Generated by `fleet experiment sim-to-real` from the JSON beside this file; do not edit the tables.", "",
             f"Scored on the real validation logs (tool5kg_log7–9, 100 Hz): threshold 0.99, onset tolerance "
             f"{ONSET_TOLERANCE_MS:g} ms, grace 50 ms, FPn/h without CF and with CF {CF_MS:g} ms; an event is one "
             "labelled run (an observer restart inside it does not make two). The last three columns are the "
             f"operating point at an equal false-alarm rate (lowest threshold with ≤ {BUDGET_PER_HOUR:g} FPn/h, "
             "chosen on these logs: a ranking comparison, not a shipped threshold).", "",
             f"The real unit's upload (free motion only): {u['minutes']:g} min in {u['stretches']:g} stretches of the "
             f"real train split: the collision-free stretches of tool5kg_log1–6 (clear of every labelled run by "
             f"{u['before_s']:g} s before and {u['after_s']:g} s after, each ≥ {u['min_s']:g} s) and the whole "
             "joint_free_log3.", "", "## Per recipe (median over seeds)", ""]
    lines += recipe_summary(result.rows)
    lines += ["", f"Goal for a shipped recipe on the real arm: at ≤ {BUDGET_PER_HOUR:g} FPn/h, "
              f"DF ≤ {GOAL_DF * 100:g} % and median DD ≤ {GOAL_DD_MS:g} ms.", "", "## Per seed", ""]
    lines += _rows_table(result.rows)
    lines += ["", "## The same twin models on the twin sources' own test set (100 Hz)", ""]
    lines += _twin_table(result.rows)
    lines += ["", "## The residual: twin sources vs the real arm (Nm)", "",
              "τ_MOB (100 Hz, k0 = 20 /s) minus a Coulomb + viscous fit per joint (the computation of "
              "../shared/tools/twin_vs_real.py): its std in free motion (twin: the train free-motion sessions; real: "
              "the free stretches of each train log), and its p95 in collisions vs label-0 samples of the collision "
              "recordings; last, the p95 velocity tracking error |q̇_d − q̇| (mrad/s) in collisions vs label 0: "
              "what the Ver 4 input's tracking-error features see of a contact.", ""]
    lines += _residual_table(result.residual + result.matched_residual)
    drive = _drive_table(result.residual + result.matched_residual)
    if len(drive) > 2:
        lines += ["", "## The drive and the contacts: twin sources vs the real arm", "",
                  "Per joint, the delay by which the arm follows its logged reference (least squares of q_d − q on "
                  "q̇_d over free motion, clear of every label by 0.2 s before and 0.5 s after) and the p95 of "
                  "what is left of q_d − q after it, in collisions and in that free motion: how far a contact "
                  "pushes the arm off its path. Then the labelled runs per minute of the collision recordings, "
                  "their median length, and per joint the median over events of the largest |τ_MOB − friction "
                  "fit| from onset to 0.2 s after the end.", "", *drive]
    lines += ["", *(_provenance(result))]
    if notes.strip():
        lines += ["", notes.strip()]
    return "\n".join(lines) + "\n"
