"""The twin's opt-in unmodelled joint torque (TwinConfig.disturbance): slow, random, never measured.

Per joint an Ornstein-Uhlenbeck torque d (Nm) of stationary std σ and correlation time τ, sampled
at the controller period dt: d[k+1] = a·d[k] + σ·sqrt(1 − a²)·ξ[k], a = exp(−dt/τ), d[0] ~ N(0, σ²).
It acts on the joint beside the motor torque; the current sensor does not see it, so the momentum
observer's residual carries it as a real arm's residual carries its model error. Its random stream
is its own (sha256 of 'disturbance', robot, fleet seed, scenario, tool, serial, session, part): the
twin's other draws are the same with and without it.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from pipelines.sim.config import DisturbanceSection

__all__ = ["disturbance_torque"]


def disturbance_torque(section: DisturbanceSection, entropy: int, n: int, dt_s: float) -> np.ndarray:
    """Return the unmodelled torque [n, 6] in Nm of one session part (zeros when the section is off).

    `entropy` seeds its own random stream (the runner passes the part's 'disturbance' entropy).
    """
    if not section.active:
        return np.zeros((n, 6))
    a = float(np.exp(-dt_s / section.correlation_time_s))
    noise = np.random.default_rng(np.random.SeedSequence(entropy)).standard_normal((n, 6))
    noise[0] /= np.sqrt(1.0 - a * a)  # d[0] ~ N(0, 1) before scaling: stationary from the first sample
    unit = lfilter([np.sqrt(1.0 - a * a)], [1.0, -a], noise, axis=0)
    return unit * np.asarray(section.std_nm, dtype=float)
