"""The arm's physics: a unit's *true* pinocchio model and its 1 kHz semi-implicit integration step.

The true model is the URDF with the unit's link masses (±3 %), centre-of-mass offsets (mm) and
rotor inertia, carrying the tool. Joint friction is stiff near zero velocity (tanh(q̇/ε) with ε of
a few mrad/s), so an explicit step would be unstable: the step adds dt · ∂f/∂q̇ to the armature, so
that ABA solves (M + dt·B) q̈ = τ − f(q̇_k) − nle, i.e. friction evaluated at the end of the step to
first order (backward Euler in the friction term only), then q̇ and q advance by symplectic Euler.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from pipelines.dynamics.friction import compiled, friction_kernel
from pipelines.dynamics.robot import RobotModel, Tool, flange_placement, load_robot
from pipelines.sim.unit import UnitParameters

N_JOINTS = 6

#: Rows of the step state buffer `st` [_STATE_ROWS, 6].
ROW_Q, ROW_V, ROW_TAU, ROW_ARMATURE, ROW_Q_PREV, ROW_V_MEAS = range(6)
STATE_ROWS = 6


def true_model(urdf: str | Path, unit: UnitParameters, tool: Tool) -> RobotModel:
    """Return the unit's true model: perturbed link inertias, true rotor inertia, the tool attached."""
    robot = load_robot(urdf, rotor_inertia=unit.rotor_inertia_kgm2, tool=Tool(0.0))
    model = robot.model
    for j in range(1, model.njoints):
        inertia = model.inertias[j]
        scale = float(unit.link_mass_scale[j - 1])
        lever = np.asarray(inertia.lever) + unit.com_offset_m[j - 1]
        model.inertias[j] = pin.Inertia(inertia.mass * scale, lever, np.asarray(inertia.inertia) * scale)
    if tool.mass_kg > 0:
        last = model.njoints - 1
        model.inertias[last] = model.inertias[last] + flange_placement(model).act(tool.inertia())
    return RobotModel(model, robot.urdf_path, robot.urdf_sha256, tool)


@compiled
def integrate(st: np.ndarray, qddot: np.ndarray, dt: float) -> None:
    """Advance the true state one step with symplectic Euler: q̇ += dt q̈, then q += dt q̇."""
    for j in range(N_JOINTS):
        st[ROW_V, j] += dt * qddot[j]
        st[ROW_Q, j] += dt * st[ROW_V, j]


@compiled
def joint_torque_and_armature(
    st: np.ndarray, j: int, tau_motor: float, friction: np.ndarray, rotor: float, warmth: float, dt: float
) -> float:
    """Set joint j's net torque (motor − friction) and step armature (rotor + dt·∂f/∂q̇); return τ_f."""
    f, slope = friction_kernel(friction, j, st[ROW_V, j], st[ROW_Q, j], tau_motor, warmth)
    st[ROW_TAU, j] = tau_motor - f
    st[ROW_ARMATURE, j] = rotor + dt * max(slope, 0.0)
    return -f


class Physics:
    """The true arm of one unit with a tool: state (q, q̇) and the forward-dynamics step."""

    def __init__(self, urdf: str | Path, unit: UnitParameters, tool: Tool) -> None:
        self.robot = true_model(urdf, unit, tool)
        self.model = self.robot.model
        self.data = self.model.createData()
        self.unit = unit
        self.friction = unit.friction.as_matrix()
        self.rotor_inertia = np.asarray(unit.rotor_inertia_kgm2, dtype=np.float64).copy()
        self.state = np.zeros((STATE_ROWS, N_JOINTS))
        self.state[ROW_ARMATURE] = self.rotor_inertia

    def reset(self, q0: np.ndarray) -> None:
        """Put the arm at rest at q0 (rad)."""
        self.state[:] = 0.0
        self.state[ROW_Q] = q0
        self.state[ROW_ARMATURE] = self.rotor_inertia

    def forward_dynamics(self) -> np.ndarray:
        """Return q̈ from ABA with the step's net torque and armature (state rows TAU, ARMATURE)."""
        self.model.armature = self.state[ROW_ARMATURE]
        return pin.aba(self.model, self.data, self.state[ROW_Q], self.state[ROW_V], self.state[ROW_TAU])

    def external_torque(self, joint_id: int, wrench_local: np.ndarray) -> np.ndarray:
        """Return τ_ext = Jᵀ w (Nm) of a wrench [f; p×f] in the local frame of pinocchio joint `joint_id`."""
        jacobian = pin.computeJointJacobian(self.model, self.data, self.state[ROW_Q], joint_id)
        return jacobian.T @ wrench_local
