"""The true arm of a unit and its semi-implicit 1 kHz step."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pipelines.dynamics.robot import Tool
from pipelines.sim import Session, draw_unit, simulate
from pipelines.sim.physics import ROW_ARMATURE, ROW_TAU, Physics
from pipelines.sim.runner import nominal_model, robot_urdf


def test_true_model_carries_the_units_errors_and_the_tool(ur5) -> None:
    unit = draw_unit(ur5, "PHY-1", 4)
    tool = Tool(5.0, ur5.robot.tool_com_m)
    physics, nominal = Physics(robot_urdf(ur5), unit, tool), nominal_model(ur5, tool)
    true_masses = [physics.model.inertias[j].mass for j in range(1, 6)]
    nominal_masses = [nominal.model.inertias[j].mass for j in range(1, 6)]
    np.testing.assert_allclose(np.divide(true_masses, nominal_masses), unit.link_mass_scale[:5])
    assert physics.model.inertias[6].mass > 5.0  # the tool rides on the last link
    np.testing.assert_allclose(physics.model.armature, unit.rotor_inertia_kgm2)
    zero = ur5.with_overrides({"spread": {k: 0.0 for k in ur5.spread.model_dump()}})
    perfect = Physics(robot_urdf(zero), draw_unit(zero, "PHY-1", 4), tool)
    for j in range(1, 7):
        np.testing.assert_allclose(
            perfect.model.inertias[j].matrix(), nominal.model.inertias[j].matrix(), atol=1e-12
        )


def test_forward_dynamics_uses_the_step_armature_and_torque(ur5) -> None:
    physics = Physics(robot_urdf(ur5), draw_unit(ur5, "PHY-2", 4), Tool(0.0))
    physics.reset(np.array([0.1, -1.0, 1.2, -0.5, 0.3, 0.0]))
    physics.state[ROW_TAU] = np.array([5.0, 40.0, 10.0, 1.0, 1.0, 0.5])
    physics.state[ROW_ARMATURE] = physics.rotor_inertia + 3.0  # + dt · ∂f/∂q̇ of a stiff friction
    model = physics.model.copy()
    model.armature = physics.rotor_inertia + 3.0
    expected = pin.aba(
        model, model.createData(), physics.state[0], physics.state[1], physics.state[ROW_TAU]
    ).copy()
    np.testing.assert_allclose(physics.forward_dynamics(), expected, atol=1e-12)
    wrench = np.array([0.0, 30.0, 0.0, 0.0, 0.0, 3.0])
    jacobian = pin.computeJointJacobian(physics.model, physics.data, physics.state[0], 3)
    np.testing.assert_allclose(physics.external_torque(3, wrench), jacobian.T @ wrench)


def test_very_stiff_friction_stays_stable_at_1_khz(ur5) -> None:
    # ε = 0.2 mrad/s: ∂f/∂q̇ near rest ≈ 6·10⁴ Nm·s/rad, tens of times what an explicit step survives.
    # Explicitly the friction chatters at rest (about 0.6–1.5 mrad/s mean |q̇| here); semi-implicitly not.
    stiff = ur5.with_overrides({"friction": {"smoothing_velocity_rad_s": 0.0002}})
    rec = simulate(stiff, Session("STIFF-1", 1, "free_motion", 2.0, 8.0))
    assert np.all(np.isfinite(rec.tau_mob)) and np.abs(rec.q - rec.q_d).mean() < 0.01
    still = (rec.dq_d == 0).all(axis=1)
    assert np.abs(rec.dq[still]).mean(axis=0).max() < 0.5e-3
