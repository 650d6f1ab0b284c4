"""The runner: steps the physics, runs the controller, records the session as a `Recording`.

One call simulates one session of one unit: draw the unit, plan the scenario, precompute what does
not depend on the state (reference, feed-forward, noise), run the 1 kHz loop (compiled step kernel
+ pinocchio ABA, plus Jᵀ F while a contact acts), then measure the motor torque, run the nominal
model's momentum observer and write the recording with source='sim' and the ground truth in
`truth_*` columns. Same arguments, same bytes.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from pipelines.data.recording import Recording, RecordingHeader, write_recording
from pipelines.dynamics.friction import compiled
from pipelines.dynamics.robot import RobotModel, Tool, load_robot, resolve_urdf
from pipelines.sim.collisions import link_segments
from pipelines.sim.config import SimConfigError, TwinConfig
from pipelines.sim.controller import (
    CONTROLLER_ROWS,
    Controller,
    feedforward_torque,
    lagged_reference,
    make_controller,
    pd_command,
)
from pipelines.sim.disturbance import disturbance_torque
from pipelines.sim.mob import batch_momentum_observer
from pipelines.sim.physics import (
    ROW_ARMATURE,
    ROW_Q,
    ROW_TAU,
    ROW_V,
    Physics,
    integrate,
    joint_torque_and_armature,
)
from pipelines.sim.scenarios import SCENARIOS, ScenarioContext, ScenarioPlan
from pipelines.sim.unit import UnitParameters, draw_unit, seed_entropy

N_JOINTS = 6
TWIN_VERSION = 1
_FR0 = CONTROLLER_ROWS  # friction rows start here in the step parameter matrix
_MOTOR0 = _FR0 + 14  # then torque per amp (nominal), k_t ratio, true rotor inertia
_SCALARS = _MOTOR0 + 3  # then dt, velocity alpha, start warmth, time offset, warm-up tau


ProgressCallback = Callable[[str, float], None]
_CHUNK = 20_000


@dataclass(frozen=True)
class Session:
    """What to simulate: unit (serial in fleet), scenario, tool (kg), length (s), session name, part.

    A long session is recorded as parts: part p continues the warm-up clock at `time_offset_s` and
    shares the session's start warmth; everything else is drawn per part. With `program` set, the
    reference trajectory and the contacts come from that name instead of the unit, so that every
    unit runs the same motion program (as an EOL station does); noise and warmth stay the unit's.
    """

    serial: str
    fleet_seed: int
    scenario: str
    tool_kg: float
    duration_s: float
    session: str = "0"
    part: int = 0
    time_offset_s: float = 0.0
    program: str | None = None

    def _key(self, robot: str) -> tuple[object, ...]:
        return (robot.lower(), self.fleet_seed, self.scenario, f"{self.tool_kg:.3f}")

    def seed(self, robot: str) -> np.random.SeedSequence:
        """This part's SeedSequence: sha256 of robot, fleet seed, scenario, tool, serial, session, part."""
        return np.random.SeedSequence(
            seed_entropy("session", *self._key(robot), self.serial, self.session, self.part)
        )

    def plan_seed(self, robot: str) -> np.random.SeedSequence:
        """The SeedSequence of the trajectory and contacts: the program's if set, else this part's."""
        if self.program is None:
            return self.seed(robot)
        return np.random.SeedSequence(seed_entropy("program", *self._key(robot), self.program, self.part))

    def disturbance_entropy(self, robot: str) -> int:
        """Return the entropy of this part's unmodelled-torque stream (TwinConfig.disturbance)."""
        return seed_entropy("disturbance", *self._key(robot), self.serial, self.session, self.part)

    def warmth_seed(self, robot: str) -> np.random.SeedSequence:
        """Return the SeedSequence of the session's start warmth (shared by all its parts)."""
        return np.random.SeedSequence(seed_entropy("warmth", *self._key(robot), self.serial, self.session))


