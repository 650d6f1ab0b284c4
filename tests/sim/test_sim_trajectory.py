"""Random acceleration–uniform–deceleration trajectories: limits, consistency, pauses."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.sim.trajectory import random_point_to_point, trapezoid_profile, trapezoid_timing

DT = 1e-3
LOW, HIGH = np.array([-3.0, -2.6, -2.4, -3, -3, -3]), np.array([3.0, -0.5, 2.4, 3, 3, 3])
VMAX, AMAX = np.array([3.15, 3.15, 3.15, 3.2, 3.2, 3.2]), np.full(6, 1.5)


@pytest.fixture(scope="module")
def trajectory():
    return random_point_to_point(
        np.random.default_rng(3), 120_000, DT, LOW, HIGH, VMAX, AMAX, (0.3, 0.9), (0.3, 3.0), 0.5
    )


def test_reference_stays_inside_position_speed_and_acceleration_limits(trajectory) -> None:
    assert np.all(trajectory.q >= LOW - 1e-12) and np.all(trajectory.q <= HIGH + 1e-12)
    assert np.all(np.abs(trajectory.dq) <= 0.9 * VMAX + 1e-9)
    assert np.all(np.abs(trajectory.ddq) <= AMAX + 1e-9)
    assert np.abs(trajectory.dq).max() > 0.5 * VMAX.min()  # some moves reach a good share of the limit


def test_velocity_and_acceleration_are_the_derivatives(trajectory) -> None:
    dq_numeric = np.diff(trajectory.q, axis=0) / DT
    assert np.abs(dq_numeric - trajectory.dq[:-1]).max() < AMAX.max() * DT * 1.01
    ddq_numeric = np.diff(trajectory.dq, axis=0) / DT
    smooth = (np.abs(np.diff(trajectory.ddq, axis=0)) < 1e-12).all(axis=1)
    assert np.abs(ddq_numeric - trajectory.ddq[:-1])[smooth].max() < 1e-6


def test_moves_are_separated_by_pauses_at_rest(trajectory) -> None:
    still = ~trajectory.moving
    assert 0.15 < still.mean() < 0.6
    assert np.all(trajectory.dq[still] == 0.0)
    assert np.all(trajectory.q[:500] == trajectory.q[0])  # initial hold
    starts = np.flatnonzero(np.diff(trajectory.moving.astype(int)) == 1)
    assert len(starts) > 10


def test_trapezoid_reaches_one_with_the_limits() -> None:
    delta = np.array([2.0, -1.0, 0.5, 0, 0, 0.1])
    total, accel = trapezoid_timing(delta, np.full(6, 1.0), np.full(6, 2.0))
    assert (total, accel) == pytest.approx((2.5, 0.5))  # 2 rad at 1 rad/s, 0.5 s ramps at 2 rad/s²
    s, ds, dds = trapezoid_profile(np.array([0.0, 0.5, 1.25, 2.5, 3.0]), total, accel)
    np.testing.assert_allclose(s * 2.0, [0.0, 0.25, 1.0, 2.0, 2.0])  # ½·2·0.5² = 0.25 rad
    np.testing.assert_allclose(ds * 2.0, [0.0, 1.0, 1.0, 0.0, 0.0])
    total, accel = trapezoid_timing(np.array([0.1, 0, 0, 0, 0, 0]), np.full(6, 1.0), np.full(6, 2.0))
    assert total == pytest.approx(2 * accel)  # short move: a triangle
