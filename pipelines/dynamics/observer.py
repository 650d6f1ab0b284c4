"""The generalized momentum observer (De Luca; DESIGN.md §3.1) with the controller's nominal model.

    r(t) = K0 · ( p(t) − p(0) − ∫0..t ( τ_m + Cᵀ(q,q̇) q̇ − g(q) + r ) ds ),   p = M(q) q̇

Each r_i is a first-order low-pass (cut-off k0_i rad/s) of the disturbance τ_ext + τ_f that the
nominal model does not explain. Discretized with the explicit rule used on real controllers: the
integral is advanced with the previous residual, so one update costs one crba, one Coriolis and one
gravity evaluation; the products and the recursion of one streaming update run as one compiled
step, so a 1 kHz loop pays for the three pinocchio calls and little else.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pipelines.dynamics.friction import compiled
from pipelines.dynamics.robot import N_JOINTS, RobotModel

#: Default observer gain per joint, 1/s (the real M0609 figures in DESIGN.md §4 use 20 /s at 100 Hz).
DEFAULT_GAIN = 20.0


def observer_gain(gain: float | np.ndarray | tuple[float, ...] = DEFAULT_GAIN) -> np.ndarray:
    """Return K0 as a length-6 array of positive gains in 1/s from a scalar or per-joint values."""
    k0 = np.broadcast_to(np.asarray(gain, dtype=float), (N_JOINTS,)).copy()
    if np.any(~np.isfinite(k0)) or np.any(k0 <= 0):
        raise ValueError(f"observer gain must be positive and finite, got {k0.tolist()}")
    return k0


class MomentumObserver:
    """Streaming momentum observer for a fixed-rate loop: `update(q, qdot, tau_m) -> tau_mob`."""

    def __init__(self, robot: RobotModel, dt_s: float, gain: float | np.ndarray = DEFAULT_GAIN) -> None:
        self.model = robot.model
        self.data = robot.model.createData()
        self.dt_s = float(dt_s)
        self.k0 = observer_gain(gain)
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next update starts a new segment (r = 0 there)."""
        self._p0: np.ndarray | None = None
        self._integral = np.zeros(N_JOINTS)
        self._r = np.zeros(N_JOINTS)

    def momentum_and_beta(self, q: np.ndarray, qdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return p = M(q) q̇ and β = g(q) − Cᵀ(q,q̇) q̇ with the nominal model."""
        upper = pin.crba(self.model, self.data, q)
        mass = np.triu(upper) + np.triu(upper, 1).T
        coriolis = pin.computeCoriolisMatrix(self.model, self.data, q, qdot)
        gravity = pin.computeGeneralizedGravity(self.model, self.data, q)
        return mass @ qdot, gravity - coriolis.T @ qdot

    def update(self, q: np.ndarray, qdot: np.ndarray, tau_m: np.ndarray) -> np.ndarray:
        """Advance one sample with measured q (rad), q̇ (rad/s), motor torque (Nm); return τ_MOB (Nm)."""
        q = np.asarray(q, dtype=np.float64)
        qdot = np.asarray(qdot, dtype=np.float64)
        upper = pin.crba(self.model, self.data, q)
        coriolis = pin.computeCoriolisMatrix(self.model, self.data, q, qdot)
        gravity = pin.computeGeneralizedGravity(self.model, self.data, q)
        started = self._p0 is not None
        if not started:
            self._p0 = np.zeros(N_JOINTS)
        _observer_step(upper, coriolis, gravity, qdot, np.asarray(tau_m, dtype=np.float64), self.dt_s, self.k0,
                       self._p0, self._integral, self._r, started)
        return self._r.copy()


@compiled
def _observer_step(upper: np.ndarray, coriolis: np.ndarray, gravity: np.ndarray, qdot: np.ndarray,
                   tau_m: np.ndarray, dt_s: float, k0: np.ndarray, p0: np.ndarray, integral: np.ndarray,
                   r: np.ndarray, started: bool) -> None:
    """One observer update in place: p = M q̇ (M from crba's upper triangle), β = g − Cᵀ q̇, then r.

    Before the first sample of a segment (`started` false) it only records p0; r stays 0.
    """
    for i in range(N_JOINTS):
        p = 0.0
        c = 0.0
        for j in range(N_JOINTS):
            m_ij = upper[i, j] if i <= j else upper[j, i]
            p += m_ij * qdot[j]
            c += coriolis[j, i] * qdot[j]
        if not started:
            p0[i] = p
            continue
        integral[i] += dt_s * ((tau_m[i] - (gravity[i] - c)) + r[i])
        r[i] = k0[i] * (p - p0[i] - integral[i])


def momentum_observer(robot: RobotModel, q: np.ndarray, qdot: np.ndarray, tau_m: np.ndarray, dt_s: float,
                      gain: float | np.ndarray = DEFAULT_GAIN,
                      segment_start: np.ndarray | None = None) -> np.ndarray:
    """Run the observer over a whole recording ([n, 6] arrays); restart where `segment_start` is true.

    Returns τ_MOB [n, 6] in Nm. The dynamics terms are evaluated per sample with pinocchio; the
    recursion itself is a cheap loop over preallocated arrays.
    """
    n = len(q)
    starts = np.zeros(n, dtype=bool) if segment_start is None else np.asarray(segment_start, dtype=bool)
    observer = MomentumObserver(robot, dt_s, gain)
    momentum, beta = np.empty((n, N_JOINTS)), np.empty((n, N_JOINTS))
    for k in range(n):
        momentum[k], beta[k] = observer.momentum_and_beta(q[k], qdot[k])
    return _observer_recursion(momentum, beta, np.asarray(tau_m, dtype=float), starts, dt_s, observer.k0)


def _observer_recursion(momentum: np.ndarray, beta: np.ndarray, tau_m: np.ndarray, starts: np.ndarray,
                        dt_s: float, k0: np.ndarray) -> np.ndarray:
    r = np.zeros_like(momentum)
    drive = tau_m - beta
    p0 = momentum[0]
    integral = np.zeros(N_JOINTS)
    for k in range(1, len(momentum)):
        if starts[k]:
            p0, integral = momentum[k], np.zeros(N_JOINTS)
            continue
        integral += dt_s * (drive[k] + r[k - 1])
        r[k] = k0 * (momentum[k] - p0 - integral)
    return r
