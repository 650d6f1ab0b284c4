"""Metric definitions pinned on hand-built 1 kHz traces (DESIGN §3.4)."""

import math

import numpy as np
import pytest

from pipelines.evaluate import (
    DetectionReport,
    alarms_from_probability,
    ensemble_alarms,
    evaluate_detection,
    evaluate_many,
)

N = 2000


def trace(collisions=(), high=(), n=N, level=1.0):
    """Label True on each [a, b) of collisions, probability `level` on each [a, b) of high."""
    p = np.zeros(n, dtype=np.float32)
    y = np.zeros(n, dtype=bool)
    for a, b in collisions:
        y[a:b] = True
    for a, b in high:
        p[a:b] = level
    return p, y


def events_summary(r: DetectionReport):
    dd = [None if v is None else round(v, 9) for v in r.detection_delay_ms.model_dump().values()]
    return (r.events, r.detected, r.missed, *dd, r.false_positives,
            round(r.free_motion_hours * 3600e3))


def test_detected_event_with_known_delay_full_report():
    p, y = trace(collisions=[(500, 700)], high=[(512, 600)])
    r = evaluate_detection(p, y)
    hours = 1750 / 3.6e6
    expected = {
        "schema_version": 1, "threshold": 0.99, "cf_ms": 1.0, "grace_ms": 50.0, "onset_tolerance_ms": 0.0,
        "dt_s": 0.001, "ensemble_members": 1, "tool_kg": None, "recordings": 1, "samples": 2000,
        "collision_samples": 200, "events": 1, "detected": 1, "missed": 0, "df_rate": 0.0,
        "df_rate_upper95": pytest.approx(0.95, rel=1e-12),
        "detection_delay_ms": {"mean": 12.0, "median": 12.0, "p95": 12.0, "max": 12.0},
        "false_positives": 0, "free_motion_hours": pytest.approx(hours, rel=1e-12), "fpn_per_hour": 0.0,
        "fpn_per_hour_upper95": pytest.approx(-math.log(0.05) / hours, rel=1e-9),
        "per_sample": [
            {"threshold": 0.5, "tp": 88, "fp": 0, "fn": 112, "tn": 1800, "precision": 1.0, "recall": 0.44,
             "f1": pytest.approx(176 / 288, rel=1e-12)},
            {"threshold": 0.99, "tp": 88, "fp": 0, "fn": 112, "tn": 1800, "precision": 1.0, "recall": 0.44,
             "f1": pytest.approx(176 / 288, rel=1e-12)},
        ],
        # positives: 88 at 1.0, 112 tied with all 1800 negatives at 0.0
        "roc_auc": pytest.approx((88 + 112 / 2) / 200, rel=1e-12),
        "pr_auc": pytest.approx(0.44 + 0.56 * 200 / 2000, rel=1e-12),
        "per_tool": {},
    }
    assert r.model_dump() == expected


def test_missed_short_event_and_its_late_alarm_is_a_false_positive():
    p, y = trace(collisions=[(300, 305)], high=[(600, 620)])
    r = evaluate_detection(p, y)
    assert events_summary(r) == (1, 0, 1, None, None, None, None, 1, 2000 - 55)
    assert (r.df_rate, r.df_rate_upper95) == (1.0, 1.0)


@pytest.mark.parametrize(
    ("alarm_start", "grace_ms", "summary"),
    [
        (340, 50, (1, 1, 0, 40.0, 40.0, 40.0, 40.0, 0, 1945)),  # inside the grace after a 5 ms impact
        (354, 50, (1, 1, 0, 54.0, 54.0, 54.0, 54.0, 0, 1945)),  # last sample of [onset, end + grace)
        (355, 50, (1, 0, 1, None, None, None, None, 1, 1945)),  # first sample after the window
        (304, 0, (1, 1, 0, 4.0, 4.0, 4.0, 4.0, 0, 1995)),  # grace 0: only while the label is on
        (305, 0, (1, 0, 1, None, None, None, None, 1, 1995)),
        (305, 10, (1, 1, 0, 5.0, 5.0, 5.0, 5.0, 0, 1985)),
    ],
)
def test_grace_window_boundaries(alarm_start, grace_ms, summary):
    p, y = trace(collisions=[(300, 305)], high=[(alarm_start, alarm_start + 8)])
    assert events_summary(evaluate_detection(p, y, grace_ms=grace_ms)) == summary


