"""Random joint-space point-to-point trajectories: acceleration–uniform–deceleration moves with pauses.

All six joints start and stop together (one normalized trapezoidal profile s(t) ∈ [0, 1] scaled per
joint by its displacement), as on the real M0609 logs. The leading joint reaches a random fraction
of its speed limit unless its acceleration limit makes the move a triangle. Targets are uniform in
the workspace box; pauses of random length separate the moves (standstill, where static friction
and gravity mismatch show, matters as much as motion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_JOINTS = 6


@dataclass(frozen=True)
class Trajectory:
    """Reference q_d [n, 6] (rad), q̇_d (rad/s), q̈_d (rad/s²) and whether the reference is moving [n]."""

    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    moving: np.ndarray

    def __len__(self) -> int:
        return len(self.q)


def trapezoid_timing(delta: np.ndarray, v_max: np.ndarray, a_max: np.ndarray) -> tuple[float, float]:
    """Return (T, t_a) in s of a synchronized trapezoidal move of displacements `delta` (rad).

    The normalized profile s(t) has peak rate 1/(T − t_a) and acceleration 1/(t_a (T − t_a)); both are
    limited so that no joint exceeds its speed limit v_max (rad/s) or acceleration limit a_max (rad/s²).
    """
    span = np.maximum(np.abs(delta), 1e-9)
    rate = float(np.min(v_max / span))
    accel = float(np.min(a_max / span))
    if rate * rate / accel < 1.0:
        t_a = rate / accel
        return 1.0 / rate + t_a, t_a
    t_a = float(np.sqrt(1.0 / accel))
    return 2.0 * t_a, t_a


def trapezoid_profile(
    t: np.ndarray, total_s: float, accel_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return s, ṡ, s̈ of the normalized trapezoid at times t (s) from the move's start."""
    rate = 1.0 / (total_s - accel_s)
    accel = rate / accel_s
    t = np.clip(t, 0.0, total_s)
    rise, fall = t < accel_s, t > total_s - accel_s
    s = np.where(rise, 0.5 * accel * t**2, 0.5 * accel * accel_s**2 + rate * (t - accel_s))
    s = np.where(fall, 1.0 - 0.5 * accel * (total_s - t) ** 2, s)
    ds = np.where(rise, accel * t, np.where(fall, accel * (total_s - t), rate))
    dds = np.where(rise, accel, np.where(fall, -accel, 0.0))
    return s, ds, dds


def random_point_to_point(
    rng: np.random.Generator,
    n: int,
    dt_s: float,
    low: np.ndarray,
    high: np.ndarray,
    v_max: np.ndarray,
    a_max: np.ndarray,
    speed_fraction: tuple[float, float],
    pause_s: tuple[float, float],
    initial_hold_s: float = 0.5,
) -> Trajectory:
    """Return n samples (period dt_s) of random point-to-point moves inside [low, high] (rad).

    Moves are trapezoidal up to speed_fraction × v_max (rad/s) and a_max (rad/s²); pauses last
    uniform(pause_s) seconds. The reference starts at rest at a random pose after `initial_hold_s`.
    """
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    q, dq, ddq = np.empty((n, N_JOINTS)), np.zeros((n, N_JOINTS)), np.zeros((n, N_JOINTS))
    moving = np.zeros(n, dtype=bool)
    pose = rng.uniform(low, high)
    cursor = min(n, int(round(initial_hold_s / dt_s)))
    q[:cursor] = pose
    while cursor < n:
        target = rng.uniform(low, high)
        total_s, accel_s = trapezoid_timing(target - pose, rng.uniform(*speed_fraction) * v_max, a_max)
        steps = int(np.ceil(total_s / dt_s))
        stop = min(n, cursor + steps)
        s, ds, dds = trapezoid_profile(np.arange(stop - cursor) * dt_s, total_s, accel_s)
        delta = target - pose
        q[cursor:stop] = pose + s[:, None] * delta
        dq[cursor:stop] = ds[:, None] * delta
        ddq[cursor:stop] = dds[:, None] * delta
        moving[cursor:stop] = True
        pose, cursor = target, stop
        hold = min(n, cursor + int(round(rng.uniform(*pause_s) / dt_s)))
        q[cursor:hold] = pose
        cursor = hold
    return Trajectory(q, dq, ddq, moving)
