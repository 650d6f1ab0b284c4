"""The unit's position controller: encoder sensing, PD plus nominal-model feed-forward, torque limits.

Per joint at 1 kHz: the encoder reads q quantized to its resolution; q̇ is the first-order filtered
difference of successive readings (as a drive computes it); the command is

    τ_cmd = τ_ff(q_d, q̇_d, q̈_d) + Kp (q_d − q_enc) + Kd (q̇_d − q̇_filt),   clipped to ±τ_max

with τ_ff from RNEA on the *nominal* model (URDF + declared tool + rotor inertia). The drive turns
τ_cmd into a current i = τ_cmd / (k_t G)_nominal; what the motor really applies is (k_t G)_true · i.

With `controller.reference_lag_s` = δ > 0 the drive tracks the reference δ late: q_d, q̇_d, q̈_d in
the law above are the logged reference at t − δ (linear interpolation between samples; the first
sample before the start), while the recording keeps the reference at t. The real M0609 logs show
exactly this: in free motion q_d − q is 5.4–5.7 ms × q̇_d to within 0.1–0.3 mrad (p95).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pipelines.dynamics.friction import compiled
from pipelines.dynamics.robot import RobotModel
from pipelines.sim.config import TwinConfig
from pipelines.sim.physics import ROW_Q, ROW_Q_PREV, ROW_V_MEAS

N_JOINTS = 6
#: Rows of the controller parameter matrix.
ROW_KP, ROW_KD, ROW_LIMIT, ROW_RESOLUTION = range(4)
CONTROLLER_ROWS = 4


@dataclass(frozen=True)
class Controller:
    """PD gains (Nm/rad, Nm·s/rad), torque limits (Nm), encoder resolution (rad), velocity filter."""

    kp: np.ndarray
    kd: np.ndarray
    torque_limits: np.ndarray
    encoder_resolution: np.ndarray
    velocity_alpha: float
    dt_s: float

    def as_matrix(self) -> np.ndarray:
        """Pack the per-joint parameters into a [4, 6] float64 array for the step kernel."""
        return np.ascontiguousarray(np.stack([self.kp, self.kd, self.torque_limits, self.encoder_resolution]))


def make_controller(config: TwinConfig, nominal: RobotModel) -> Controller:
    """Build the controller from the config; torque limits from the URDF unless the config overrides them."""
    limits = np.asarray(config.robot.torque_limits_nm or nominal.torque_limits, dtype=np.float64)
    if np.any(limits <= 0):
        raise ValueError(
            f"torque limits must be positive, got {limits.tolist()} (set robot.torque_limits_nm)"
        )
    dt = 1.0 / config.controller.rate_hz
    resolution = 2.0 * np.pi / config.sensors.encoder_counts_per_rev
    return Controller(
        kp=np.asarray(config.controller.kp_nm_rad, dtype=np.float64),
        kd=np.asarray(config.controller.kd_nms_rad, dtype=np.float64),
        torque_limits=limits,
        encoder_resolution=np.full(N_JOINTS, resolution),
        velocity_alpha=float(np.exp(-2.0 * np.pi * config.controller.velocity_cutoff_hz * dt)),
        dt_s=dt,
    )


def lagged_reference(signal: np.ndarray, lag_s: float, dt_s: float) -> np.ndarray:
    """Return signal [n, ...] delayed by lag_s: row k is the signal at (k − lag_s / dt_s), interpolated."""
    if lag_s <= 0:
        return signal
    shift = lag_s / dt_s
    whole, frac = int(np.floor(shift)), shift - np.floor(shift)
    n = len(signal)
    index = np.clip(np.arange(n) - whole, 0, n - 1)
    earlier = np.clip(index - 1, 0, n - 1)
    out = (1.0 - frac) * signal[index] + frac * signal[earlier]
    return np.asarray(out, dtype=np.float64)


def feedforward_torque(
    nominal: RobotModel, q_d: np.ndarray, dq_d: np.ndarray, ddq_d: np.ndarray
) -> np.ndarray:
    """Return τ_ff [n, 6] (Nm) = RNEA of the nominal model along the reference trajectory."""
    model, data = nominal.model, nominal.model.createData()
    out = np.empty_like(q_d, dtype=np.float64)
    for k in range(len(q_d)):
        out[k] = pin.rnea(model, data, q_d[k], dq_d[k], ddq_d[k])
    return out


@compiled
def pd_command(
    st: np.ndarray,
    j: int,
    first: bool,
    tau_ff: float,
    q_d: float,
    dq_d: float,
    ctl: np.ndarray,
    dt: float,
    alpha: float,
) -> tuple[float, float, float]:
    """Sense joint j (encoder, filtered difference) and return (τ_cmd clipped, q_enc, q̇_filt)."""
    res = ctl[ROW_RESOLUTION, j]
    q_enc = np.floor(st[ROW_Q, j] / res + 0.5) * res
    if first:
        st[ROW_Q_PREV, j] = q_enc
        st[ROW_V_MEAS, j] = 0.0
    v_filt = alpha * st[ROW_V_MEAS, j] + (1.0 - alpha) * (q_enc - st[ROW_Q_PREV, j]) / dt
    st[ROW_Q_PREV, j] = q_enc
    st[ROW_V_MEAS, j] = v_filt
    tau = tau_ff + ctl[ROW_KP, j] * (q_d - q_enc) + ctl[ROW_KD, j] * (dq_d - v_filt)
    limit = ctl[ROW_LIMIT, j]
    return min(max(tau, -limit), limit), q_enc, v_filt
