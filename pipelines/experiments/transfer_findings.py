"""The paper's qualitative transfer findings, checked on the twin's numbers with stated criteria.

reference/003 §V (and DESIGN §4) says: direct transfer of a baseline raises the target's FPn far
above the source units' (Table VI: 334 /h on the target vs about 31 /h of a specific-robot model);
two source units transfer with fewer false alarms than one; fine-tuning on free motion alone loses
detection over epochs while the data mixture keeps it (Fig. 9); a higher collision ratio is more
sensitive and gives more FPn (Fig. 10). Each check below returns a verdict, the numbers behind it and
its criterion (the constants below); nothing here, or anywhere in the experiments, is tuned toward
the paper's numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pipelines.experiments.results import Metrics, spread
from pipelines.experiments.transfer_results import (
    BaselineRun,
    Evaluated,
    Fig9Result,
    Fig10Result,
    FinetuneRun,
    Table6Result,
    Table7Result,
)

__all__ = ["Finding", "direct_transfer", "kendall_tau", "mixture_keeps", "free_only_loses", "ratio_sweep",
           "transferred_vs_specific"]

#: "Well above": the target's FPn/h at least this many times the sources' and at least WELL_ABOVE_MIN more.
WELL_ABOVE_FACTOR = 3.0
WELL_ABOVE_MIN_PER_H = 20.0
#: "Loses detection": DF rate up by at least this much over the baseline, or mean DD up by LOSS_DD_FACTOR.
LOSS_DF_POINTS = 0.05
LOSS_DD_FACTOR = 1.25
#: "Keeps detection": DF rate at most this much above the baseline's.
KEEP_DF_POINTS = 0.02
#: A sweep follows the paper's direction when the rank correlation has its sign and at least this size.
MIN_TAU = 0.5


@dataclass(frozen=True)
class Finding:
    """One qualitative claim of the paper: whether the twin shows it (None = not measurable) and why."""

    claim: str
    reproduced: bool | None
    evidence: str


def _mean(values: Sequence[float | None]) -> float | None:
    return spread(list(values)).mean


def _df_rate(m: Metrics) -> float | None:
    return m.missed / m.events if m.events else None


def _f(value: float | None, digits: int = 1) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{value * 100:.1f} %"


def _unit_fpn(run: BaselineRun, serials: Sequence[str]) -> float | None:
    return _mean([e.raw.fpn_per_hour for e in run.evaluations if e.unit in serials])


def _runs(result: Table6Result, label: str) -> list[BaselineRun]:
    return [b for b in result.baselines if b.label == label]


def direct_transfer(result: Table6Result) -> list[Finding]:
    """Check that direct transfer raises the target's FPn well above the sources' and 2 units beat 1."""
    p = result.provenance
    trained_on = {"Unit 1": p.sources[:1], "Unit 1, 2": p.sources[:2], "Unit 1, 2 (all data)": p.sources[:2]}
    findings, target_fpn = [], {}
    for label, serials in trained_on.items():
        runs = _runs(result, label)
        if not runs:
            continue
        src = _mean([_unit_fpn(r, serials) for r in runs])
        tgt = _mean([_unit_fpn(r, [p.target]) for r in runs])
        target_fpn[label] = tgt
        ok = None if src is None or tgt is None else (
            tgt >= WELL_ABOVE_FACTOR * src and tgt - src >= WELL_ABOVE_MIN_PER_H)
        ratio = "∞" if src == 0 and tgt else ("—" if not src or tgt is None else f"{tgt / src:.1f}×")
        findings.append(Finding(
            f"direct transfer of the '{label}' baseline raises the target's FPn well above the sources'",
            ok, f"FPn/h without CF: target {_f(tgt)} vs its source unit(s) {_f(src)} ({ratio}); criterion: ≥ "
                f"{WELL_ABOVE_FACTOR:g}× and ≥ {WELL_ABOVE_MIN_PER_H:g} /h more (paper: 334 /h on the target)"))
    one, two = target_fpn.get("Unit 1"), target_fpn.get("Unit 1, 2")
    if one is not None and two is not None:
        findings.append(Finding("two source units transfer with fewer target false alarms than one (equal data)",
                                two < one, f"target FPn/h {_f(two)} (units 1, 2) vs {_f(one)} (unit 1); "
                                           "paper 334.3 vs 555.7"))
    return findings


def _group(runs: Sequence[FinetuneRun], label: str) -> list[FinetuneRun]:
    return [r for r in runs if r.label == label]


def _at(runs: Sequence[FinetuneRun], epoch: int) -> list[Evaluated]:
    return [p.evaluated for r in runs for p in r.points if p.epoch == epoch]


def _summary(evals: Sequence[Evaluated]) -> tuple[float | None, float | None, float | None]:
    return (_mean([_df_rate(e.raw) for e in evals]), _mean([e.raw.dd_mean_ms for e in evals]),
            _mean([e.raw.fpn_per_hour for e in evals]))


def free_only_loses(result: Fig9Result) -> Finding:
    """Check that fine-tuning on the target's free motion alone loses detection over the epochs."""
    runs = _group(result.runs, "free motion only")
    if not runs:
        return Finding("free-motion-only fine-tuning loses detection", None, "no free-motion-only run")
    last = max(p.epoch for p in runs[0].points)
    df0, dd0, fp0 = _summary(_at(runs, 0))
    df1, dd1, fp1 = _summary(_at(runs, last))
    lost = None if df0 is None or df1 is None else (
        df1 - df0 >= LOSS_DF_POINTS or (dd0 is not None and dd1 is not None and dd1 >= LOSS_DD_FACTOR * dd0))
    return Finding("free-motion-only fine-tuning loses detection over the epochs", lost,
                   f"DF rate {_pct(df0)} → {_pct(df1)}, mean DD {_f(dd0)} → {_f(dd1)} ms, FPn/h {_f(fp0)} → {_f(fp1)} "
                   f"(epoch 0 → {last}); criterion: DF rate +{LOSS_DF_POINTS * 100:g} points or DD × "
                   f"{LOSS_DD_FACTOR:g}")


