"""The unit's momentum observer over a whole session, as fast as pinocchio allows.

Numerically the same observer as `pipelines.dynamics.observer` (same discretization, same nominal
model, same restart rule at segment starts; agreement to floating-point summation order, checked
in tests/dynamics/test_observer.py). Because τ_MOB never feeds back into the controller, computing it after
the loop gives the samples the unit computes online. Per sample it costs one crba, one Coriolis
matrix and one gravity evaluation; the products p = M q̇, β = g − Cᵀ q̇ and the recursion run
compiled, without per-sample numpy temporaries.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pipelines.dynamics.friction import compiled
from pipelines.dynamics.observer import DEFAULT_GAIN, observer_gain
from pipelines.dynamics.robot import RobotModel

N_JOINTS = 6


@compiled
def _momentum_and_beta(
    k: int,
    upper: np.ndarray,
    coriolis: np.ndarray,
    gravity: np.ndarray,
    qdot: np.ndarray,
    momentum: np.ndarray,
    beta: np.ndarray,
) -> None:
    for i in range(N_JOINTS):
        p = 0.0
        c = 0.0
        for j in range(N_JOINTS):
            m_ij = upper[i, j] if i <= j else upper[j, i]
            p += m_ij * qdot[k, j]
            c += coriolis[j, i] * qdot[k, j]
        momentum[k, i] = p
        beta[k, i] = gravity[i] - c


@compiled
def observer_recursion(
    momentum: np.ndarray, beta: np.ndarray, tau_m: np.ndarray, starts: np.ndarray, dt_s: float, k0: np.ndarray
) -> np.ndarray:
    """Return r [n, 6]: r_k = K0 (p_k − p_0 − Σ dt (τ_m − β + r_{k−1})), restarting where `starts`."""
    n = momentum.shape[0]
    r = np.zeros((n, N_JOINTS))
    integral = np.zeros(N_JOINTS)
    p0 = momentum[0].copy()
    for k in range(1, n):
        if starts[k]:
            p0[:] = momentum[k]
            integral[:] = 0.0
            continue
        for i in range(N_JOINTS):
            integral[i] += dt_s * ((tau_m[k, i] - beta[k, i]) + r[k - 1, i])
            r[k, i] = k0[i] * (momentum[k, i] - p0[i] - integral[i])
    return r


def momentum_terms(robot: RobotModel, q: np.ndarray, qdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return p = M(q) q̇ and β = g(q) − Cᵀ(q, q̇) q̇, each [n, 6], with the given (nominal) model."""
    model, data = robot.model, robot.model.createData()
    q = np.ascontiguousarray(q, dtype=np.float64)
    qdot = np.ascontiguousarray(qdot, dtype=np.float64)
    momentum, beta = np.empty_like(q), np.empty_like(q)
    for k in range(len(q)):
        qk, vk = q[k], qdot[k]
        _momentum_and_beta(
            k,
            pin.crba(model, data, qk),
            pin.computeCoriolisMatrix(model, data, qk, vk),
            pin.computeGeneralizedGravity(model, data, qk),
            qdot,
            momentum,
            beta,
        )
    return momentum, beta


def batch_momentum_observer(
    robot: RobotModel,
    q: np.ndarray,
    qdot: np.ndarray,
    tau_m: np.ndarray,
    dt_s: float,
    gain: float | np.ndarray | tuple[float, ...] = DEFAULT_GAIN,
    segment_start: np.ndarray | None = None,
) -> np.ndarray:
    """Return τ_MOB [n, 6] (Nm) of measured q (rad), q̇ (rad/s), τ_m (Nm); restart where segment_start."""
    n = len(q)
    starts = (
        np.zeros(n, dtype=np.bool_) if segment_start is None else np.asarray(segment_start, dtype=np.bool_)
    )
    momentum, beta = momentum_terms(robot, q, qdot)
    return observer_recursion(
        momentum,
        beta,
        np.ascontiguousarray(tau_m, dtype=np.float64),
        starts,
        float(dt_s),
        observer_gain(gain),
    )
