"""Resampling a 1 kHz recording to the real arm's 100 Hz: picked signals, recomputed observer, kept labels."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from pipelines.data.recording import Recording, RecordingHeader
from pipelines.data.resample import ResampleError, resample_factor, resample_recording
from pipelines.dynamics.robot import Tool, load_robot

RATE = 1000.0


@pytest.fixture(scope="module")
def ur5():
    return load_robot("ur5", tool=Tool(2.0, (0.0, 0.0, 0.05)))


def _recording(robot, n: int, q: np.ndarray, dq: np.ndarray, tau_m: np.ndarray, label: np.ndarray) -> Recording:
    header = RecordingHeader(serial="SN-RS", robot_model="ur5", urdf_sha256=robot.urdf_sha256, tool_mass_kg=2.0,
                             tool_com_m=(0.0, 0.0, 0.05), rate_hz=RATE, scenario="collision_session", source="sim",
                             observer_gain=(20.0,) * 6)
    segment = np.zeros(n, dtype=bool)
    segment[0] = True
    signals = {"q": q, "dq": dq, "q_d": q + 1e-3, "dq_d": dq, "tau_m": tau_m, "tau_mob": np.zeros((n, 6))}
    return Recording(header, np.arange(n) / RATE, {k: np.asarray(v, np.float32) for k, v in signals.items()},
                     label, segment, {"truth_force_n": np.zeros(n, np.float32)})


def _holding(robot, n: int, offset_nm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q0 = np.array([0.1, -1.2, 1.0, -0.5, 0.4, 0.2])
    gravity = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), q0)
    return np.tile(q0, (n, 1)), np.zeros((n, 6)), np.tile(gravity + offset_nm, (n, 1))


def test_a_linear_signal_stays_on_its_line_and_the_header_says_100_hz(ur5):
    n = 2000
    t = np.arange(n) / RATE
    q = np.outer(t, np.linspace(0.01, 0.06, 6))  # a constant-speed move
    dq = np.tile(np.linspace(0.01, 0.06, 6), (n, 1))
    out = resample_recording(_recording(ur5, n, q, dq, np.zeros((n, 6)), np.zeros(n, bool)), ur5)
    assert out.header.rate_hz == 100.0 and out.header.observer_gain == (20.0,) * 6
    assert out.header.extra["resampled_from_hz"] == 1000.0 and out.header.extra["resampling"] == "pick"
    assert len(out) == 200 and np.allclose(np.diff(out.t), 0.01)
    assert np.allclose(out.q, np.outer(out.t, np.linspace(0.01, 0.06, 6)), atol=1e-6)
    assert np.allclose(out.dq, dq[:200], atol=1e-7)
    assert out.truth == {}


def test_the_observer_is_recomputed_at_100_hz_a_constant_torque_settles_with_1_over_k0(ur5):
    n = 3000
    q, dq, tau_m = _holding(ur5, n, 5.0)
    out = resample_recording(_recording(ur5, n, q, dq, tau_m, np.zeros(n, bool)), ur5)
    r = out.tau_mob.astype(float)
    assert np.allclose(r[0], 0.0)
    assert np.allclose(r[-1], -5.0, atol=1e-3)  # the unexplained motor torque, sign as τ_ext = −offset
    at_tau = r[5, 0] / r[-1, 0]  # 50 ms = 1/k0 after the start: 1 − e^-1 of the step (100 Hz discretization)
    assert 0.55 < at_tau < 0.7


def test_a_contact_shorter_than_a_100_hz_period_stays_labelled(ur5):
    n = 1000
    q, dq, tau_m = _holding(ur5, n, 0.0)
    label = np.zeros(n, bool)
    label[503:507] = True  # 4 ms, between two kept samples (500 and 510)
    label[700:760] = True
    out = resample_recording(_recording(ur5, n, q, dq, tau_m, label), ur5)
    # onsets at the first kept sample at or after them (510 -> 51, 700 -> 70); the 60 ms push stays
    # labelled until the kept sample after its last closed one (760 -> 76)
    assert np.flatnonzero(out.collision).tolist() == [51, *range(70, 77)]


def test_wrong_rates_and_wrong_models_are_refused(ur5):
    assert resample_factor(1000.0, 100.0) == 10
    with pytest.raises(ResampleError, match="not a whole number"):
        resample_factor(1000.0, 300.0)
    n = 100
    rec = _recording(ur5, n, *_holding(ur5, n, 0.0), np.zeros(n, bool))
    other = load_robot("ur5", tool=Tool(0.0))
    with pytest.raises(ResampleError, match="0 kg tool, the recording declares 2 kg"):
        resample_recording(rec, other)
    bad = Recording(rec.header.model_copy(update={"urdf_sha256": "1" * 64}), rec.t, rec.signals, rec.collision,
                    rec.segment_start)
    with pytest.raises(ResampleError, match="not the recording's"):
        resample_recording(bad, ur5)
