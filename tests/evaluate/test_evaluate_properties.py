"""Hypothesis properties of the evaluation contract, and agreement with the per-sample oracle."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipelines.evaluate import (
    alarms_from_probability,
    clopper_pearson_upper,
    continuous_filter,
    ensemble_alarms,
    evaluate_detection,
    evaluate_many,
    poisson_rate_upper,
    ranking_aucs,
    segment_start_mask,
)
from pipelines.evaluate._reference import reference_alarms, reference_metrics

LEVELS = [0.0, 0.2, 0.5, 0.7, 0.98, 0.99, 0.995, 1.0]
FAST = settings(max_examples=150, deadline=None)


@st.composite
def traces(draw, max_n=240):
    n = draw(st.integers(1, max_n))
    p = np.asarray(draw(st.lists(st.sampled_from(LEVELS), min_size=n, max_size=n)), dtype=np.float32)
    # labels in runs, so events last more than a sample
    run_lengths = draw(st.lists(st.integers(1, 30), min_size=1, max_size=n))
    label = np.repeat(np.arange(len(run_lengths)) % 2 == draw(st.integers(0, 1)), run_lengths)[:n]
    label = np.pad(label, (0, n - label.shape[0]))
    offsets = sorted(draw(st.sets(st.integers(0, n - 1), max_size=4)))
    return p, label, offsets


contract_settings = st.fixed_dictionaries({
    "cf_ms": st.integers(1, 5), "grace_ms": st.integers(0, 12), "onset_tolerance_ms": st.integers(0, 6),
    "threshold": st.sampled_from([0.5, 0.99]),
})


@FAST
@given(traces(), contract_settings)
def test_vectorized_contract_equals_the_per_sample_oracle(trace, kw):
    p, label, offsets = trace
    r = evaluate_detection(p, label, segments=offsets, **kw)
    seg = segment_start_mask(offsets, p.shape[0]).tolist()
    # the contract compares in the probability's dtype: the threshold is rounded to float32 here
    f32 = lambda t: float(np.float32(t))  # noqa: E731
    ref = reference_metrics(p.tolist(), label.tolist(), seg, f32(kw["threshold"]), kw["cf_ms"],
                            kw["grace_ms"], kw["onset_tolerance_ms"], sample_thresholds=(f32(0.5), f32(0.99)))
    assert (r.events, r.detected, r.missed, r.false_positives) == (
        ref["events"], ref["detected"], ref["missed"], ref["false_positives"])
    assert round(r.free_motion_hours * 3.6e6) == ref["free_samples"]
    delays = ref["delays_samples"]
    assert r.detection_delay_ms.mean == (pytest.approx(np.mean(delays)) if delays else None)
    assert r.detection_delay_ms.max == (max(delays) if delays else None)
    assert [(m.tp, m.fp, m.fn, m.tn) for m in r.per_sample] == list(ref["confusion"].values())
    for ours, theirs in ((r.roc_auc, ref["roc_auc"]), (r.pr_auc, ref["pr_auc"])):
        assert (ours is None) == (theirs is None)
        if ours is not None:
            assert ours == pytest.approx(theirs, abs=1e-12)


@FAST
@given(traces(), contract_settings)
def test_counts_are_consistent_and_bounds_cover_the_estimates(trace, kw):
    p, label, offsets = trace
    r = evaluate_detection(p, label, segments=offsets, **kw)
    assert r.false_positives >= 0
    assert r.detected + r.missed == r.events
    dd = r.detection_delay_ms
    if r.detected:
        assert 0.0 <= dd.median <= dd.p95 <= dd.max and 0.0 <= dd.mean <= dd.max
    else:
        assert (dd.mean, dd.median, dd.p95, dd.max) == (None, None, None, None)
    if r.events:
        assert r.df_rate <= r.df_rate_upper95 <= 1.0
    if r.free_motion_hours > 0:
        assert 0.0 <= r.fpn_per_hour < r.fpn_per_hour_upper95
    for auc in (r.roc_auc, r.pr_auc):
        assert auc is None or 0.0 <= auc <= 1.0


@FAST
@given(st.lists(st.tuples(traces(max_n=120), st.sampled_from([0.0, 2.0, 3.3, 5.0])), min_size=1, max_size=5),
       contract_settings)
def test_per_tool_counts_add_up_to_the_total(parts, kw):
    records = [(p, y, kg, offsets) for (p, y, offsets), kg in parts]
    r = evaluate_many(records, **kw)
    tools = r.per_tool.values()
    for field in ("events", "detected", "missed", "false_positives", "samples", "collision_samples",
                  "recordings"):
        assert getattr(r, field) == sum(getattr(t, field) for t in tools)
    assert r.free_motion_hours == pytest.approx(sum(t.free_motion_hours for t in tools), rel=1e-12)
    singles = [evaluate_detection(p, y, segments=offsets, **kw) for p, y, _, offsets in records]
    assert r.events == sum(s.events for s in singles)
    assert r.false_positives == sum(s.false_positives for s in singles)


@FAST
@given(traces(), st.integers(1, 6))
def test_ensemble_cf_on_the_and_equals_and_of_member_cf(trace, cf_ms):
    p, label, offsets = trace
    q = np.roll(p, 3)
    seg = segment_start_mask(offsets, p.shape[0])
    per_member = alarms_from_probability(p, cf_ms=cf_ms, segments=seg) & alarms_from_probability(
        q, cf_ms=cf_ms, segments=seg)
    assert np.array_equal(ensemble_alarms([p, q], cf_ms=cf_ms, segments=seg), per_member)


@FAST
@given(traces(), st.integers(1, 40), st.sampled_from([0.5, 0.99]))
def test_continuous_filter_equals_the_per_sample_counter(trace, cf, threshold):
    p, _, offsets = trace
    seg = segment_start_mask(offsets, p.shape[0])
    alarms = continuous_filter(p > threshold, cf, seg)
    assert alarms.tolist() == reference_alarms(p.tolist(), seg.tolist(), float(np.float32(threshold)), cf)


@FAST
@given(st.lists(st.booleans(), min_size=2, max_size=300).filter(lambda y: 0 < sum(y) < len(y)),
       st.integers(0, 2**32 - 1))
def test_perfect_score_has_unit_aucs_and_reversed_has_zero_roc(label, seed):
    y = np.asarray(label)
    noise = np.random.default_rng(seed).random(y.shape[0]) * 0.4
    perfect = np.where(y, 0.6 + noise, noise).astype(np.float32)
    assert ranking_aucs(perfect, y) == (1.0, 1.0)
    assert ranking_aucs(1.0 - perfect, y)[0] == 0.0


@given(st.integers(0, 50), st.integers(0, 50), st.floats(0.01, 100.0))
def test_bounds_are_at_least_the_point_estimates(k, extra, hours):
    n = k + extra
    if n:
        assert clopper_pearson_upper(k, n) >= k / n
    assert poisson_rate_upper(k, hours) > k / hours


def test_clopper_pearson_separates_0_of_60_from_0_of_600():
    b60, b600 = clopper_pearson_upper(0, 60), clopper_pearson_upper(0, 600)
    assert b60 == pytest.approx(1 - 0.05 ** (1 / 60), rel=1e-9)
    assert b600 == pytest.approx(1 - 0.05 ** (1 / 600), rel=1e-9)
    assert b60 > 9 * b600
