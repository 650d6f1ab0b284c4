"""The runner: units differ, tracking errors in the paper's range, collision sessions look right."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from pipelines.dynamics.robot import Tool
from pipelines.sim import Session, SimConfigError, simulate, twin_config
from pipelines.sim.controller import make_controller
from pipelines.sim.runner import nominal_model, robot_urdf
from pipelines.sim.statistics import friction_fit_residual


def _tracking(rec) -> tuple[np.ndarray, np.ndarray]:
    return (np.abs(rec.q_d - rec.q).mean(0) * 1e3, np.abs(rec.dq_d - rec.dq).mean(0) * 1e3)


def test_two_serials_are_two_different_units(simulated) -> None:
    a = simulated("ur5", "UNIT-A", "free_motion", 2.0, 10.0)
    b = simulated("ur5", "UNIT-B", "free_motion", 2.0, 10.0)
    assert not np.allclose(a.tau_mob, b.tau_mob, atol=0.5)
    assert a.header.extra["twin_config_sha256"] == b.header.extra["twin_config_sha256"]


@pytest.mark.parametrize("tool_kg", [0.0, 2.0, 3.3, 5.0])
def test_tracking_errors_in_range_over_20_s(simulated, tool_kg: float) -> None:
    position, velocity = _tracking(simulated("ur5", "TRK-1", "free_motion", tool_kg, 20.0))
    print(f"\n{tool_kg} kg: |q_d − q| {np.round(position, 2)} mrad, |q̇_d − q̇| {np.round(velocity, 2)} mrad/s")
    assert np.all((position > 0.8) & (position < 5.0))
    assert np.all((velocity > 1.0) & (velocity < 7.0))


@pytest.mark.slow
@pytest.mark.parametrize("tool_kg", [0.0, 2.0, 3.3, 5.0])
def test_tracking_errors_in_range_over_3_min(tool_kg: float) -> None:
    rec = simulate(twin_config("ur5"), Session("TRK-2", 1, "free_motion", tool_kg, 180.0))
    position, velocity = _tracking(rec)
    print(f"\n{tool_kg} kg: |q_d − q| {np.round(position, 2)} mrad, |q̇_d − q̇| {np.round(velocity, 2)} mrad/s")
    assert np.all((position > 1.0) & (position < 4.5))
    assert np.all((velocity > 1.5) & (velocity < 6.0))


@pytest.fixture(scope="module")
def collision_minute(simulated):
    return simulated("ur5", "COLL-1", "collision_session", 2.0, 60.0)


def test_collision_session_events_and_links(ur5, collision_minute) -> None:
    rec = collision_minute
    onsets = np.flatnonzero(np.diff(rec.collision.astype(np.int8)) == 1)
    assert 8 <= len(onsets) <= 16  # about 12 a minute
    assert rec.header.extra["collision_events"] == len(onsets)
    link = rec.truth["truth_contact_link"]
    assert set(np.unique(link[rec.collision])) <= {2.0, 3.0, 4.0, 5.0, 6.0}
    ext = np.column_stack([rec.truth[f"truth_tau_ext_{j}"] for j in range(6)])
    assert np.all(ext[link < 0] == 0.0) and np.abs(ext[rec.collision]).max() > 10.0


def test_collisions_show_in_the_residual_on_the_big_joints(collision_minute) -> None:
    rec = collision_minute
    error = np.abs(friction_fit_residual(rec))
    p95_hit = np.percentile(error[rec.collision], 95, axis=0)
    p95_free = np.percentile(error[~rec.collision], 95, axis=0)
    print(
        f"\np95 |τ_MOB − friction fit| collisions {np.round(p95_hit, 1)} vs free {np.round(p95_free, 1)} Nm"
    )
    assert np.all(p95_hit[:3] > 3.0 * p95_free[:3])
    assert np.all(p95_hit[:3] > 10.0)


def test_motor_torque_stays_within_the_limits(ur5, collision_minute) -> None:
    limits = make_controller(ur5, nominal_model(ur5, Tool(2.0))).torque_limits
    assert np.all(np.abs(collision_minute.tau_m) <= limits * 1.01 + 0.5)


def test_m0609_limits_override_the_urdf() -> None:
    config = twin_config("m0609")
    urdf_limits = np.full(6, 30.0)  # what m0609.urdf declares
    nominal = nominal_model(twin_config("ur5"), Tool(0.0))
    nominal.model.effortLimit = urdf_limits
    np.testing.assert_array_equal(
        make_controller(config, nominal).torque_limits, config.robot.torque_limits_nm
    )
    np.testing.assert_array_equal(make_controller(twin_config("ur5"), nominal).torque_limits, urdf_limits)


def test_parts_of_a_session_share_its_start_warmth(ur5) -> None:
    first = simulate(ur5, Session("PART-1", 2, "free_motion", 0.0, 1.0, session="train", part=0))
    second = simulate(
        ur5, Session("PART-1", 2, "free_motion", 0.0, 1.0, session="train", part=1, time_offset_s=600.0)
    )
    other = simulate(ur5, Session("PART-1", 2, "free_motion", 0.0, 1.0, session="test"))
    assert first.header.extra["start_warmth"] == second.header.extra["start_warmth"]
    assert other.header.extra["start_warmth"] != first.header.extra["start_warmth"]
    assert second.header.extra["time_offset_s"] == 600.0 and second.header.extra["part"] == 1
    assert not np.array_equal(first.q_d, second.q_d)


def test_progress_is_reported(ur5) -> None:
    seen: list[tuple[str, float]] = []
    simulate(ur5, Session("PROG-1", 2, "free_motion", 0.0, 45.0), progress=lambda p, f: seen.append((p, f)))
    physics = [f for p, f in seen if p == "physics"]
    assert physics == sorted(physics) and len(physics) >= 3 and seen[-1] == ("observer", 1.0)


@pytest.mark.parametrize(
    ("session", "message"),
    [
        (Session("S", 1, "free_motion", 0.0, 0.0), "duration must be > 0"),
        (Session("S", 1, "free_motion", -1.0, 1.0), "tool mass >= 0"),
        (Session("S", 1, "fly", 0.0, 1.0), "unknown scenario 'fly'"),
    ],
)
def test_bad_sessions_are_refused_clearly(ur5, session: Session, message: str) -> None:
    with pytest.raises(SimConfigError, match=message):
        simulate(ur5, session)


def test_missing_urdf_is_a_clear_error() -> None:
    with pytest.raises(SimConfigError, match="pass a URDF path"):
        simulate(twin_config("m0609", "/no/such/arm.urdf"), Session("S", 1, "free_motion", 0.0, 1.0))


@pytest.mark.real_data
def test_m0609_preset_runs_on_the_shared_urdf(m0609_sample) -> None:
    config = twin_config("m0609")
    assert robot_urdf(config).resolve() == (m0609_sample / "m0609.urdf").resolve()
    rec = simulate(config, Session("M0609-T", 1, "collision_session", 3.3, 6.0))
    assert rec.header.robot_model == "m0609"
    assert rec.header.urdf_sha256 == hashlib.sha256((m0609_sample / "m0609.urdf").read_bytes()).hexdigest()
    assert np.abs(rec.tau_m).max() > 30.0  # the 30 Nm URDF effort limit is overridden (346/163/50 Nm)
    position, _ = _tracking(rec)
    assert np.all(position < 5.0)
