"""The MOB + friction detector (reference/003 eq. 18) on synthetic residuals with known friction."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipelines.data.recording import SIGNALS, Recording, RecordingHeader
from pipelines.evaluate import evaluate_detection
from pipelines.models.base import DetectorError, detector_types, load_detector
from pipelines.models.mob import (
    STATE_FILE,
    MOBConfig,
    MOBFrictionDetector,
    friction_regressors,
    probability_from_ratio,
)
from pipelines.train.mob_fit import fit_mob

RATE_HZ = 1000.0
TAU_C = np.array([-10.0, -12.0, -5.0, -3.0, -3.5, -3.0])
TAU_S = np.array([-6.0, -7.0, -4.0, -2.0, -2.5, -2.0])
BETA1 = np.array([-1.0, 2.0, -3.0, 0.5, -1.0, 0.4])
BETA2 = np.array([-14.0, -20.0, -18.0, -7.0, -6.0, -5.0])


def _reference(rng: np.random.Generator, n: int) -> np.ndarray:
    """Reference joint velocity q̇_d [n, 6]: rests of 0.3–1 s and half-sine moves of 0.5–1.5 s, ≤ 1 rad/s."""
    dq_d = np.zeros((n, 6))
    for j in range(6):
        k = 0
        while k < n:
            rest, move = rng.integers(300, 1000), rng.integers(500, 1500)
            start, stop = min(k + rest, n), min(k + rest + move, n)
            dq_d[start:stop, j] = rng.uniform(-1, 1) * np.sin(np.linspace(0, np.pi, move))[: stop - start]
            k += rest + move
    return dq_d


def synthetic(seed: int, n: int = 20000, sigma_move: float = 0.3, sigma_still: float = 0.3,
              events: int = 0, amplitude: float = 8.0) -> Recording:
    """A recording whose τ_MOB is eq. 18's friction plus Gaussian noise plus labelled rectangular pushes."""
    rng = np.random.default_rng(seed)
    f32 = lambda a: a.astype(np.float32).astype(np.float64)  # noqa: E731 - as stored in a recording
    dq_d = f32(_reference(rng, n))
    dq = f32(dq_d + rng.normal(0, 1e-4, (n, 6)))
    q_d = f32(np.cumsum(dq_d, axis=0) / RATE_HZ)
    q = f32(q_d - rng.normal(0, 1e-3, (n, 6)))
    x = friction_regressors(dq, dq_d, q_d - q, 0.01, 1e-3)
    params = np.stack([TAU_C, TAU_C, TAU_S, BETA1, BETA2])
    still = np.abs(dq) < 0.01
    noise = rng.normal(0, 1, (n, 6)) * np.where(still, sigma_still, sigma_move)
    tau = np.einsum("njk,kj->nj", x, params) + noise
    label = np.zeros(n, dtype=bool)
    for onset in np.linspace(2000, n - 1000, events).astype(int) if events else []:
        length, joint = rng.integers(50, 300), rng.integers(0, 3)
        tau[onset:onset + length, joint] += amplitude * np.sign(rng.normal())
        label[onset:onset + length] = True
    tau[0] = 0.0
    header = RecordingHeader(serial=f"SYN-{seed}", robot_model="ur5", urdf_sha256="d" * 64, tool_mass_kg=0.0,
                             rate_hz=RATE_HZ, scenario="collision" if events else "free_motion", source="sim",
                             observer_gain=(20.0,) * 6, seed=seed)
    signals = {"q": q, "dq": dq, "q_d": q_d, "dq_d": dq_d, "tau_m": np.zeros((n, 6)), "tau_mob": tau}
    seg = np.zeros(n, dtype=bool)
    seg[0] = True
    return Recording(header, np.arange(n) / RATE_HZ, {s: signals[s].astype(np.float32) for s in SIGNALS},
                     label, seg)


@pytest.fixture(scope="module")
def free_rec() -> Recording:
    return synthetic(1, sigma_move=0.05, sigma_still=0.05)


def test_registered_as_mob():
    assert detector_types()["mob"] is MOBFrictionDetector


