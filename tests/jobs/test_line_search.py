"""The automatic collision-ratio search: which ratios it tries and what it counts as sensitive enough.

The fine-tuning runs are replaced by a table of measured outcomes per ratio: the search is a policy
over those outcomes (halve on false alarms, double when slower than the target, stop when both pass),
and the policy is what these tests pin.
"""

from types import SimpleNamespace

import pytest
from pydantic import ValidationError

from pipelines.acceptance.gates import load_gates
from pipelines.jobs.finetune_job import LineSearch, SensitivityTarget, Try, _search, gate_df_rate, sensitivity_target

GATES = load_gates()  # mean DD limit 20 ms, FPn upper bound limit with CF from the default file
FP_LIMIT = GATES.false_positives.fpn_per_hour_upper95_max_cf


def _context(outcomes: dict[float, tuple[float, float]], start: float = 0.025):
    """A job context whose try at ratio r measures (FPn upper bound /h, mean source DD ms) = outcomes[r].

    The policy tests start at 2.5 % (the first schedule's start) so that they can walk up and down."""
    def run_try(ratio: float, index: int):
        fpn, dd = outcomes[ratio]
        return f"model@{ratio}", Try(collision_ratio=ratio, target_windows=1000, collision_windows=int(1000 * ratio),
                                     select_fpn_per_hour_cf=fpn, select_fpn_upper95_cf=fpn, source_df_rate=0.0,
                                     source_dd_mean_ms=dd)
    return SimpleNamespace(spec=SimpleNamespace(line_search=LineSearch(start=start)), gates=GATES, run_try=run_try)


def _target(baseline_dd_ms: float) -> SensitivityTarget:
    return sensitivity_target({"dd_mean_ms": baseline_dd_ms, "df_rate": 0.0}, GATES, LineSearch())


def test_target_is_the_baseline_within_tolerance_but_never_slower_than_the_gate():
    ls = LineSearch()
    fast = sensitivity_target({"dd_mean_ms": 10.0, "df_rate": 0.01}, GATES, ls)
    assert fast.dd_mean_ms == 12.0 and abs(fast.df_rate - 0.03) < 1e-12
    slow = sensitivity_target({"dd_mean_ms": 24.0, "df_rate": 0.0}, GATES, ls)
    assert slow.dd_mean_ms == GATES.detection.dd_mean_ms_max


def test_search_doubles_past_a_baseline_slower_than_the_gate():
    # baseline 24 ms: a 27 ms try is within 20 % of it, but the gate needs 20 ms
    outcomes = {0.025: (0.0, 27.0), 0.05: (0.0, 22.0), 0.1: (0.0, 19.0), 0.2: (0.0, 15.0)}
    model, tries = _search(_context(outcomes), _target(24.0))
    assert [t.collision_ratio for t in tries] == [0.025, 0.05, 0.1]
    assert model == "model@0.1" and tries[-1].chosen


def test_search_halves_on_false_alarms_and_keeps_the_passing_try():
    outcomes = {0.025: (FP_LIMIT * 3, 10.0), 0.0125: (FP_LIMIT / 2, 11.0)}
    model, tries = _search(_context(outcomes), _target(10.0))
    assert [t.collision_ratio for t in tries] == [0.025, 0.0125]
    assert model == "model@0.0125"


def test_search_stops_when_no_ratio_can_pass_both_and_picks_the_fewest_false_alarms():
    # more collisions raise false alarms before they reach the target: a halving would undo a doubling
    outcomes = {0.025: (0.0, 30.0), 0.05: (FP_LIMIT * 2, 25.0)}
    model, tries = _search(_context(outcomes), _target(10.0))
    assert [t.collision_ratio for t in tries] == [0.025, 0.05]
    assert model == "model@0.025" and sum(t.chosen for t in tries) == 1


def test_search_never_doubles_past_the_sweeps_top_ratio():
    # on the twin more collisions stop shortening the delay: the search ends at 10 %, not at 40 %
    outcomes = {r: (0.0, 23.0) for r in (0.025, 0.05, 0.1, 0.2, 0.4)}
    _, tries = _search(_context(outcomes), _target(24.0))
    assert [t.collision_ratio for t in tries] == [0.025, 0.05, 0.1]
    assert max(t.collision_ratio for t in tries) == LineSearch().max_ratio


def test_search_never_halves_below_the_sweeps_bottom_ratio():
    ratios = [0.025 / 2**k for k in range(5)]  # 2.5 % … 0.15625 %
    outcomes = {r: (FP_LIMIT * 2, 5.0) for r in ratios}
    _, tries = _search(_context(outcomes), _target(10.0))
    assert [t.collision_ratio for t in tries] == ratios[:4]  # stops at 0.3125 %


def test_a_first_ratio_outside_the_range_is_refused():
    with pytest.raises(ValidationError, match="outside"):
        LineSearch(start=0.2)


def test_the_df_target_never_allows_more_misses_than_the_gates_bound_accepts_at_that_evidence():
    # 152 held-out collisions: 2 misses bound the DF rate at 4.1 %, 3 at 5.02 % (> 5 %): at most 2 may be missed
    assert gate_df_rate(152, 0.05) == pytest.approx(2 / 152)
    assert gate_df_rate(40, 0.05) == -1.0  # even 0 of 40 bounds it at 7.2 %: no try can pass
    target = sensitivity_target({"dd_mean_ms": 22.7, "df_rate": 0.013, "events": 152.0}, GATES, LineSearch())
    assert target.df_rate == pytest.approx(2 / 152)  # the baseline + 2 points (3.3 %) would let 5 misses through
    assert target.dd_p95_ms == GATES.detection.dd_p95_ms_max
    no_count = sensitivity_target({"dd_mean_ms": 22.7, "df_rate": 0.013}, GATES, LineSearch())
    assert no_count.df_rate == pytest.approx(0.033)


def test_search_doubles_while_the_p95_delay_is_over_the_gate():
    def run_try(ratio: float, index: int):
        p95 = {0.025: 45.0, 0.05: 41.0, 0.1: 36.0}[ratio]
        return f"model@{ratio}", Try(collision_ratio=ratio, target_windows=1000, collision_windows=10,
                                     select_fpn_per_hour_cf=0.0, select_fpn_upper95_cf=0.0, source_df_rate=0.0,
                                     source_dd_mean_ms=18.0, source_dd_p95_ms=p95)
    ctx = SimpleNamespace(spec=SimpleNamespace(line_search=LineSearch(start=0.025)), gates=GATES, run_try=run_try)
    model, tries = _search(ctx, _target(18.0))
    assert [t.collision_ratio for t in tries] == [0.025, 0.05, 0.1] and model == "model@0.1"


def test_the_default_search_starts_at_the_top_and_halves_only_on_false_alarms():
    assert LineSearch().start == LineSearch().max_ratio == 0.1
    quiet = {0.1: (0.0, 17.0)}
    model, tries = _search(_context(quiet, start=0.1), _target(22.0))
    assert [t.collision_ratio for t in tries] == [0.1] and model == "model@0.1"
    noisy = {0.1: (FP_LIMIT * 2, 15.0), 0.05: (FP_LIMIT / 2, 18.0)}
    model, tries = _search(_context(noisy, start=0.1), _target(22.0))
    assert [t.collision_ratio for t in tries] == [0.1, 0.05] and model == "model@0.05"
    slow = {0.1: (0.0, 23.0)}  # slower than the gate at the top: nothing above to try
    model, tries = _search(_context(slow, start=0.1), _target(22.0))
    assert [t.collision_ratio for t in tries] == [0.1]