def mixture_keeps(result: Fig9Result) -> Finding:
    """Check that the data mixture converges without losing detection over the fine-tuning epochs.

    Judged from epoch 1 on: a baseline with thousands of false alarms per hour (epoch 0) also "detects"
    collisions by chance alarms, which flatters its DF and DD; epoch 0 is shown in the evidence too.
    """
    runs = [r for r in result.runs if r.collision_ratio > 0]
    if not runs:
        return Finding("the data mixture keeps detection", None, "no data-mixture run")
    epochs = sorted(p.epoch for p in runs[0].points)
    first, last = (epochs[1] if len(epochs) > 1 else epochs[0]), epochs[-1]
    df0, dd0, fp0 = _summary(_at(runs, 0))
    df1, dd1, _ = _summary(_at(runs, first))
    df2, dd2, fp2 = _summary(_at(runs, last))
    keeps = None if df1 is None or df2 is None else (
        df2 <= df1 + KEEP_DF_POINTS and (dd1 is None or dd2 is None or dd2 < LOSS_DD_FACTOR * dd1))
    return Finding(f"the data mixture ({runs[0].collision_ratio * 100:g} %) keeps detection while FPn falls", keeps,
                   f"DF rate {_pct(df0)} / {_pct(df1)} → {_pct(df2)}, mean DD {_f(dd0)} / {_f(dd1)} → {_f(dd2)} ms, "
                   f"FPn/h {_f(fp0)} → {_f(fp2)} (epoch 0 / {first} → {last}); criterion: from epoch {first} to "
                   f"{last} DF rate at most +{KEEP_DF_POINTS * 100:g} points and DD below × {LOSS_DD_FACTOR:g}")


def kendall_tau(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Return Kendall's rank correlation τ-a of paired values (None with fewer than 2 pairs)."""
    pairs = [(a, b) for a, b in zip(x, y, strict=True) if a is not None and b is not None]
    n = len(pairs)
    if n < 2:
        return None
    score = 0
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = pairs[i][0] - pairs[j][0], pairs[i][1] - pairs[j][1]
            score += (dx * dy > 0) - (dx * dy < 0)
    return score / (n * (n - 1) / 2)


def ratio_sweep(result: Fig10Result) -> list[Finding]:
    """Check that a higher collision ratio is more sensitive (fewer misses, shorter DD) and has more FPn."""
    ratios = sorted({r.collision_ratio for r in result.runs})
    finals = {q: [r.final for r in result.runs if r.collision_ratio == q] for q in ratios}
    df = [_mean([_df_rate(e.raw) for e in finals[q]]) for q in ratios]
    dd = [_mean([e.raw.dd_mean_ms for e in finals[q]]) for q in ratios]
    fpn = [_mean([e.raw.fpn_per_hour for e in finals[q]]) for q in ratios]
    out = []
    for claim, values, sign in (("a higher r_col misses fewer collisions (more sensitive)", df, -1),
                                ("a higher r_col detects sooner (shorter mean DD)", dd, -1),
                                ("a higher r_col gives more false alarms", fpn, +1)):
        tau = kendall_tau(ratios, values)  # type: ignore[arg-type]
        ok = None if tau is None else sign * tau >= MIN_TAU
        out.append(Finding(claim, ok, f"Kendall τ(r_col, value) = {_f(tau, 2)} over {len(ratios)} ratios; "
                                      f"criterion: τ {'≤ −' if sign < 0 else '≥ '}{MIN_TAU:g}"))
    return out


def transferred_vs_specific(result: Table7Result) -> Finding:
    """Compare the transferred model (whole upload, r_col 2.5 %) with the specific-robot model, with CF."""
    if not result.specific or not result.whole_upload:
        return Finding("the transferred model is comparable to the specific-robot model", None,
                       "no specific-robot model (no target training data given)")
    t = [r.final for r in result.whole_upload]
    s = [r.evaluated for r in result.specific]
    dft, dfs = _mean([_df_rate(e.cf) for e in t]), _mean([_df_rate(e.cf) for e in s])
    fpt, fps = _mean([e.cf.fpn_per_hour for e in t]), _mean([e.cf.fpn_per_hour for e in s])
    ddt, dds = _mean([e.cf.dd_mean_ms for e in t]), _mean([e.cf.dd_mean_ms for e in s])
    ok = None if None in (dft, dfs, fpt, fps) else (
        dft <= dfs + KEEP_DF_POINTS and fpt <= max(2 * fps, fps + 10))  # type: ignore[operator]
    return Finding("the transferred model is comparable to the specific-robot model (with CF)", ok,
                   f"DF rate {_pct(dft)} vs {_pct(dfs)}, DD {_f(ddt)} vs {_f(dds)} ms, FPn/h {_f(fpt)} vs {_f(fps)}; "
                   "criterion: DF rate at most +2 points and FPn/h at most max(2×, +10 /h) "
                   "(paper, with CF: 1/259, 15.1 ms, 6 /h vs 0/245, 15.3 ms, 4 /h)")