@pytest.mark.parametrize("rest_level", ["coulomb", "fitted"])
def test_fit_recovers_eq18_friction(free_rec, rest_level):
    det = MOBFrictionDetector(MOBConfig(rest_level=rest_level))
    fit_mob(det, [free_rec])
    tau_c, tau_rest, tau_s, beta1, beta2 = det.state.friction
    np.testing.assert_allclose(tau_c, TAU_C, atol=0.05)
    if rest_level == "coulomb":
        np.testing.assert_array_equal(tau_rest, tau_c)  # eq. 18 verbatim: the rest level is τ_c
    np.testing.assert_allclose(tau_rest, TAU_C, atol=0.05)  # the synthetic arm holds τ_c at rest
    np.testing.assert_allclose(tau_s, TAU_S, atol=0.05)
    np.testing.assert_allclose(beta1, BETA1, atol=0.1)
    np.testing.assert_allclose(beta2, BETA2, atol=0.1)
    assert np.abs(det.external_torque(free_rec)[200:]).max() < 0.5


def _free_error(det: MOBFrictionDetector, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    warm = int(3 / 20 * RATE_HZ)  # observer settling, left out of the fit
    e = det.external_torque(rec)[warm:]
    still = np.abs(rec.dq[warm:]) < det.cfg.velocity_eps_rad_s
    return e, still


def test_paper_policy_is_25_percent_on_joints_1_to_3_and_100_percent_on_4_to_6():
    rec = synthetic(2, sigma_move=0.3, sigma_still=0.3)
    det = MOBFrictionDetector(MOBConfig(policy="paper", split_standstill=False))
    fit_mob(det, [rec])
    e, _ = _free_error(det, rec)
    expected = np.abs(e).max(axis=0) * np.array([0.25, 0.25, 0.25, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(det.state.thresholds_nm[0], expected, rtol=1e-9)
    np.testing.assert_array_equal(det.state.thresholds_nm[0], det.state.thresholds_nm[1])


def test_standstill_gets_its_own_thresholds_when_noisier():
    rec = synthetic(3, sigma_move=0.3, sigma_still=1.5)
    det = MOBFrictionDetector(MOBConfig(policy="paper"))
    fit_mob(det, [rec])
    e, still = _free_error(det, rec)
    for j in range(6):
        fraction = det.cfg.paper_fraction[j]
        assert det.state.thresholds_nm[0, j] == pytest.approx(fraction * np.abs(e[~still[:, j], j]).max())
        assert det.state.thresholds_nm[1, j] == pytest.approx(fraction * np.abs(e[still[:, j], j]).max())
    ratio = det.state.sigma_nm[1] / det.state.sigma_nm[0]
    assert np.all((ratio > 3.5) & (ratio < 6.5))


def test_score_exceeds_099_exactly_where_a_joint_exceeds_its_threshold():
    det = MOBFrictionDetector(MOBConfig(policy="paper"))
    fit_mob(det, [synthetic(4, sigma_still=1.0)])
    test = synthetic(5, sigma_still=1.0, events=10)
    p = det.score(test)
    assert p.dtype == np.float32 and p.shape == (len(test),)
    assert p.min() >= 0 and p.max() <= 1
    e = np.abs(det.external_torque(test))
    still = np.abs(test.dq) < det.cfg.velocity_eps_rad_s
    thr = np.where(still, det.state.thresholds_nm[1], det.state.thresholds_nm[0])
    exceeds = np.any(e > thr, axis=1)
    exceeds[det.warmup_mask(test)] = False  # the observer's settling transient is never an alarm
    np.testing.assert_array_equal(p > 0.99, exceeds)
    assert 0 < exceeds.mean() < 1
    assert p[0] == 0.0


def test_score_is_zero_at_every_segment_start():
    det = MOBFrictionDetector(MOBConfig(policy="paper"))
    fit_mob(det, [synthetic(4)])
    rec = synthetic(6, events=5, amplitude=30)
    rec.segment_start[[3000, 9000]] = True
    rec.tau_mob[[3000, 9000]] += 100.0
    p = det.score(rec)
    assert p[0] == 0 and p[3000] == 0 and p[9000] == 0


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.floats(0, 1e6, allow_nan=False), min_size=1, max_size=50))
def test_probability_from_ratio_is_monotone_and_exact_at_threshold(ratios):
    r = np.sort(np.array(ratios + [1.0, np.nextafter(1.0, 2.0), np.nextafter(1.0, 0.0)]))
    p = probability_from_ratio(r, np.zeros(len(r), dtype=bool))
    assert p.dtype == np.float32
    np.testing.assert_array_equal(p > 0.99, r > 1.0)  # float32 compared with the Python float 0.99
    np.testing.assert_array_equal(p.astype(np.float64) > 0.99, r > 1.0)
    assert np.all(np.diff(p) >= 0) and p.max() <= 1.0 and p.min() >= 0.0


def test_ksigma_chooses_k_for_best_event_f1_and_generalizes():
    train = synthetic(7, sigma_move=0.5, sigma_still=0.5, events=20, amplitude=5.0)
    det = MOBFrictionDetector(MOBConfig(policy="ksigma", onset_tolerance_ms=0, split_standstill=False))
    summary = fit_mob(det, [train])
    table = summary["k_search"]
    best = max(row["event_f1"] for row in table)
    assert det.state.k in [row["k"] for row in table if row["event_f1"] == best]
    assert 3.0 < det.state.k < 10.0  # above the noise (max ~4.5 σ), below the pushes (10 σ)
    np.testing.assert_allclose(det.state.thresholds_nm, det.state.k * det.state.sigma_nm)
    test = synthetic(8, sigma_move=0.5, sigma_still=0.5, events=20, amplitude=5.0)
    report = evaluate_detection(det.score(test), test.collision, dt_s=1 / RATE_HZ,
                                segments=test.segment_start)
    assert report.events == 20 and report.missed == 0 and report.false_positives <= 1


def test_ksigma_without_collisions_takes_the_smallest_k_without_false_alarms(free_rec):
    det = MOBFrictionDetector(MOBConfig(policy="ksigma"))
    summary = fit_mob(det, [free_rec])
    rows = {row["k"]: row for row in summary["k_search"]}
    assert rows[det.state.k]["false_positives"] == 0
    smaller = [k for k in rows if k < det.state.k]
    assert smaller and rows[max(smaller)]["false_positives"] > 0


def test_save_and_load_round_trip(tmp_path, free_rec):
    det = MOBFrictionDetector(MOBConfig(policy="ksigma", rest_level="fitted"))
    fit_mob(det, [free_rec])
    det.save(tmp_path / "mob")
    state = json.loads((tmp_path / "mob" / STATE_FILE).read_text())
    assert set(state["thresholds_nm"]) == {"motion", "standstill"} and len(state["friction"]["tau_c"]) == 6
    back = load_detector(tmp_path / "mob")
    assert isinstance(back, MOBFrictionDetector) and back.config() == det.config()
    test = synthetic(9, events=5)
    np.testing.assert_array_equal(back.score(test), det.score(test))


def test_damaged_state_is_refused(tmp_path, free_rec):
    det = MOBFrictionDetector()
    fit_mob(det, [free_rec])
    folder = det.save(tmp_path / "mob")
    (folder / STATE_FILE).write_text("{not json")
    with pytest.raises(DetectorError, match="not JSON"):
        load_detector(folder)
    (folder / STATE_FILE).write_text(json.dumps({"format": 1, "friction": {}}))
    with pytest.raises(DetectorError, match="malformed MOB state"):
        load_detector(folder)
    (folder / STATE_FILE).write_text(json.dumps({"format": 7}))
    with pytest.raises(DetectorError, match="unknown MOB state format 7"):
        load_detector(folder)
    (folder / STATE_FILE).unlink()
    with pytest.raises(DetectorError, match="never fitted"):
        load_detector(folder)


def test_bad_use_is_refused(free_rec):
    with pytest.raises(DetectorError, match="not fitted"):
        MOBFrictionDetector().score(free_rec)
    with pytest.raises(DetectorError, match="unknown fit options"):
        fit_mob(MOBFrictionDetector(), [free_rec], epochs=3)
    with pytest.raises(DetectorError, match="at least one recording"):
        fit_mob(MOBFrictionDetector(), [])
    labelled = free_rec.slice(0, 400)
    labelled.collision[:] = True
    with pytest.raises(DetectorError, match="too little free motion"):
        fit_mob(MOBFrictionDetector(), [labelled])
    with pytest.raises(DetectorError, match="invalid MOB config"):
        MOBFrictionDetector.load_state(".", {"policy": "magic"})
