"""The drive's reference lag (controller.reference_lag_s): off by default, a pure delay of what is tracked."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pipelines.sim import Session, SimConfigError, simulate, twin_config
from pipelines.sim.controller import lagged_reference


@given(st.floats(0.0, 0.02), st.integers(30, 200))
def test_the_lagged_reference_is_the_signal_earlier_by_the_lag(lag_s, n):
    dt = 1e-3
    t = np.arange(n) * dt
    ramp = np.c_[t, 2.0 * t]
    out = lagged_reference(ramp, lag_s, dt)
    expected = np.maximum(t - lag_s, 0.0)
    assert np.allclose(out[:, 0], expected, atol=1e-12)
    assert np.allclose(out[:, 1], 2.0 * expected, atol=1e-12)


def test_no_lag_keeps_the_signal_and_the_config_hash():
    signal = np.random.default_rng(0).normal(size=(50, 6))
    assert lagged_reference(signal, 0.0, 1e-3) is signal
    config = twin_config("ur5")
    assert config.controller.reference_lag_s == 0.0
    lagged = config.with_overrides({"controller": {"reference_lag_s": 0.005}})
    assert lagged.sha256() != config.sha256()


def test_a_lag_outside_its_range_is_refused_by_name():
    with pytest.raises(SimConfigError, match="reference_lag_s"):
        twin_config("ur5").with_overrides({"controller": {"reference_lag_s": -0.001}})


def _lag_ms(rec, joint: int) -> float:
    """The least-squares lag of q_d − q on q̇_d, in ms (how the real M0609 logs were measured)."""
    moving = np.abs(rec.dq_d[:, joint]) > 0.05
    a = np.c_[rec.dq_d[moving, joint], np.ones(moving.sum())]
    return float(np.linalg.lstsq(a, (rec.q_d - rec.q)[moving, joint], rcond=None)[0][0] * 1e3)


def test_the_logged_reference_leads_the_arm_by_the_lag():
    config = twin_config("ur5")
    session = Session("UR5-LAG-1", 3, "free_motion", 0.0, 8.0)
    plain = simulate(config, session)
    lagged = simulate(config.with_overrides({"controller": {"reference_lag_s": 0.006}}), session)
    assert np.array_equal(plain.q_d, lagged.q_d)  # the logged reference is the same motion
    for joint in (0, 1, 2):
        assert _lag_ms(lagged, joint) - _lag_ms(plain, joint) == pytest.approx(6.0, abs=0.5)
