"""What happens in a session: a tagged registry of scenarios (dm_control style).

A scenario turns a `ScenarioContext` (config, length, the session's random streams, the arm's link
geometry and limits) into a `ScenarioPlan`: the reference trajectory and the contact schedule. Pick
scenarios by name or by tag: `SCENARIOS.names(tag='collision')`.

    @SCENARIOS.add('free_motion', tags=('free', 'training'))
    def free_motion(ctx): ...
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from pipelines.dynamics.robot import RobotModel
from pipelines.sim.collisions import (
    ContactSchedule,
    LinkSegment,
    contact_schedule,
    probe_events,
    random_collision_events,
)
from pipelines.sim.config import SimConfigError, TwinConfig
from pipelines.sim.trajectory import Trajectory, random_point_to_point


@dataclass(frozen=True)
class ScenarioContext:
    """What a scenario gets: config, n samples at dt_s, random streams, link geometry, limits, nominal arm."""

    config: TwinConfig
    n: int
    dt_s: float
    trajectory_rng: np.random.Generator
    collision_rng: np.random.Generator
    segments: list[LinkSegment]
    velocity_limits: np.ndarray
    nominal: RobotModel


@dataclass(frozen=True)
class ScenarioPlan:
    """What the runner executes: the reference trajectory and the contacts."""

    trajectory: Trajectory
    contacts: ContactSchedule


@dataclass(frozen=True)
class ScenarioSpec:
    """A registered scenario: its name, tags and the function that plans it."""

    name: str
    tags: frozenset[str]
    plan: Callable[[ScenarioContext], ScenarioPlan]


class ScenarioRegistry:
    """Scenarios by name, each with tags ('free', 'collision', 'training', 'test', 'acceptance', …)."""

    def __init__(self) -> None:
        self._specs: dict[str, ScenarioSpec] = {}

    def add(self, name: str, tags: tuple[str, ...] = ()) -> Callable[[Callable], Callable]:
        """Register the decorated planning function under `name` with `tags`."""

        def decorator(
            fn: Callable[[ScenarioContext], ScenarioPlan],
        ) -> Callable[[ScenarioContext], ScenarioPlan]:
            if name in self._specs:
                raise ValueError(f"scenario {name!r} registered twice")
            self._specs[name] = ScenarioSpec(name, frozenset(tags), fn)
            return fn

        return decorator

    def get(self, name: str) -> ScenarioSpec:
        """Return the scenario called `name` or raise SimConfigError listing the known ones."""
        if name not in self._specs:
            raise SimConfigError(f"unknown scenario {name!r}; known: {', '.join(sorted(self._specs))}")
        return self._specs[name]

    def names(self, tag: str | None = None) -> list[str]:
        """Return the scenario names, all or those carrying `tag`, sorted."""
        return sorted(n for n, s in self._specs.items() if tag is None or tag in s.tags)


SCENARIOS = ScenarioRegistry()


def reference_trajectory(ctx: ScenarioContext) -> Trajectory:
    """Return the session's random acceleration–uniform–deceleration trajectory with pauses."""
    robot, traj = ctx.config.robot, ctx.config.trajectory
    return random_point_to_point(
        ctx.trajectory_rng,
        ctx.n,
        ctx.dt_s,
        np.asarray(robot.workspace_low_rad),
        np.asarray(robot.workspace_high_rad),
        ctx.velocity_limits,
        np.asarray(traj.acceleration_rad_s2),
        traj.speed_fraction,
        traj.pause_s,
        traj.initial_hold_s,
    )


@SCENARIOS.add("free_motion", tags=("free", "training", "test", "eol"))
def free_motion(ctx: ScenarioContext) -> ScenarioPlan:
    """Collision-free random motion (the EOL station's hour, the source units' free-motion data)."""
    return ScenarioPlan(reference_trajectory(ctx), contact_schedule([], ctx.n, ctx.dt_s, 1.0))


@dataclass
class PlannedPose:
    """The nominal arm at the reference pose q_d(t): link orientations and joint torques of a link wrench."""

    model: pin.Model
    trajectory: Trajectory
    dt_s: float

    def __post_init__(self) -> None:
        self._data = self.model.createData()

    def _q(self, t_s: float) -> np.ndarray:
        return self.trajectory.q[min(len(self.trajectory) - 1, int(round(t_s / self.dt_s)))]

    def rotation(self, joint_id: int, t_s: float) -> np.ndarray:
        """Return the world←link rotation of `joint_id`'s link at time t_s."""
        pin.forwardKinematics(self.model, self._data, self._q(t_s))
        return np.asarray(self._data.oMi[joint_id].rotation).copy()

    def joint_torque(self, joint_id: int, t_s: float, wrench_local: np.ndarray) -> np.ndarray:
        """Return τ = J_localᵀ w (Nm per unit of w) of a wrench in `joint_id`'s link frame at time t_s."""
        jacobian = pin.computeJointJacobian(self.model, self._data, self._q(t_s), joint_id)
        return np.asarray(jacobian).T @ wrench_local


@SCENARIOS.add("collision_session", tags=("collision", "training", "test"))
def collision_session(ctx: ScenarioContext) -> ScenarioPlan:
    """Random motion with about 12 collisions a minute on links 2..6: impacts and pushes, labelled."""
    cfg = ctx.config.collisions
    trajectory = reference_trajectory(ctx)
    pose = PlannedPose(ctx.nominal.model, trajectory, ctx.dt_s)
    events = random_collision_events(ctx.collision_rng, ctx.n * ctx.dt_s, ctx.segments, cfg, pose)
    return ScenarioPlan(trajectory, contact_schedule(events, ctx.n, ctx.dt_s, cfg.switch_threshold_n))


@SCENARIOS.add("station_probe", tags=("collision", "acceptance", "station"))
def station_probe(ctx: ScenarioContext) -> ScenarioPlan:
    """The EOL station's instrumented fixture: one known impact on the forearm per probe period."""
    cfg = ctx.config.collisions
    events = probe_events(ctx.collision_rng, ctx.n * ctx.dt_s, ctx.segments, cfg)
    return ScenarioPlan(
        reference_trajectory(ctx), contact_schedule(events, ctx.n, ctx.dt_s, cfg.switch_threshold_n)
    )