def test_burst_of_consecutive_false_alarms_counts_once():
    p, y = trace(high=[(1000, 1200)])
    assert events_summary(evaluate_detection(p, y)) == (0, 0, 0, None, None, None, None, 1, 2000)
    p, y = trace(high=[(1000, 1002), (1003, 1004), (1500, 1501)])  # a one-sample gap splits a burst
    assert events_summary(evaluate_detection(p, y)) == (0, 0, 0, None, None, None, None, 3, 2000)


def test_fpn_per_hour_of_free_motion():
    p, y = trace(high=[(1000, 1010), (100_000, 100_001), (300_000, 300_500)], n=360_000)  # 6 min
    r = evaluate_detection(p, y)
    assert (r.false_positives, r.free_motion_hours, r.fpn_per_hour) == (3, 0.1, 30.0)
    assert r.df_rate is None and r.df_rate_upper95 is None and r.events == 0


@pytest.mark.parametrize(("cf_ms", "delay_ms"), [(1, 12.0), (2, 13.0), (3, 14.0), (5, 16.0)])
def test_continuous_filter_adds_tc_minus_one_ms(cf_ms, delay_ms):
    p, y = trace(collisions=[(500, 700)], high=[(512, 600)])
    r = evaluate_detection(p, y, cf_ms=cf_ms)
    assert events_summary(r) == (1, 1, 0, delay_ms, delay_ms, delay_ms, delay_ms, 0, 1750)
    assert r.cf_ms == float(cf_ms)


def test_continuous_filter_suppresses_short_blips_and_restarts_on_a_dip():
    p, y = trace(collisions=[(500, 700)], high=[(512, 514), (515, 600), (1500, 1502)])
    assert events_summary(evaluate_detection(p, y, cf_ms=1)) == (1, 1, 0, 12.0, 12.0, 12.0, 12.0, 1, 1750)
    assert events_summary(evaluate_detection(p, y, cf_ms=3)) == (1, 1, 0, 17.0, 17.0, 17.0, 17.0, 0, 1750)
    alarms = alarms_from_probability(p, cf_ms=3)
    assert np.flatnonzero(alarms[:600]).tolist() == list(range(517, 600))


def test_threshold_is_strict_and_applies_in_float32():
    p, y = trace(high=[(10, 20)], level=0.99)
    assert not alarms_from_probability(p, threshold=0.99).any()
    assert alarms_from_probability(p, threshold=0.98).sum() == 10


def test_two_member_and_ensemble():
    a, y = trace(collisions=[(500, 700)], high=[(512, 600), (1500, 1505)])
    b, _ = trace(collisions=[(500, 700)], high=[(515, 600), (1700, 1702)])
    assert events_summary(evaluate_detection(a, y)) == (1, 1, 0, 12.0, 12.0, 12.0, 12.0, 1, 1750)
    assert events_summary(evaluate_detection(b, y)) == (1, 1, 0, 15.0, 15.0, 15.0, 15.0, 1, 1750)
    r = evaluate_detection([a, b], y)
    assert events_summary(r) == (1, 1, 0, 15.0, 15.0, 15.0, 15.0, 0, 1750)
    assert r.ensemble_members == 2
    r3 = evaluate_detection(np.stack([a, b]), y, cf_ms=3)
    assert events_summary(r3) == (1, 1, 0, 17.0, 17.0, 17.0, 17.0, 0, 1750)
    assert np.flatnonzero(ensemble_alarms([a, b], cf_ms=3)).tolist() == list(range(517, 600))