@compiled
def step_kernel(
    k: int, qddot: np.ndarray, st: np.ndarray, inputs: np.ndarray, prm: np.ndarray, out: np.ndarray
) -> None:
    """One 1 kHz step up to the torques: integrate step k−1, sense, command, motor, friction, armature."""
    dt, alpha = prm[_SCALARS, 0], prm[_SCALARS, 1]
    if k > 0:
        integrate(st, qddot, dt)
    t = prm[_SCALARS, 3] + k * dt
    warmth = 1.0 - (1.0 - prm[_SCALARS, 2]) * np.exp(-t / prm[_SCALARS, 4])
    friction = prm[_FR0:_MOTOR0]
    for j in range(N_JOINTS):
        tau_cmd, q_enc, v_filt = pd_command(
            st, j, k == 0, inputs[k, j, 0], inputs[k, j, 1], inputs[k, j, 2], prm, dt, alpha
        )
        current = tau_cmd / prm[_MOTOR0, j] + inputs[k, j, 3]
        tau_motor = prm[_MOTOR0, j] * prm[_MOTOR0 + 1, j] * current + inputs[k, j, 4]
        tau_f = joint_torque_and_armature(st, j, tau_motor, friction, prm[_MOTOR0 + 2, j], warmth, dt)
        out[k, j, 0] = q_enc
        out[k, j, 1] = v_filt
        out[k, j, 2] = current
        out[k, j, 3] = tau_f


