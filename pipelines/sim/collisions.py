"""Collisions (DESIGN.md §4): a force at a random point of a random link except the first.

Each event pushes *into* the link (the inward surface normal tilted within a cone) at a point on a
cylinder of radius r around the segment from the link's joint to the next joint. Short hard
impacts (10–50 ms, half-sine) and pushes (up to 2 s, raised-cosine rise and fall of tens of ms, a slow wobble) of
strong and weak peak force happen whenever the schedule says, whether the arm moves or stands.
The force is fixed in the link frame, so the joint torque is τ_ext = J_localᵀ [F; p × F]. The label
is the collision tool's switch: closed while |F| exceeds a few newtons.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pinocchio as pin

from pipelines.dynamics.robot import Tool, flange_placement
from pipelines.sim.config import CollisionSection

_MIN_LINK_M = 0.05
_GEOMETRY_TRIES = 20


class Pose(Protocol):
    """The planned arm pose over time, as the event draw needs it (pipelines.sim.scenarios.PlannedPose)."""

    def rotation(self, joint_id: int, t_s: float) -> np.ndarray:
        """Return the world←link rotation of a link at time t_s."""

    def joint_torque(self, joint_id: int, t_s: float, wrench_local: np.ndarray) -> np.ndarray:
        """Return the joint torques of a wrench given in a link's frame at time t_s."""


@dataclass(frozen=True)
class LinkSegment:
    """Where a link can be touched: pinocchio joint id and a segment in that joint's frame (m)."""

    joint_id: int
    start: np.ndarray
    end: np.ndarray

    @property
    def length(self) -> float:
        """Segment length in m."""
        return float(np.linalg.norm(self.end - self.start))


@dataclass(frozen=True)
class CollisionEvent:
    """One contact: onset, duration (s), link, point and unit direction (link frame), peak force (N)."""

    onset_s: float
    duration_s: float
    joint_id: int
    point_m: np.ndarray
    direction: np.ndarray
    peak_force_n: float
    kind: str
    wobble_hz: float = 0.0
    wobble_phase: float = 0.0
    rise_s: float = 0.15

    def unit_wrench(self) -> np.ndarray:
        """Return the wrench [f; p × f] of a 1 N force, in the link's local frame."""
        return np.concatenate([self.direction, np.cross(self.point_m, self.direction)])


@dataclass(frozen=True)
class ContactSchedule:
    """Per-sample contacts: event index [n] (−1 = none), force magnitude [n] (N), switch label [n]."""

    event_index: np.ndarray
    force_n: np.ndarray
    label: np.ndarray
    events: tuple[CollisionEvent, ...]

    def unit_wrenches(self) -> np.ndarray:
        """Return the [E, 6] unit wrenches of the events."""
        return np.array([e.unit_wrench() for e in self.events]).reshape(len(self.events), 6)


def link_segments(model: pin.Model, tool: Tool) -> list[LinkSegment]:
    """Return the touchable segments of links 2..6 (pinocchio joints 2..6); the last includes the tool."""
    segments = []
    last = model.njoints - 1
    for j in range(2, model.njoints):
        if j < last:
            end = np.asarray(model.jointPlacements[j + 1].translation, dtype=float)
        else:
            end = np.asarray(flange_placement(model).act(np.asarray(tool.com_m, dtype=float)), dtype=float)
        com_end = 2.0 * np.asarray(model.inertias[j].lever, dtype=float)
        if np.linalg.norm(end) < _MIN_LINK_M:
            end = com_end if np.linalg.norm(com_end) >= _MIN_LINK_M else np.array([0.0, 0.0, _MIN_LINK_M])
        segments.append(LinkSegment(j, np.zeros(3), end))
    return segments


def _perpendicular_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    axis = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(axis, e1)


