"""First-pass yield figures: the share of healthy new units a recipe turns into an accepted model.

A yield is k accepted out of n units with its two-sided 95 % Clopper–Pearson interval. It is counted
two ways: by the job's own verdict (what the station sees), and by the verdict together with the
revisit check (the accepted model also keeps the gate's false-alarm limit on another day's session of
the unit, which the job never saw).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from statistics import median

from pydantic import BaseModel, ConfigDict
from scipy.stats import beta

from pipelines.experiments.yield_run import UnitResult


class YieldFigure(BaseModel):
    """k of n units, the share and its two-sided 95 % Clopper–Pearson interval."""

    model_config = ConfigDict(frozen=True)
    accepted: int
    units: int
    share: float | None
    low95: float | None
    high95: float | None


def yield_figure(accepted: int, units: int) -> YieldFigure:
    """Return k/n with its exact two-sided 95 % interval (None when there are no units)."""
    if not 0 <= accepted <= units:
        raise ValueError(f"need 0 <= accepted <= units, got {accepted} of {units}")
    if units == 0:
        return YieldFigure(accepted=0, units=0, share=None, low95=None, high95=None)
    low = 0.0 if accepted == 0 else float(beta.ppf(0.025, accepted, units - accepted + 1))
    high = 1.0 if accepted == units else float(beta.ppf(0.975, accepted + 1, units - accepted))
    return YieldFigure(accepted=accepted, units=units, share=accepted / units, low95=low, high95=high)


def revisit_passes(result: UnitResult, limit_per_hour: float) -> bool:
    """Whether an accepted model's false alarms on the revisit session stay within the gate's limit."""
    check = result.revisit
    return (result.accepted and check is not None and check.fpn_per_hour_upper95 is not None
            and check.fpn_per_hour_upper95 <= limit_per_hour)


class RecipeSummary(BaseModel):
    """One recipe on one group of units: both yields, which gates failed, job wall times."""

    recipe: str
    group: str
    by_verdict: YieldFigure
    with_revisit: YieldFigure
    failed_gates: dict[str, int]
    errors: int
    wall_s_median: float | None
    wall_s_max: float | None
    revisit_false_alarms: int
    revisit_baseline_false_alarms: int
    revisit_hours: float


def summarize(results: Sequence[UnitResult], recipe: str, group: str, limit_per_hour: float) -> RecipeSummary:
    """Return the yields, the failing-gate histogram and wall times of one recipe on `results`."""
    failed = Counter(name for r in results for name in r.failed_checks)
    walls = [r.wall_s for r in results if r.error is None]
    checked = [r for r in results if r.revisit is not None and r.revisit_baseline is not None]
    return RecipeSummary(
        recipe=recipe, group=group,
        by_verdict=yield_figure(sum(r.accepted for r in results), len(results)),
        with_revisit=yield_figure(sum(revisit_passes(r, limit_per_hour) for r in results), len(results)),
        failed_gates=dict(sorted(failed.items())), errors=sum(r.error is not None for r in results),
        wall_s_median=median(walls) if walls else None, wall_s_max=max(walls) if walls else None,
        revisit_false_alarms=sum(r.revisit.false_alarms for r in checked if r.revisit),
        revisit_baseline_false_alarms=sum(r.revisit_baseline.false_alarms for r in checked if r.revisit_baseline),
        revisit_hours=sum(r.revisit.hours for r in checked if r.revisit))