def _contact_runs(event_index: np.ndarray) -> list[tuple[int, int, int]]:
    """Split [0, n) into runs of constant event index, at most _CHUNK long: (start, stop, event or −1)."""
    change = np.flatnonzero(np.diff(event_index)) + 1
    bounds = np.union1d(
        np.concatenate([[0], change, [len(event_index)]]), np.arange(0, len(event_index), _CHUNK)
    )
    return [(int(a), int(b), int(event_index[a])) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def run_loop(
    physics: Physics,
    inputs: np.ndarray,
    prm: np.ndarray,
    plan: ScenarioPlan,
    progress: ProgressCallback | None = None,
) -> tuple[np.ndarray, ...]:
    """Run the 1 kHz loop; return (out [n, 6, 4]: q_enc, q̇_filt, current, τ_f) and τ_ext [n, 6]."""
    n = inputs.shape[0]
    out = np.empty((n, N_JOINTS, 4))
    tau_ext = np.zeros((n, N_JOINTS))
    st, model, data = physics.state, physics.model, physics.data
    q, v, tau, armature = st[ROW_Q], st[ROW_V], st[ROW_TAU], st[ROW_ARMATURE]
    qddot = np.zeros(N_JOINTS)
    contacts = plan.contacts
    wrenches = contacts.unit_wrenches()
    for start, stop, e in _contact_runs(contacts.event_index):
        if progress is not None and start % _CHUNK == 0:
            progress("physics", start / n)
        if e < 0:
            for k in range(start, stop):
                step_kernel(k, qddot, st, inputs, prm, out)
                model.armature = armature
                qddot = pin.aba(model, data, q, v, tau)
            continue
        joint_id = contacts.events[e].joint_id
        for k in range(start, stop):
            step_kernel(k, qddot, st, inputs, prm, out)
            jacobian = pin.computeJointJacobian(model, data, q, joint_id)
            tau_ext[k] = jacobian.T @ (contacts.force_n[k] * wrenches[e])
            tau += tau_ext[k]
            model.armature = armature
            qddot = pin.aba(model, data, q, v, tau)
    return out, tau_ext


def step_parameters(
    controller: Controller,
    unit: UnitParameters,
    config: TwinConfig,
    start_warmth: float,
    time_offset_s: float,
) -> np.ndarray:
    """Pack controller, friction, motor and scalar parameters into the step kernel's [22, 6] matrix."""
    prm = np.zeros((_SCALARS + 1, N_JOINTS))
    prm[:CONTROLLER_ROWS] = controller.as_matrix()
    prm[_FR0:_MOTOR0] = unit.friction.as_matrix()
    prm[_MOTOR0] = config.robot.torque_per_amp_nm
    prm[_MOTOR0 + 1] = unit.torque_constant_ratio
    prm[_MOTOR0 + 2] = unit.rotor_inertia_kgm2
    prm[_SCALARS, :5] = (
        controller.dt_s,
        controller.velocity_alpha,
        start_warmth,
        time_offset_s,
        unit.warmup_time_constant_s,
    )
    return prm


def measured_motor_torque(current_a: np.ndarray, config: TwinConfig, rng: np.random.Generator) -> np.ndarray:
    """Return τ_m (Nm) = nominal k_t G × the current sensor's noisy, quantized reading of the current."""
    sensors = config.sensors
    reading = current_a + sensors.current_sensor_noise_a * rng.standard_normal(current_a.shape)
    return np.asarray(config.robot.torque_per_amp_nm) * (
        np.rint(reading / sensors.current_lsb_a) * sensors.current_lsb_a
    )


#: Where a URDF for a preset without a built-in model may be found, relative to the shared folder.
SHARED_URDFS = {"m0609": "datasets/doosan_m0609_sample/m0609.urdf"}


def shared_folder() -> Path:
    """Return the shared folder: $FLEET_SHARED, else <repository>/../shared."""
    configured = os.environ.get("FLEET_SHARED")
    return Path(configured) if configured else Path(__file__).resolve().parents[3] / "shared"


def robot_urdf(config: TwinConfig) -> Path:
    """Return the configured robot's URDF: config.robot.urdf, a built-in model, or the shared one."""
    name = config.robot.urdf
    if name is None and config.robot.name in SHARED_URDFS:
        candidate = shared_folder() / SHARED_URDFS[config.robot.name]
        name = str(candidate) if candidate.is_file() else None
    try:
        return resolve_urdf(name or config.robot.name)
    except ValueError as exc:
        raise SimConfigError(f"robot {config.robot.name!r}: {exc}; pass a URDF path (--urdf)") from exc


def nominal_model(config: TwinConfig, tool: Tool) -> RobotModel:
    """Return the controller's nominal model: URDF + declared tool + nominal rotor inertia."""
    return load_robot(robot_urdf(config), rotor_inertia=config.robot.rotor_inertia_kgm2, tool=tool)


def _plan(
    config: TwinConfig,
    session: Session,
    nominal: RobotModel,
    n: int,
    dt: float,
    streams: list[np.random.SeedSequence],
) -> ScenarioPlan:
    velocity_limits = np.asarray(
        config.robot.velocity_limits_rad_s or nominal.velocity_limits, dtype=np.float64
    )
    ctx = ScenarioContext(
        config,
        n,
        dt,
        np.random.default_rng(streams[0]),
        np.random.default_rng(streams[1]),
        link_segments(nominal.model, nominal.tool),
        velocity_limits,
        nominal,
    )
    return SCENARIOS.get(session.scenario).plan(ctx)


def simulate(config: TwinConfig, session: Session, progress: ProgressCallback | None = None) -> Recording:
    """Simulate one session of one unit and return its recording (1 kHz, source='sim', truth_* columns).

    `progress(phase, fraction)` is called now and then ('physics', 'observer') for progress bars.
    """
    if session.duration_s <= 0 or session.tool_kg < 0:
        raise SimConfigError(
            f"duration must be > 0 s and tool mass >= 0 kg, got {session.duration_s}, {session.tool_kg}"
        )
    SCENARIOS.get(session.scenario)
    tool = Tool(float(session.tool_kg), config.robot.tool_com_m)
    nominal = nominal_model(config, tool)
    unit = draw_unit(config, session.serial, session.fleet_seed)
    physics = Physics(robot_urdf(config), unit, tool)
    controller = make_controller(config, nominal)
    dt = controller.dt_s
    n = max(2, int(round(session.duration_s / dt)))
    streams = session.plan_seed(config.robot.name).spawn(2) + session.seed(config.robot.name).spawn(1)
    plan = _plan(config, session, nominal, n, dt, streams)
    traj = plan.trajectory
    noise_rng, warm_rng = (
        np.random.default_rng(streams[2]),
        np.random.default_rng(session.warmth_seed(config.robot.name)),
    )
    inputs = np.empty((n, N_JOINTS, 5))
    lag = config.controller.reference_lag_s
    q_ref, dq_ref, ddq_ref = (lagged_reference(x, lag, dt) for x in (traj.q, traj.dq, traj.ddq))
    inputs[:, :, 0] = feedforward_torque(nominal, q_ref, dq_ref, ddq_ref)
    inputs[:, :, 1], inputs[:, :, 2] = q_ref, dq_ref
    inputs[:, :, 3] = config.sensors.current_loop_noise_a * noise_rng.standard_normal((n, N_JOINTS))
    inputs[:, :, 4] = disturbance_torque(config.disturbance, session.disturbance_entropy(config.robot.name), n, dt)
    start_warmth = float(warm_rng.uniform(*config.friction.start_warmth))
    physics.reset(traj.q[0])
    prm = step_parameters(controller, unit, config, start_warmth, session.time_offset_s)
    out, tau_ext = run_loop(physics, inputs, prm, plan, progress)
    tau_m = measured_motor_torque(out[:, :, 2], config, noise_rng)
    if progress is not None:
        progress("observer", 0.0)
    recording = _recording(config, session, nominal, plan, out, tau_m, tau_ext, start_warmth, unit, dt)
    if progress is not None:
        progress("observer", 1.0)
    return recording


def _truth(plan: ScenarioPlan, out: np.ndarray, tau_ext: np.ndarray) -> dict[str, np.ndarray]:
    """Ground truth columns: τ_ext and τ_f per joint (Nm), contact force (N), touched link (−1 = none)."""
    contacts = plan.contacts
    truth = {f"truth_tau_ext_{j}": tau_ext[:, j] for j in range(N_JOINTS)}
    truth |= {f"truth_tau_f_{j}": out[:, j, 3] for j in range(N_JOINTS)}
    truth["truth_force_n"] = contacts.force_n
    link = np.full(len(contacts.event_index), -1.0)
    for e, event in enumerate(contacts.events):
        link[contacts.event_index == e] = event.joint_id
    truth["truth_contact_link"] = link
    return {k: np.asarray(v, dtype=np.float32) for k, v in truth.items()}


def _header(
    config: TwinConfig,
    session: Session,
    nominal: RobotModel,
    start_warmth: float,
    unit: UnitParameters,
    dt: float,
    events: int,
) -> RecordingHeader:
    extra = {
        "twin_version": TWIN_VERSION,
        "twin_config_sha256": config.sha256(),
        "part": session.part,
        "program": session.program,
        "start_warmth": round(start_warmth, 6),
        "time_offset_s": float(session.time_offset_s),
        "collision_events": events,
        "warmup_time_constant_s": round(unit.warmup_time_constant_s, 3),
    }
    return RecordingHeader(
        serial=session.serial,
        robot_model=config.robot.name,
        urdf_sha256=nominal.urdf_sha256,
        tool_mass_kg=float(session.tool_kg),
        tool_com_m=tuple(float(c) for c in nominal.tool.com_m),
        rate_hz=1.0 / dt,
        scenario=session.scenario,
        source="sim",
        observer_gain=tuple(float(g) for g in config.observer_gain),
        seed=int(session.fleet_seed),
        session=session.session,
        extra=extra,
    )


def _recording(
    config: TwinConfig,
    session: Session,
    nominal: RobotModel,
    plan: ScenarioPlan,
    out: np.ndarray,
    tau_m: np.ndarray,
    tau_ext: np.ndarray,
    start_warmth: float,
    unit: UnitParameters,
    dt: float,
) -> Recording:
    n = len(tau_m)
    q_enc, v_filt = np.ascontiguousarray(out[:, :, 0]), np.ascontiguousarray(out[:, :, 1])
    segment_start = np.zeros(n, dtype=bool)
    segment_start[0] = True
    tau_mob = batch_momentum_observer(nominal, q_enc, v_filt, tau_m, dt, config.observer_gain, segment_start)
    traj = plan.trajectory
    signals = {"q": q_enc, "dq": v_filt, "q_d": traj.q, "dq_d": traj.dq, "tau_m": tau_m, "tau_mob": tau_mob}
    header = _header(config, session, nominal, start_warmth, unit, dt, len(plan.contacts.events))
    return Recording(
        header,
        np.arange(n, dtype=np.float64) * dt,
        {k: np.asarray(v, dtype=np.float32) for k, v in signals.items()},
        plan.contacts.label.copy(),
        segment_start,
        _truth(plan, out, tau_ext),
    )


def simulate_to_file(
    config: TwinConfig, session: Session, out: str | Path, progress: ProgressCallback | None = None
) -> Path:
    """Simulate a session and write it atomically to `out` (Parquet); return the path."""
    return write_recording(simulate(config, session, progress), out)