def contact_geometry(
    rng: np.random.Generator,
    segment: LinkSegment,
    radius_m: float,
    cone_deg: float,
    push_from: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Return a random surface point (m) on the link and a unit force direction pushing into it.

    `push_from` (a direction in the link frame, e.g. the world horizontal seen from the link) picks
    the side of the link that is pushed; None picks a random side.
    """
    axis = segment.end - segment.start
    unit_axis = axis / np.linalg.norm(axis)
    e1, e2 = _perpendicular_basis(axis)
    azimuth = rng.uniform(0.0, 2.0 * np.pi)
    normal = np.cos(azimuth) * e1 + np.sin(azimuth) * e2
    if push_from is not None:
        inward = push_from - np.dot(push_from, unit_axis) * unit_axis
        if np.linalg.norm(inward) > 0.3:
            normal = -inward / np.linalg.norm(inward)
    point = segment.start + rng.uniform(0.1, 0.95) * axis + radius_m * normal
    tangent = np.cross(normal, unit_axis)
    tilt = np.tan(np.radians(rng.uniform(0.0, cone_deg)))
    spin = rng.uniform(0.0, 2.0 * np.pi)
    direction = -normal + tilt * (np.cos(spin) * tangent + np.sin(spin) * unit_axis)
    return point, direction / np.linalg.norm(direction)


def horizontal_push(rng: np.random.Generator, link_rotation: np.ndarray) -> np.ndarray:
    """Return a random world-horizontal push direction expressed in a link frame (rotation world←link)."""
    heading = rng.uniform(0.0, 2.0 * np.pi)
    return link_rotation.T @ np.array([np.cos(heading), np.sin(heading), 0.0])


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(np.exp(rng.uniform(np.log(bounds[0]), np.log(bounds[1]))))


def mean_gap_s(cfg: CollisionSection) -> float:
    """Return the mean pause (s) between the end of one contact and the next onset for the event rate."""
    mean_duration = cfg.impact_fraction * np.mean(cfg.impact_s) + (1 - cfg.impact_fraction) * np.mean(
        cfg.push_s
    )
    return float(max(60.0 / cfg.events_per_minute - mean_duration, 0.2))


def random_collision_events(
    rng: np.random.Generator,
    duration_s: float,
    segments: list[LinkSegment],
    cfg: CollisionSection,
    pose: Pose | None = None,
) -> list[CollisionEvent]:
    """Draw collision events over `duration_s` at about cfg.events_per_minute, never overlapping.

    With the planned `pose`, a share cfg.horizontal_fraction of the contacts come horizontally, as from
    a person standing beside the arm, and a contact whose line of action passes so close to every joint
    axis that it moves no joint (largest joint torque below cfg.min_lever_m Nm per N at the onset pose)
    is drawn again: no joint-torque detector can see it, and real collision tests contain none.
    """
    weights = np.array([cfg.link_weights[s.joint_id - 2] for s in segments], dtype=float)
    weights /= weights.sum()
    gap = mean_gap_s(cfg)
    events: list[CollisionEvent] = []
    t = rng.uniform(0.25, 1.75) * gap
    while True:
        impact = rng.uniform() < cfg.impact_fraction
        duration = rng.uniform(*(cfg.impact_s if impact else cfg.push_s))
        if t + duration >= duration_s:
            return events
        segment, point, direction = _contact(rng, segments, weights, cfg, pose, t)
        force = _log_uniform(rng, cfg.impact_force_n if impact else cfg.push_force_n)
        kind = "impact" if impact else "push"
        wobble = (rng.uniform(0.3, 2.0), rng.uniform(0.0, 2.0 * np.pi))
        rise = rng.uniform(*cfg.push_rise_s)
        events.append(CollisionEvent(t, duration, segment.joint_id, point, direction, force, kind, *wobble, rise))
        t += duration + rng.uniform(0.25, 1.75) * gap


def _contact(
    rng: np.random.Generator,
    segments: list[LinkSegment],
    weights: np.ndarray,
    cfg: CollisionSection,
    pose: Pose | None,
    t_s: float,
) -> tuple[LinkSegment, np.ndarray, np.ndarray]:
    """Return a touched segment, point and direction whose joint torque reaches cfg.min_lever_m per N."""
    for _ in range(_GEOMETRY_TRIES):
        segment = segments[rng.choice(len(segments), p=weights)]
        push_from = None
        if pose is not None and rng.uniform() < cfg.horizontal_fraction:
            push_from = horizontal_push(rng, pose.rotation(segment.joint_id, t_s))
        point, direction = contact_geometry(rng, segment, cfg.link_radius_m, cfg.cone_deg, push_from)
        if pose is None or cfg.min_lever_m <= 0:
            break
        wrench = np.concatenate([direction, np.cross(point, direction)])
        if np.max(np.abs(pose.joint_torque(segment.joint_id, t_s, wrench))) >= cfg.min_lever_m:
            break
    return segment, point, direction


def probe_events(
    rng: np.random.Generator, duration_s: float, segments: list[LinkSegment], cfg: CollisionSection
) -> list[CollisionEvent]:
    """Return the station's instrumented fixture impacts: one per probe period on the forearm link."""
    segment = next((s for s in segments if s.joint_id == 3), segments[0])
    point, direction = contact_geometry(rng, segment, cfg.link_radius_m, 0.0)
    onsets = np.arange(1.0, duration_s - cfg.probe_s, cfg.probe_period_s)
    return [
        CollisionEvent(float(t), cfg.probe_s, segment.joint_id, point, direction, cfg.probe_force_n, "probe")
        for t in onsets
    ]


def force_profile(event: CollisionEvent, t_s: np.ndarray) -> np.ndarray:
    """Return |F| (N) of an event at times t_s (s) since its onset: half-sine impact or ramped push."""
    tau = np.clip(t_s, 0.0, event.duration_s)
    if event.kind != "push":
        return event.peak_force_n * np.sin(np.pi * tau / event.duration_s)
    ramp = min(event.rise_s, event.duration_s / 3.0)
    up = 0.5 * (1.0 - np.cos(np.pi * np.minimum(tau, ramp) / ramp))
    down = 0.5 * (1.0 - np.cos(np.pi * np.minimum(event.duration_s - tau, ramp) / ramp))
    wobble = 1.0 + 0.15 * np.sin(2.0 * np.pi * event.wobble_hz * tau + event.wobble_phase)
    return event.peak_force_n * np.minimum(up, down) * wobble


def contact_schedule(
    events: list[CollisionEvent], n: int, dt_s: float, threshold_n: float
) -> ContactSchedule:
    """Lay events onto n samples: which event acts when, its force (N), the switch label (|F| > threshold)."""
    index = np.full(n, -1, dtype=np.int32)
    force = np.zeros(n)
    for e, event in enumerate(events):
        start = int(np.ceil(event.onset_s / dt_s))
        stop = min(n, int(np.floor((event.onset_s + event.duration_s) / dt_s)) + 1)
        if start >= stop:
            continue
        index[start:stop] = e
        force[start:stop] = force_profile(event, np.arange(start, stop) * dt_s - event.onset_s)
    return ContactSchedule(index, force, force > threshold_n, tuple(events))