@pytest.mark.parametrize(
    ("tolerance_ms", "alarm_start", "summary"),
    [
        (0, 485, (1, 0, 1, None, None, None, None, 1, 1750)),  # alarm already on at the onset
        (10, 485, (1, 0, 1, None, None, None, None, 1, 1740)),
        (20, 485, (1, 1, 0, 0.0, 0.0, 0.0, 0.0, 0, 1730)),  # early alarm within tolerance: DD 0
        (20, 480, (1, 1, 0, 0.0, 0.0, 0.0, 0.0, 0, 1730)),  # first sample of the tolerance
        (20, 479, (1, 0, 1, None, None, None, None, 1, 1730)),
        (20, 507, (1, 1, 0, 7.0, 7.0, 7.0, 7.0, 0, 1730)),  # tolerance does not change a late DD
    ],
)
def test_onset_tolerance(tolerance_ms, alarm_start, summary):
    p, y = trace(collisions=[(500, 700)], high=[(alarm_start, 600)])
    r = evaluate_detection(p, y, onset_tolerance_ms=tolerance_ms)
    assert events_summary(r) == summary


def test_segment_break_splits_events_alarms_and_clips_windows():
    p, y = trace(collisions=[(900, 1100)], high=[(950, 1050)])
    r = evaluate_detection(p, y, segments=[0, 1000])
    assert events_summary(r) == (2, 2, 0, 25.0, 25.0, 47.5, 50.0, 0, 1750)
    mask = np.zeros(N, dtype=bool)
    mask[1000] = True
    p, y = trace(collisions=[(980, 1000)], high=[(1010, 1020)])
    r = evaluate_detection(p, y, segments=mask)  # grace may not reach into the next recording
    assert events_summary(r) == (1, 0, 1, None, None, None, None, 1, 1980)


def test_detection_delay_statistics_over_several_events():
    delays = [10, 11, 12, 13, 30]
    collisions = [(1000 * k + 100, 1000 * k + 300) for k in range(5)]
    high = [(a + d, a + d + 20) for (a, _), d in zip(collisions, delays, strict=True)]
    p, y = trace(collisions, high, n=5000)
    dd = evaluate_detection(p, y).detection_delay_ms
    assert (dd.mean, dd.median, dd.max) == (pytest.approx(15.2, rel=1e-12), 12.0, 30.0)
    assert dd.p95 == pytest.approx(26.6, rel=1e-12)


def test_evaluate_many_breaks_down_by_tool_mass():
    p0, y0 = trace(collisions=[(500, 700)], high=[(510, 600), (1500, 1502)])
    p2, y2 = trace(collisions=[(500, 700), (1000, 1100)], high=[(520, 600), (1030, 1050)])
    p5, y5 = trace(collisions=[(300, 305)], high=[(1800, 1801)])
    r = evaluate_many([(p0, y0, 0.0), (p2, y2, 2.0), (p5, y5, 5.0), (p0, y0, 0.0)])
    assert events_summary(r) == (5, 4, 1, 17.5, 15.0, 28.5, 30.0, 3, 1750 * 2 + 1600 + 1945)
    assert sorted(r.per_tool) == [0.0, 2.0, 5.0]
    assert events_summary(r.per_tool[0.0]) == (2, 2, 0, 10.0, 10.0, 10.0, 10.0, 2, 3500)
    assert events_summary(r.per_tool[2.0]) == (2, 2, 0, 25.0, 25.0, 29.5, 30.0, 0, 1600)
    assert events_summary(r.per_tool[5.0]) == (1, 0, 1, None, None, None, None, 1, 1945)
    assert [(t.tool_kg, t.recordings) for t in r.per_tool.values()] == [(0.0, 2), (2.0, 1), (5.0, 1)]
    assert (r.tool_kg, r.recordings, r.samples) == (None, 4, 8000)
    assert r.fpn_per_hour == pytest.approx(3 / (7045 / 3.6e6), rel=1e-12)


def test_evaluate_detection_with_a_tool_mass_fills_per_tool():
    p, y = trace(collisions=[(500, 700)], high=[(512, 600)])
    r = evaluate_detection(p, y, tool_kg=3.3)
    assert (r.tool_kg, list(r.per_tool)) == (3.3, [3.3])
    assert r.per_tool[3.3].model_dump() == r.model_copy(update={"per_tool": {}}).model_dump()
