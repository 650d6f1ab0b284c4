from pathlib import Path

import numpy as np
import pytest

from pipelines.acceptance.gates import GateFileError, check_gates, load_gates
from pipelines.evaluate import evaluate_detection


def _collision_trace(events: int, missed: int, delay: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Events of 100 ms every 1 s; the first `missed` get no alarm, the rest an alarm `delay` ms late."""
    n = events * 1000
    label = np.zeros(n, bool)
    p = np.zeros(n, np.float32)
    for e in range(events):
        onset = e * 1000 + 200
        label[onset:onset + 100] = True
        if e >= missed:
            p[onset + delay:onset + 100] = 1.0
    return p, label


def _free_trace(minutes: float, false_alarms: int) -> tuple[np.ndarray, np.ndarray]:
    n = int(minutes * 60_000)
    p = np.zeros(n, np.float32)
    for k in range(false_alarms):
        start = (k + 1) * n // (false_alarms + 1)
        p[start:start + 20] = 1.0
    return p, np.zeros(n, bool)


def _reports(events=80, missed=0, minutes=15.0, fa=0, delay=10):
    gates = load_gates()
    coll = evaluate_detection(*_collision_trace(events, missed, delay), threshold=gates.threshold,
                              cf_ms=gates.cf_ms, grace_ms=gates.grace_ms)
    free = evaluate_detection(*_free_trace(minutes, fa), threshold=gates.threshold, cf_ms=gates.cf_ms,
                              grace_ms=gates.grace_ms)
    return gates, coll, free


def test_default_gates_accept_a_good_model():
    gates, coll, free = _reports()
    verdict = check_gates(gates, coll, free, seen_by_baseline=0)
    assert verdict.accepted, verdict.summary()
    assert [c.name for c in verdict.checks] == [
        "evidence.collisions", "evidence.free_motion_minutes", "evidence.source_holdout_unseen", "detection.df_rate",
        "detection.dd_mean_ms", "detection.dd_p95_ms", "false_positives.fpn_per_hour_cf"]
    dd = next(c for c in verdict.checks if c.name == "detection.dd_mean_ms")
    assert dd.measured == pytest.approx(12.0)  # 10 ms delay + CF of 3 ms adds 2 ms


def test_false_alarms_fail_with_the_specific_reason():
    gates, coll, free = _reports(fa=3)
    verdict = check_gates(gates, coll, free, seen_by_baseline=0)
    assert not verdict.accepted
    [failure] = verdict.failures
    assert failure.name == "false_positives.fpn_per_hour_cf"
    assert failure.measured == pytest.approx(12.0)
    assert "false alarms with CF (3)" in failure.reason and "exceeds the limit 20/h" in failure.reason


def test_missed_collisions_and_slow_detection_fail():
    gates, coll, free = _reports(events=60, missed=6, delay=30)
    verdict = check_gates(gates, coll, free, seen_by_baseline=0)
    names = {c.name for c in verdict.failures}
    assert names == {"detection.df_rate", "detection.dd_mean_ms"}
    assert "missed collisions (6/60)" in verdict.summary()


def test_too_little_evidence_fails_even_with_zero_errors():
    gates, coll, free = _reports(events=20, minutes=5)
    verdict = check_gates(gates, coll, free, seen_by_baseline=0)
    names = {c.name for c in verdict.failures}
    assert {"evidence.collisions", "evidence.free_motion_minutes"} <= names


def test_gate_file_errors_are_specific(tmp_path: Path):
    text = load_gates().model_dump()
    bad = tmp_path / "g.toml"
    bad.write_text("schema_version = 7\n")
    with pytest.raises(GateFileError, match="unknown gate file schema version 7"):
        load_gates(bad)
    bad.write_text("this is = = not toml")
    with pytest.raises(GateFileError, match="not valid TOML"):
        load_gates(bad)
    bad.write_bytes(b"\xff\xfe not utf-8")
    with pytest.raises(GateFileError, match="not valid TOML"):
        load_gates(bad)
    with pytest.raises(GateFileError, match="no such gate file"):
        load_gates(tmp_path / "missing.toml")
    assert text["detection"]["df_rate_upper95_max"] == 0.05


@pytest.mark.parametrize("seen", [1, None])
def test_collisions_the_baseline_trained_on_are_not_evidence(seen):
    gates, coll, free = _reports()
    verdict = check_gates(gates, coll, free, seen_by_baseline=seen)
    [failure] = verdict.failures
    assert failure.name == "evidence.source_holdout_unseen"
    assert ("1 of 1 recordings the baseline was trained on" if seen else "cannot tell") in failure.reason


def test_a_gate_file_may_waive_the_unseen_holdout(tmp_path):
    text = (Path(__file__).parents[2] / "pipelines/acceptance/default_gates.toml").read_text()
    path = tmp_path / "gates.toml"
    path.write_text(text.replace("unseen_source_holdout = true", "unseen_source_holdout = false"))
    _, coll, free = _reports()
    verdict = check_gates(load_gates(path), coll, free, seen_by_baseline=3)
    assert verdict.accepted and "evidence.source_holdout_unseen" not in [c.name for c in verdict.checks]
