"""Judging detectors on real logs: event counting, FP-budget operating points, label alignment, options."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipelines.data.recording import SIGNALS, Recording, RecordingHeader
from pipelines.evaluate import evaluate_many
from pipelines.experiments.real_labels import align_labels, response_onsets
from pipelines.experiments.real_metrics import (
    at_miss_budget,
    figures,
    least_missed,
    miss_curve,
    real_report,
    threshold_for_budget,
)
from pipelines.features import MinMaxScaler
from pipelines.models.mob import MOBConfig, MOBFrictionDetector, MOBState
from pipelines.train.config import resolve_config
from pipelines.train.data import WindowDataModule, after_onset
from pipelines.train.mob_fit import budget_k

RATE_HZ = 100.0


def recording(label: np.ndarray, tau_mob: np.ndarray | None = None, seg: np.ndarray | None = None,
              seed: int = 0) -> Recording:
    """A 100 Hz recording with the given label; small random motion, τ_MOB as given (else noise)."""
    n = len(label)
    rng = np.random.default_rng(seed)
    dq = rng.normal(0, 0.3, (n, 6))
    signals = {"q": np.cumsum(dq, axis=0) / RATE_HZ, "dq": dq, "q_d": np.zeros((n, 6)), "dq_d": dq.copy(),
               "tau_m": np.zeros((n, 6)),
               "tau_mob": tau_mob if tau_mob is not None else rng.normal(0, 1, (n, 6))}
    segments = np.zeros(n, dtype=bool) if seg is None else seg.copy()
    segments[0] = True
    header = RecordingHeader(serial="REAL-T", robot_model="m0609", urdf_sha256="d" * 64, tool_mass_kg=0.0,
                             rate_hz=RATE_HZ, scenario="collision", source="import", observer_gain=(20.0,) * 6)
    return Recording(header, np.arange(n) / RATE_HZ, {s: signals[s].astype(np.float32) for s in SIGNALS},
                     np.asarray(label, dtype=bool), segments)


def test_an_event_cut_by_an_observer_restart_counts_once_as_the_labels_do():
    label = np.zeros(2000, dtype=bool)
    label[500:560] = True
    seg = np.zeros(2000, dtype=bool)
    seg[530] = True  # a seg_break inside the labelled run
    rec = recording(label, seg=seg)
    score = np.where(label, 0.999, 0.0).astype(np.float32)
    generic = evaluate_many([(score, label, 0.0, seg)], threshold=0.99, cf_ms=10, dt_s=0.01)
    assert generic.events == 2
    real = figures([score], [rec], 0.99)
    assert (real.events, real.missed, real.false_positives) == (1, 0, 0)
    assert real.dd_median_ms == 0.0


def test_the_budget_threshold_is_the_lowest_that_keeps_the_false_alarms_within_it():
    rng = np.random.default_rng(3)
    n = 36000  # 6 minutes at 100 Hz
    label = np.zeros(n, dtype=bool)
    for onset in range(1000, n - 1000, 1500):
        label[onset:onset + 50] = True
    score = np.clip(rng.beta(1, 30, n) + label * 0.5, 0, 1).astype(np.float32)
    rec = recording(label)
    threshold = threshold_for_budget([score], [rec], 30.0)
    assert real_report([score], [rec], threshold).fpn_per_hour <= 30.0
    lower = np.nextafter(np.float32(threshold), np.float32(0))
    free = score[~label]
    below = free[free < threshold].max()
    assert real_report([score], [rec], float(min(lower, below))).fpn_per_hour > 30.0


def test_labels_move_to_the_torque_response():
    n = 1000
    label = np.zeros(n, dtype=bool)
    label[300:380] = True
    tau = np.random.default_rng(1).normal(0, 0.1, (n, 6))
    tau[312:380, 2] += 5.0  # the torque responds 12 samples (120 ms) after the switch
    rec = recording(label, tau_mob=tau)
    residual = MOBFrictionDetector(MOBConfig(policy="paper"),
                                   MOBState(np.zeros((5, 6)), np.full((2, 6), 0.1), np.ones((2, 6)),
                                            np.ones((2, 6))))
    onsets, response = response_onsets(rec, residual)
    assert onsets.tolist() == [300] and response.tolist() == [312]
    aligned = align_labels(rec, residual)
    assert np.flatnonzero(aligned.collision)[[0, -1]].tolist() == [312, 379]
    assert rec.collision[300]  # the original is untouched


def test_onset_ignore_leaves_out_the_first_windows_of_every_label():
    label = np.zeros(600, dtype=bool)
    label[100:200] = True
    label[400:450] = True
    assert np.flatnonzero(after_onset(label, 10)).tolist() == [*range(100, 110), *range(400, 410)]
    rec = recording(label)
    plain = WindowDataModule([rec], "ver4", resolve_config(val_fraction=0.0))
    skipped = WindowDataModule([rec], "ver4", resolve_config(val_fraction=0.0, onset_ignore_ms=100.0))
    assert len(plain.train_set) - len(skipped.train_set) == 20
    assert int(plain.train_set.labels.sum()) - int(skipped.train_set.labels.sum()) == 20


def test_a_quantile_scaler_is_not_stretched_by_outliers():
    samples = np.random.default_rng(2).normal(0, 1, (10000, 6, 4))
    samples[0, 0, 0] = 500.0
    extremes = MinMaxScaler.fit("ver4", samples)
    robust = MinMaxScaler.fit("ver4", samples, quantile=0.001)
    assert extremes.maximum[0, 0] == 500.0
    assert 2.5 < robust.maximum[0, 0] < 4.0
    assert np.all(np.abs(robust.transform(samples[1:100])) < 2)


def test_the_budget_k_is_the_smallest_within_budget_else_the_largest():
    table = [{"k": 2.0, "fpn_per_hour": 900.0}, {"k": 4.0, "fpn_per_hour": 29.0}, {"k": 6.0, "fpn_per_hour": 3.0}]
    assert budget_k(table, 30.0) == 4.0
    assert budget_k(table, 1.0) == 6.0


def test_a_held_out_log_alone_sets_the_calibrated_threshold():
    from pipelines.experiments.real import seed_figures

    rng = np.random.default_rng(5)
    n = 36000
    label = np.zeros(n, dtype=bool)
    for onset in range(1000, n - 1000, 1500):
        label[onset:onset + 50] = True
    rec = recording(label)
    seen = np.clip(rng.beta(1, 60, n) + label * 0.5, 0, 1).astype(np.float32)  # overconfident: trained on
    unseen = np.clip(rng.beta(1, 12, n) + label * 0.5, 0, 1).astype(np.float32)  # the log it never saw
    train_scores, train = [seen, unseen], [rec, rec]
    every = seed_figures(1, train_scores, [unseen], train, [rec], 0.99, [rec])
    held_out = seed_figures(1, train_scores, [unseen], train, [rec], 0.99, [rec], calibrate_on=[1])
    assert held_out.calibrated.threshold == threshold_for_budget([unseen], [rec], 30.0)
    assert held_out.calibrated.threshold > every.calibrated.threshold
    assert held_out.calibrated.fpn_per_hour <= 30.0 < every.calibrated.fpn_per_hour


def test_a_calibration_log_must_be_one_of_the_training_logs():
    from pipelines.experiments.real import RECIPES
    from pipelines.experiments.real_logs import REAL_SPLIT
    from pipelines.experiments.real_run import _left_out

    names = list(REAL_SPLIT["train"][2])
    assert _left_out(RECIPES["heldout-calibration"].calibration_log, names) == [names.index("tool5kg_log6.csv.gz")]
    assert _left_out(None, names) == []
    with pytest.raises(ValueError, match="tool5kg_log7.csv.gz.*not in the training split"):
        _left_out("tool5kg_log7.csv.gz", names)


def test_the_friction_input_replaces_tau_mob_by_what_the_friction_model_leaves():
    from pipelines.experiments.real import _friction_compensated

    rng = np.random.default_rng(7)
    n = 6000
    label = np.zeros(n, dtype=bool)
    label[3000:3060] = True
    base = recording(label, seed=1)
    dq = base.signals["dq"].astype(np.float64)
    friction = 4.0 * np.sign(dq) + 2.0 * dq  # Coulomb + viscous per joint
    tau = (friction + rng.normal(0, 0.05, (n, 6))).astype(np.float32)
    rec = dataclasses.replace(base, signals={**base.signals, "tau_mob": tau})
    [fitted], [other] = _friction_compensated([rec], [rec])
    assert np.std(fitted.tau_mob) < 0.1 * np.std(rec.tau_mob)  # the friction is taken out
    assert np.array_equal(other.tau_mob, fitted.tau_mob) and np.array_equal(other.dq, rec.dq)


def _events_recording(n_events: int, silent: int, free_level: float = 0.0, seed: int = 0):
    """n_events 0.5 s collisions 3 s apart; the first `silent` score 0 (no response), the rest 0.9."""
    n = 300 * (n_events + 1)
    label = np.zeros(n, dtype=bool)
    score = np.full(n, free_level, dtype=np.float32)
    for i in range(n_events):
        onset = 300 * (i + 1)
        label[onset:onset + 50] = True
        score[onset + 5:onset + 50] = 0.0 if i < silent else 0.9
    return score, recording(label, seed=seed)


def test_the_df_goal_point_is_the_highest_threshold_that_misses_at_most_the_budget():
    score, rec = _events_recording(80, silent=2)  # ⌊2.5 % of 80⌋ = 2 may be missed
    curve = miss_curve([score], [rec])
    goal = at_miss_budget(curve)
    assert goal is not None and goal.missed == 2 and goal.false_positives == 0
    assert goal.threshold < 0.9 <= min(f.threshold for f in curve if f.missed > 2)
    assert least_missed(curve).missed == 2


def test_the_df_goal_is_never_reached_when_more_events_than_the_budget_show_no_response():
    score, rec = _events_recording(80, silent=3)
    curve = miss_curve([score], [rec])
    assert at_miss_budget(curve) is None
    assert least_missed(curve).missed == 3


def test_misses_rise_again_when_the_threshold_drops_below_the_free_motion_score():
    score, rec = _events_recording(40, silent=0, free_level=0.5)
    curve = miss_curve([score], [rec])
    low = [f for f in curve if f.threshold < 0.5]
    assert low and all(f.missed == 40 for f in low)  # one alarm from the start: every event missed
    fewest = least_missed(curve)
    assert fewest.missed == 0 and 0.5 <= fewest.threshold < 0.9


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_the_goal_points_agree_with_the_miss_curve(seed: int):
    rng = np.random.default_rng(seed)
    score, rec = _events_recording(40, silent=int(rng.integers(0, 4)))
    score = np.clip(score + rng.beta(1, 20, score.size).astype(np.float32), 0, 1).astype(np.float32)
    curve = miss_curve([score], [rec])
    fewest, goal = least_missed(curve), at_miss_budget(curve)
    assert fewest.missed == min(f.missed for f in curve)
    assert (goal is None) == (fewest.missed > 1)  # ⌊2.5 % of 40⌋ = 1
    if goal is not None:
        assert goal.missed <= 1 and all(f.missed > 1 for f in curve if f.threshold > goal.threshold)


def _zero_friction_residual() -> MOBFrictionDetector:
    return MOBFrictionDetector(MOBConfig(policy="paper"),
                               MOBState(np.zeros((5, 6)), np.full((2, 6), 0.1), np.ones((2, 6)), np.ones((2, 6))))


def test_pseudo_onsets_lie_on_a_grid_at_least_a_second_from_every_label():
    from pipelines.experiments.real_labels import PSEUDO_STEP, pseudo_onsets

    label = np.zeros(3000, dtype=bool)
    label[1000:1060] = True
    onsets = pseudo_onsets(recording(label))
    assert onsets.size and np.all(onsets % PSEUDO_STEP == 8 % PSEUDO_STEP)
    assert np.all((onsets < 1000 - 100) | (onsets > 1059 + 100))


def test_an_event_is_separable_from_chance_only_once_its_torque_responds():
    from pipelines.experiments.real_labels import SEPARABLE_AT_MS, separability

    n, period = 40 * 400, 400
    label = np.zeros(n, dtype=bool)
    tau = np.random.default_rng(5).normal(0, 0.1, (n, 6))
    for onset in range(200, n - period, period):
        label[onset:onset + 60] = True
        tau[onset + 12:onset + 60, 1] += 2.0  # the torque responds 120 ms after the switch
    sep = separability([recording(label, tau_mob=tau)], _zero_friction_residual())
    share = dict(zip(SEPARABLE_AT_MS, sep.separable, strict=True))
    assert sep.events == 39 and sep.pseudo_onsets > 50
    assert share[0] < 0.4 and share[50] < 0.4 and share[100] < 0.4  # noise only: about the 10 % chance level
    assert share[150] == share[200] == share[300] == 1.0
    assert sep.chance_response > 0.3  # max over 6 joints x 43 samples of white noise crosses 3 σ often
    assert sep.never_above == (0.0, 0.0)  # a 20 σ step stands out of every free-motion window


def test_events_without_a_torque_response_are_counted_as_never_above_chance():
    from pipelines.experiments.real_labels import separability

    n, period = 121 * 400, 400
    label = np.zeros(n, dtype=bool)
    tau = np.random.default_rng(6).normal(0, 0.1, (n, 6))
    for i, onset in enumerate(range(200, n - period, period)):
        label[onset:onset + 60] = True
        if i % 3:
            tau[onset + 5:onset + 60, 4] += 2.0  # two in three events respond; the rest are silent taps
    sep = separability([recording(label, tau_mob=tau)], _zero_friction_residual())
    silent = 40 / 120  # a silent tap's window is free-motion noise: under the chance p50 / p90 half / 90 % of the time
    assert sep.events == 120
    assert sep.never_above[0] == pytest.approx(silent * 0.5, abs=0.08)
    assert sep.never_above[1] == pytest.approx(silent * 0.9, abs=0.08)


def test_a_fast_observer_recipe_refuses_recordings_at_another_gain(tmp_path):
    from pipelines.experiments.real import RECIPES, recipe_scores

    label = np.zeros(600, dtype=bool)
    rec = recording(label)  # τ_MOB at the import's 20 /s
    with pytest.raises(ValueError, match="k0 = 100 /s; recompute"):
        recipe_scores(RECIPES["fast-observer"], 1, [rec], [rec], tmp_path, ["x"])
    assert not any(tmp_path.iterdir())  # refused before anything is trained or written
