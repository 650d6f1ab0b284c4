"""Collision events: rate, durations, links, directions, labels and the Jᵀ F joint torque."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from pipelines.dynamics.robot import Tool
from pipelines.sim.collisions import (
    contact_schedule,
    force_profile,
    link_segments,
    probe_events,
    random_collision_events,
)
from pipelines.sim.runner import nominal_model
from pipelines.sim.scenarios import PlannedPose
from pipelines.sim.trajectory import Trajectory

DT = 1e-3


@pytest.fixture(scope="module")
def arm(ur5):
    return nominal_model(ur5, Tool(2.0, ur5.robot.tool_com_m))


@pytest.fixture(scope="module")
def pose(arm):
    """The arm held still at a bent pose (links neither stretched nor folded) for the half hour."""
    q = np.tile([0.3, -1.2, 1.4, -0.8, 1.2, 0.0], (1, 1))
    return PlannedPose(arm.model, Trajectory(q, np.zeros_like(q), np.zeros_like(q), np.zeros(1, bool)), DT)


@pytest.fixture(scope="module")
def half_hour(ur5, arm, pose):
    events = random_collision_events(
        np.random.default_rng(11), 1800.0, link_segments(arm.model, arm.tool), ur5.collisions, pose
    )
    return events, contact_schedule(events, 1_800_000, DT, ur5.collisions.switch_threshold_n)


def _label_runs(label: np.ndarray) -> np.ndarray:
    edges = np.diff(np.concatenate([[0], label.astype(np.int8), [0]]))
    return (np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)) * DT


def test_about_sixty_events_per_five_minutes_spanning_10_ms_to_2_s(half_hour) -> None:
    events, schedule = half_hour
    runs = _label_runs(schedule.label)
    assert len(runs) == len(events)
    assert len(events) / 30.0 == pytest.approx(12.0, rel=0.1)
    assert runs.min() <= 0.012 and runs.max() >= 1.8
    assert 0.2 < np.mean([e.kind == "impact" for e in events]) < 0.4
    print(f"\n{len(events) / 6:.1f} events per 5 min, label runs {runs.min():.3f}–{runs.max():.2f} s")


def test_label_share_gives_about_five_percent_in_the_paper_training_mix(half_hour) -> None:
    _, schedule = half_hour
    in_collision_sessions = schedule.label.mean()
    training_mix = in_collision_sessions * 70 / (120 + 70)  # Table I: 120 min free + 70 min collisions
    assert 0.03 < training_mix < 0.07
    share = f"{100 * in_collision_sessions:.1f} % of collision sessions, "
    share += f"{100 * training_mix:.1f} % of a mix"
    print(f"\nlabels: {share}")


def test_never_the_first_link_and_every_other_link(half_hour) -> None:
    events, _ = half_hour
    assert {e.joint_id for e in events} == {2, 3, 4, 5, 6}


def test_forces_push_into_the_link(arm, half_hour) -> None:
    events, _ = half_hour
    segments = {s.joint_id: s for s in link_segments(arm.model, arm.tool)}
    for e in events:
        axis = segments[e.joint_id].end / np.linalg.norm(segments[e.joint_id].end)
        radial = e.point_m - np.dot(e.point_m, axis) * axis
        assert np.dot(e.direction, radial) < 0
        assert np.linalg.norm(e.direction) == pytest.approx(1.0)


def test_every_contact_moves_a_joint_by_the_minimum_lever(ur5, pose, half_hour) -> None:
    events, _ = half_hour
    levers = [np.max(np.abs(pose.joint_torque(e.joint_id, e.onset_s, e.unit_wrench()))) for e in events]
    assert min(levers) >= ur5.collisions.min_lever_m


def test_without_the_lever_rule_some_contacts_move_no_joint(ur5, arm, pose) -> None:
    loose = ur5.collisions.model_copy(update={"min_lever_m": 0.0})
    events = random_collision_events(np.random.default_rng(11), 1800.0, link_segments(arm.model, arm.tool), loose,
                                     pose)
    levers = [np.max(np.abs(pose.joint_torque(e.joint_id, e.onset_s, e.unit_wrench()))) for e in events]
    assert min(levers) < ur5.collisions.min_lever_m


def test_switch_label_is_the_force_above_threshold(ur5, half_hour) -> None:
    _, schedule = half_hour
    np.testing.assert_array_equal(schedule.label, schedule.force_n > ur5.collisions.switch_threshold_n)
    assert np.all(schedule.force_n[schedule.event_index < 0] == 0.0)
    assert schedule.force_n.max() <= ur5.collisions.impact_force_n[1] * 1.15


def test_profiles_start_and_end_at_zero(half_hour) -> None:
    events, _ = half_hour
    for e in events[:50]:
        ends = force_profile(e, np.array([0.0, e.duration_s]))
        assert np.all(np.abs(ends) < 1e-9 * e.peak_force_n)
        assert force_profile(e, np.linspace(0, e.duration_s, 101)).max() > 0.8 * e.peak_force_n


def test_joint_torque_of_a_link_force_is_jacobian_transpose_in_the_link_frame(arm, half_hour) -> None:
    events, _ = half_hour
    model, data = arm.model, arm.model.createData()
    rng = np.random.default_rng(0)
    for e in events[:20]:
        q, v, tau = rng.uniform(-2, 2, 6), rng.normal(0, 0.5, 6), rng.normal(0, 5, 6)
        wrench = 80.0 * e.unit_wrench()
        jacobian = pin.computeJointJacobian(model, data, q, e.joint_id)
        fext = pin.StdVec_Force()
        for j in range(model.njoints):
            fext.append(pin.Force(wrench) if j == e.joint_id else pin.Force.Zero())
        expected = pin.aba(model, data, q, v, tau, fext).copy()
        np.testing.assert_allclose(pin.aba(model, data, q, v, tau + jacobian.T @ wrench), expected, atol=1e-9)


def test_station_probe_hits_the_forearm_periodically(ur5, arm) -> None:
    events = probe_events(np.random.default_rng(2), 30.0, link_segments(arm.model, arm.tool), ur5.collisions)
    assert [e.joint_id for e in events] == [3] * len(events)
    np.testing.assert_allclose(np.diff([e.onset_s for e in events]), ur5.collisions.probe_period_s)
    assert {e.peak_force_n for e in events} == {ur5.collisions.probe_force_n}
