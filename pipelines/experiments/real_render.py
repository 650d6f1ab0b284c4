"""docs/real.md from a `RealResult`: the detector table, the delay ablation, provenance and data hashes."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from pipelines.experiments.real import SeedFigures
from pipelines.experiments.real_labels import WINDOW_QUANTILES
from pipelines.experiments.real_metrics import DF_GOAL, RealFigures
from pipelines.experiments.real_run import RealResult, RecipeResult
from pipelines.experiments.sim_to_real_render import recipe_summary
from pipelines.experiments.sim_to_real_results import SimToRealResult

__all__ = ["render_real", "ABLATION", "MAIN_ROWS"]

#: The rows of the detector table, in order: (recipe result name, role).
MAIN_ROWS: tuple[tuple[str, str], ...] = (
    ("shipped", "paper's recipe as shipped"),
    ("full-data", "fixed recipe"),
    ("full-data+ensemble", "best recipe"),
    ("heldout-calibration", "fixed recipe, threshold on held-out free motion"),
    ("friction-input", "fixed recipe on the friction-compensated residual"),
    ("fast-observer", "fixed recipe on a fast observer (k0 = 100 /s)"),
    ("shipped+ensemble", "shipped, AND ensemble"),
    ("mob-paper", "MOB + friction, paper thresholds"),
    ("mob-ksigma", "MOB + friction, k·σ for event F1"),
    ("mob-budget", "MOB + friction, k·σ for the FP budget (new default)"),
)
#: The one-change variants of the shipped recipe that the ablation compares.
ABLATION: tuple[str, ...] = ("shipped", "full-data", "onset-ignore", "response-labels", "robust-scaler", "paper-batch",
                             "paper-preset")

Pick = Callable[[SeedFigures], RealFigures]


def _seeds(values: Sequence[float | None], fmt: str = "{:.0f}") -> str:
    shown = ["–" if v is None else fmt.format(v) for v in values]
    return " / ".join(shown)


def _median(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.median(known)) if known else None


def _cells(figs: Sequence[RealFigures]) -> list[str]:
    events = figs[0].events
    return [f"{_seeds([f.missed for f in figs])} / {events}" if len(figs) == 1 else
            f"{_seeds([f.missed for f in figs])} of {events}",
            _seeds([f.dd_median_ms for f in figs]), _seeds([f.dd_p95_ms for f in figs]),
            _seeds([f.fpn_per_hour for f in figs])]


def _cf_cells(figs: Sequence[RealFigures]) -> str:
    return (f"{_seeds([f.missed for f in figs])} | {_seeds([f.dd_median_ms for f in figs])} | "
            f"{_seeds([f.fpn_per_hour for f in figs])}")


def _find(result: RealResult, name: str) -> RecipeResult | None:
    return next((r for r in result.recipes if r.name == name), None)


def _main_table(result: RealResult) -> list[str]:
    lines = ["| detector | operating point | missed / events | DD median ms | DD p95 ms | FPn/h | "
             "missed, CF 30 ms | DD median, CF | FPn/h, CF | ROC-AUC |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, role in MAIN_ROWS:
        recipe = _find(result, name)
        if recipe is None:
            continue
        figs = recipe.figures()
        calibrated_on = ("train" if recipe.calibration_log is None else
                         f"held-out {recipe.calibration_log.split('.')[0]}")
        points: tuple[tuple[str, Pick, Pick], ...] = (
            ("own threshold", lambda s: s.shipped, lambda s: s.shipped_cf),
            (f"calibrated on {calibrated_on}, ≤ {result.fp_budget_per_h:g}/h", lambda s: s.calibrated,
             lambda s: s.calibrated_cf),
            (f"matched on validation, {result.fp_budget_per_h:g}/h", lambda s: s.matched, lambda s: s.matched_cf),
            ("matched on validation, 100/h", lambda s: s.matched_wide, lambda s: s.matched_wide_cf))
        for label, plain, cf in points:
            a = [plain(s) for s in figs]
            cells = _cells(a)
            with_cf = _cf_cells([cf(s) for s in figs])
            lines.append(f"| **{role}** ({name}, {', '.join(recipe.members)}) | {label} | {cells[0]} | {cells[1]} | "
                         f"{cells[2]} | {cells[3]} | {with_cf} | {_seeds([f.roc_auc for f in a], '{:.3f}')} |")
    return lines


def _ablation(result: RealResult) -> list[str]:
    lines = [f"| recipe | one change from the shipped recipe | @{result.fp_budget_per_h:g}/h: missed | DD median | "
             "@100/h: missed | DD median | DD p95 | DD median from the torque response | ROC-AUC | "
             "@0.99: missed | DD median | FPn/h |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in ABLATION:
        recipe = _find(result, name)
        if recipe is None:
            continue
        figs = recipe.figures()
        m, w, r, own = ([getattr(s, k) for s in figs] for k in ("matched", "matched_wide", "from_response",
                                                                  "shipped"))
        lines.append(f"| {name} ({', '.join(recipe.members)}) | {recipe.summary} | "
                     f"{_seeds([f.missed for f in m])} | {_seeds([f.dd_median_ms for f in m])} | "
                     f"{_seeds([f.missed for f in w])} | {_seeds([f.dd_median_ms for f in w])} | "
                     f"{_seeds([f.dd_p95_ms for f in w])} | {_seeds([f.dd_median_ms for f in r])} | "
                     f"{_seeds([f.roc_auc for f in w], '{:.3f}')} | {_seeds([f.missed for f in own])} | "
                     f"{_seeds([f.dd_median_ms for f in own])} | {_seeds([f.fpn_per_hour for f in own])} |")
    return lines


def _goal(result: RealResult) -> list[str]:
    """Per recipe: the DF goal's cost over all thresholds, and the budget point's delay from the torque response."""
    budget = f"{result.fp_budget_per_h:g}"
    lines = [f"| detector | fewest missed at any threshold | FPn/h there | FPn/h at DF ≤ {DF_GOAL:.1%} | "
             f"@{budget}/h: missed | DD median from the switch | DD median from the torque response |",
             "|---|---|---|---|---|---|---|"]
    roles = dict(MAIN_ROWS)
    for recipe in result.recipes:
        figs = recipe.figures()
        fewest, goal = [s.fewest_missed for s in figs], [s.goal_df for s in figs]
        goal_cell = " / ".join("never" if g is None else f"{g.fpn_per_hour:.0f}" for g in goal)
        label = roles.get(recipe.name, recipe.name)
        lines.append(f"| {label} ({', '.join(recipe.members)}) | {_seeds([f.missed for f in fewest])} of "
                     f"{fewest[0].events} | {_seeds([f.fpn_per_hour for f in fewest])} | {goal_cell} | "
                     f"{_seeds([s.matched.missed for s in figs])} | {_seeds([s.matched.dd_median_ms for s in figs])} | "
                     f"{_seeds([s.from_response_matched.dd_median_ms for s in figs])} |")
    return lines


def _shares(result: RealResult) -> list[str]:
    """One line per variant: its change of missed events and median DD at 100/h against the shipped recipe."""
    base = _find(result, "shipped")
    if base is None:
        return []
    ref = [s.matched_wide for s in base.figures()]
    ref_missed, ref_dd = _median([f.missed for f in ref]), _median([f.dd_median_ms for f in ref])
    lines = []
    for name in ABLATION[1:]:
        recipe = _find(result, name)
        if recipe is None or ref_missed is None or ref_dd is None:
            continue
        w = [s.matched_wide for s in recipe.figures()]
        missed, dd = _median([f.missed for f in w]), _median([f.dd_median_ms for f in w])
        if missed is None or dd is None:
            continue
        lines.append(f"- {name}: {missed - ref_missed:+.0f} missed, {dd - ref_dd:+.0f} ms median DD at 100 FPn/h "
                     f"(median over seeds, against the shipped recipe's {ref_missed:.0f} and {ref_dd:.0f} ms).")
    return lines


def _leads(result: RealResult) -> list[str]:
    lines = []
    for split, values in result.label_lead_ms.items():
        if len(values) == 6:
            lines.append(f"- {split}: {values[0]:.0f} events with a torque response found; label lead (response − "
                         f"switch onset) percentiles 10/25/50/75/90 = "
                         f"{' / '.join(f'{v:.0f}' for v in values[1:])} ms.")
    return lines


def _separability(result: RealResult) -> list[str]:
    if not result.separability:
        return []
    lags = result.separability[0].lags_ms
    lines = ["| observer gain k0 | 3 σ first crossing: found / events, median lead | random free-motion times with "
             "a 3 σ 'response' | " + " | ".join(f"separable at {v:g} ms" for v in lags) + " | " +
             " | ".join(f"never above chance p{q * 100:g} in −30 … 400 ms" for q in WINDOW_QUANTILES) + " |",
             "|---|---|---|" + "---|" * (len(lags) + len(WINDOW_QUANTILES))]
    for sep in result.separability:
        lead = "–" if sep.lead_median_ms is None else f"{sep.lead_median_ms:.0f} ms"
        lines.append(f"| {sep.observer_gain:g} /s | {sep.leads_found} / {sep.events}, {lead} | "
                     f"{sep.chance_response:.0%} of {sep.pseudo_onsets} | " +
                     " | ".join(f"{v:.0%}" for v in sep.separable) + " | " +
                     " | ".join(f"{v:.1%}" for v in sep.never_above) + " |")
    return lines


def _header(result: RealResult) -> list[str]:
    lines = ["# Detection on the real Doosan M0609 (5 kg tool)", "",
             "Generated by `" + result.command + "` at commit `" + result.commit + "`, " + result.generated_utc +
             ". Figures per seed (seeds " + ", ".join(map(str, result.seeds)) + ") separated by ' / ' for "
             "every trained network (the MOB fit is deterministic: one); the JSON beside this page holds every "
             "number. Models and scores are cached under the run's --work folder (runs/real), keyed by recipe, "
             "seed and data hashes; a fresh run trains each network on one thread (about 2–4 min each; 6–7 min "
             "for the paper's 500-epoch schedule).", "",
             "Evaluation: events are the labelled runs of each log file (the README's count; an observer restart "
             f"inside a run does not split it). Onset tolerance **{result.onset_tolerance_ms:g} ms** (the hand "
             f"switch rises up to 20 samples before the torque), grace {result.grace_ms:g} ms after the label "
             "falls; FPn = alarm runs starting outside every detection window, per hour of the time outside them. "
             f"CF = continuous filter t_c = {result.cf_ms:g} ms (3 samples at 100 Hz). Validation = "
             "tool5kg_log7–9; nothing of them is seen in training or threshold calibration.", "",
             "Operating points: *own threshold* = 0.99 for networks (the paper's and `fleet train`'s), the fitted "
             "per-joint thresholds for MOB; *calibrated on train* = the lowest threshold whose FPn/h on the "
             f"training logs' free motion is ≤ {result.fp_budget_per_h:g} (chosen without and with CF), then "
             "judged on validation; *matched on validation* = the threshold that spends that budget on the "
             "validation logs themselves (comparison at equal false alarms, not a deployable setting). The CF "
             "columns choose their own threshold with the CF on (calibrated and matched rows): a CF tuned to "
             "the same false-alarm budget.", ""]
    return lines


def _data(result: RealResult) -> list[str]:
    lines = ["## Data", "", "| split | file | sha256 |", "|---|---|---|"]
    lines += [f"| {d['split']} | {d['file']} | `{d['sha256']}` |" for d in result.data]
    return lines


def _transfer(transfer: SimToRealResult | None) -> list[str]:
    link = ("The real arm as a new unit of the product's recipe (twin M0609 source units, fine-tuned with the real "
            "arm's free motion): see [real_transfer.md](real_transfer.md)")
    if transfer is None:
        return [link + "."]
    p = transfer.provenance
    return [link + ", which holds the per-seed figures, DD p95 and how the twin compares.", "",
            f"Its rows, copied from `real_transfer.json` as `{p.command}` wrote them at commit `{p.commit}`, "
            f"{p.generated_utc} (same validation logs, threshold 0.99, onset tolerance 200 ms; medians over seeds):",
            "", *recipe_summary(transfer.rows)]


def render_real(result: RealResult, findings: Sequence[str] = (), transfer: SimToRealResult | None = None) -> str:
    """Return docs/real.md: header, detector table, ablation, findings, sim-to-real rows, data hashes.

    `transfer` is the sim-to-real result (docs/real_transfer.json); without it the page only links to it.
    """
    lines = _header(result)
    lines += ["## Detectors on the validation logs", "", *_main_table(result), ""]
    events = result.recipes[0].figures()[0].matched.events if result.recipes else 0
    lines += ["## The goal, at any threshold", "",
              f"The goal asks for DF ≤ {DF_GOAL:.1%} (at most {int(DF_GOAL * events + 1e-9)} of {events} missed) "
              f"and a median DD ≤ 50 ms at ≤ {result.fp_budget_per_h:g} FPn/h. Here every detector's threshold "
              "is swept over p = 4.5·10⁻⁵ … 1 − 8·10⁻⁷ (0.25 steps in logit, no CF) on the validation logs "
              "themselves: the fewest misses any threshold gives, and the fewest false alarms at which the "
              "DF goal holds ('never': at no threshold). Far below the operating range the score stays above "
              "the threshold through free motion, alarms start before an event's window and miss it, so the "
              "fewest misses sit at thousands of FPn/h, where part of the hits are alarms that happen to start "
              "inside a window: an optimistic floor, not an operating point. The delay columns take the "
              f"@{result.fp_budget_per_h:g}/h matched threshold and measure it from the switch and from the "
              "torque response (labels moved by pipelines.experiments.real_labels).", "", *_goal(result), ""]
    lines += ["## Why the MNN is late: one change at a time", "",
              "Each variant changes one thing of the shipped recipe; compared at equal false alarms on validation "
              f"(@{result.fp_budget_per_h:g}/h is 3 false alarms in the 0.1 free-motion hours, so @100/h is "
              "the steadier point). 'From the torque response' judges the @100/h alarms against labels moved "
              "to where the joint torques respond (pipelines.experiments.real_labels).", "",
              *_ablation(result), "", "Shares, measured:", "", *_shares(result), "",
              "How far the switch label runs ahead of the torque response (k = 3 σ of the friction-compensated "
              "residual):", "", *_leads(result), ""]
    if result.separability:
        lines += ["How much of that lead is the observer and chance (validation logs; pipelines.experiments"
                  ".real_labels.separability): the same first crossing at a faster observer (τ_MOB recomputed "
                  "at k0 = 100 /s, friction refitted), how often it also 'finds' a response at random free-motion "
                  "times (a grid every 0.5 s, at least 1 s from every label), and the share of events whose "
                  "deviation at a lag after the switch exceeds the 90th percentile of the same deviation at "
                  "those random times (chance: 10 %). The last columns take each event's largest deviation from 30 ms "
                  "before to 400 ms after the switch and count the events that never rise above the median "
                  "(p50) or the 90th percentile (p90) of the largest deviation in windows of the same length at "
                  "the random times: a residual threshold that catches those events alarms in more than half, or "
                  "more than a tenth, of such windows of free motion.", "", *_separability(result), ""]
    if findings:
        lines += ["## Findings", "", *findings, ""]
    lines += ["## Sim-to-real", "", *_transfer(transfer), ""]
    lines += [*_data(result), ""]
    return "\n".join(lines)
