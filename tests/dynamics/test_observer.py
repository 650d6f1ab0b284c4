"""The momentum observer: the 1/k0 step response on a perfect model, and the twin's fast batch version."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from pipelines.dynamics import MomentumObserver, load_robot, momentum_observer
from pipelines.dynamics.robot import Tool
from pipelines.sim import Session, simulate, twin_config
from pipelines.sim.mob import batch_momentum_observer
from pipelines.sim.runner import nominal_model

DT = 1e-3
K0 = 20.0


def _held_arm_with_external_torque(tau_ext: np.ndarray, onset_s: float, duration_s: float):
    """A frictionless arm held by PD + exact gravity compensation; τ_ext switched on at onset_s."""
    robot = load_robot("ur5")
    model, data = robot.model, robot.model.createData()
    q_hold = np.array([0.3, -1.2, 1.0, -0.8, 0.5, 0.2])
    q, v = q_hold.copy(), np.zeros(6)
    kp, kd = np.array([3000, 3000, 2000, 800, 800, 600.0]), np.array([150, 150, 80, 25, 25, 18.0])
    n, substeps = int(duration_s / DT), 10
    qs, vs, taus = np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6))
    for k in range(n):
        tau_m = pin.computeGeneralizedGravity(model, data, q) + kp * (q_hold - q) - kd * v
        qs[k], vs[k], taus[k] = q, v, tau_m
        external = tau_ext if k * DT >= onset_s else np.zeros(6)
        for _ in range(substeps):  # fine integration: the observer, not the integrator, is under test
            a = pin.aba(model, data, q, v, tau_m + external)
            v = v + DT / substeps * a
            q = q + DT / substeps * v
    return robot, qs, vs, taus


def test_constant_external_torque_appears_with_time_constant_one_over_k0() -> None:
    tau_ext = np.array([0.0, 15.0, 0.0, 0.0, 0.0, 0.0])
    onset = 0.2
    robot, q, v, tau_m = _held_arm_with_external_torque(tau_ext, onset, 0.6)
    r = momentum_observer(robot, q, v, tau_m, DT, K0)
    t = np.arange(len(q)) * DT - onset
    window = (t > 0.005) & (t < 0.15)  # fit ln(1 − r/τ_ext) = −t/T + c on the rise
    slope = np.polyfit(t[window], np.log(1.0 - r[window, 1] / 15.0), 1)[0]
    assert -1.0 / slope == pytest.approx(1 / K0, rel=0.03)
    assert t[np.argmax(r[:, 1] >= (1 - np.exp(-1)) * 15.0)] == pytest.approx(1 / K0, abs=0.003)
    assert r[-1, 1] == pytest.approx(15.0, rel=0.01)
    assert np.abs(r[t < 0]).max() < 0.05
    assert np.abs(r[:, [0, 2, 3, 4, 5]]).max() < 0.05 * 15.0
    fast = batch_momentum_observer(robot, q, v, tau_m, DT, K0)
    np.testing.assert_allclose(fast, r, atol=1e-9)


@pytest.fixture(scope="module")
def twin_recording():
    config = twin_config("ur5")
    return config, simulate(config, Session("OBS-1", 3, "collision_session", 2.0, 4.0))


def test_batch_observer_equals_streaming_and_contract_observers(twin_recording) -> None:
    config, rec = twin_recording
    nominal = nominal_model(config, nominal_tool(rec))
    q, v, tau = (np.asarray(x, dtype=np.float64) for x in (rec.q, rec.dq, rec.tau_m))
    starts = np.zeros(len(q), dtype=bool)
    starts[[0, 1500, 2600]] = True
    fast = batch_momentum_observer(nominal, q, v, tau, DT, 20.0, starts)
    contract = momentum_observer(nominal, q, v, tau, DT, 20.0, starts)
    np.testing.assert_allclose(fast, contract, rtol=0, atol=1e-8)
    observer = MomentumObserver(nominal, DT, 20.0)
    streamed = np.empty_like(q)
    for k in range(len(q)):
        if starts[k]:
            observer.reset()
        streamed[k] = observer.update(q[k], v[k], tau[k])
    np.testing.assert_allclose(fast, streamed, rtol=0, atol=1e-8)
    assert np.all(fast[starts] == 0.0)


def nominal_tool(rec) -> Tool:
    """The tool a recording's header declares."""
    return Tool(rec.header.tool_mass_kg, rec.header.tool_com_m)


def test_recorded_tau_mob_is_the_nominal_observer_of_the_recorded_signals(twin_recording) -> None:
    config, rec = twin_recording
    nominal = nominal_model(config, nominal_tool(rec))
    again = momentum_observer(
        nominal,
        rec.q.astype(float),
        rec.dq.astype(float),
        rec.tau_m.astype(float),
        DT,
        rec.header.observer_gain,
        rec.segment_start,
    )
    # the twin ran the observer on float64 signals; the file stores them as float32
    np.testing.assert_allclose(again, rec.tau_mob, atol=0.05)
    assert np.abs(rec.tau_mob).max() > 5.0
