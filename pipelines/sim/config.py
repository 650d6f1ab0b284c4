"""The digital twin's one typed configuration: every physical, control, sensor and spread parameter.

`twin_config('ur5')` and `twin_config('m0609')` are the presets; `TwinConfig.with_overrides({...})`
re-tunes any field (nested dicts, e.g. from the `[twin]` table of a fleet TOML). The config is
frozen, serializable and hashed into every recording header, so a dataset can be remade from what
sits beside it. Per-joint values are 6-tuples ordered joint 1..6.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from pipelines.typed_files import first_error

Joint6 = tuple[float, float, float, float, float, float]
Range = tuple[float, float]


class SimConfigError(ValueError):
    """A twin or fleet configuration that is invalid, with the offending field named."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _ordered(name: str, value: Range) -> Range:
    if not value[0] <= value[1]:
        raise ValueError(f"{name} must be (low, high) with low <= high, got {value}")
    return value


class RobotSection(_Section):
    """Which arm: URDF (None = built-in by name), rotor inertia, limits, workspace, current-to-torque."""

    name: str = Field(min_length=1, description="robot model name written to headers, e.g. 'ur5'")
    urdf: str | None = Field(None, description="URDF path; None uses the built-in model of that name")
    rotor_inertia_kgm2: Joint6 = Field(description="nominal reflected rotor inertia J_m G^2 per joint")
    torque_limits_nm: Joint6 | None = Field(None, description="override of the URDF effort limits")
    velocity_limits_rad_s: Joint6 | None = Field(None, description="override of the URDF speed limits")
    torque_per_amp_nm: Joint6 = Field(description="nominal k_t x gear ratio: joint torque per motor amp")
    workspace_low_rad: Joint6
    workspace_high_rad: Joint6
    tool_com_m: tuple[float, float, float] = (0.0, 0.0, 0.06)


class FrictionSection(_Section):
    """Nominal (median unit, warm) friction per joint; see pipelines.dynamics.friction for the formula."""

    coulomb_nm: Joint6
    static_over_coulomb: float = Field(1.3, ge=1.0, description="F_s / F_c of the median unit")
    viscous_nms: Joint6
    stribeck_velocity_rad_s: float = Field(0.03, gt=0)
    smoothing_velocity_rad_s: float = Field(0.004, gt=0, description="ε of tanh(q̇/ε) ≈ sign(q̇)")
    load_coefficient: float = Field(0.02, ge=0, description="extra Coulomb friction per Nm of joint torque")
    ripple_low_amplitude: float = Field(0.06, ge=0, description="relative friction ripple, low harmonic")
    ripple_low_cycles_per_rad: float = Field(2.0, gt=0)
    ripple_high_amplitude: float = Field(0.03, ge=0, description="relative ripple at the gear harmonic")
    ripple_high_cycles_per_rad: Joint6 = Field(description="2 x gear ratio: the harmonic-drive ripple")
    cold_coulomb_excess: float = Field(0.10, ge=0, description="relative extra Coulomb friction when cold")
    cold_viscous_excess: float = Field(0.25, ge=0, description="relative extra viscous friction when cold")
    warmup_time_constant_s: float = Field(1500.0, gt=0)
    start_warmth: Range = Field((0.3, 1.0), description="warmth θ0 at a session start, drawn uniformly")


class SpreadSection(_Section):
    """Unit-to-unit manufacturing spread: what makes two units of one model differ (1-sigma values)."""

    link_mass_rel: float = Field(0.03, ge=0, description="link masses: uniform within ± this fraction")
    com_offset_m: float = Field(0.003, ge=0, description="centre-of-mass offset, std per axis")
    rotor_inertia_rel: float = Field(0.03, ge=0)
    torque_constant_rel: float = Field(0.03, ge=0, description="true k_t: uniform within ± this fraction")
    coulomb_rel: float = Field(0.25, ge=0, description="log-normal sigma of F_c per joint")
    static_rel: float = Field(0.10, ge=0, description="log-normal sigma of F_s / F_c")
    viscous_rel: float = Field(0.25, ge=0)
    stribeck_rel: float = Field(0.25, ge=0)
    load_rel: float = Field(0.3, ge=0)
    ripple_rel: float = Field(0.3, ge=0)
    drift_rel: float = Field(0.3, ge=0, description="log-normal sigma of the cold excess and warm-up time")


class ControllerSection(_Section):
    """The unit's position controller: PD on encoder feedback plus nominal-model feed-forward."""

    rate_hz: float = Field(1000.0, gt=0)
    kp_nm_rad: Joint6
    kd_nms_rad: Joint6
    velocity_cutoff_hz: float = Field(200.0, gt=0, description="first-order filter on the encoder difference")
    reference_lag_s: float = Field(
        0.0, ge=0, le=0.1,
        description="the drive tracks the logged reference this much later (s; the real M0609 logs: 5.5 ms)",
    )


class SensorSection(_Section):
    """Encoders and motor-current measurement."""

    encoder_counts_per_rev: float = Field(2.0**21, gt=0)
    current_loop_noise_a: float = Field(0.015, ge=0, description="std of the current the drive applies")
    current_sensor_noise_a: float = Field(0.01, ge=0, description="std of the current measurement")
    current_lsb_a: float = Field(0.002, gt=0, description="current ADC quantization step")


class TrajectorySection(_Section):
    """Random acceleration-uniform-deceleration joint-space moves with pauses."""

    speed_fraction: Range = Field((0.3, 0.9), description="peak speed of the leading joint / speed limit")
    acceleration_rad_s2: Joint6
    pause_s: Range = (0.3, 3.0)
    initial_hold_s: float = Field(0.5, ge=0)

    @model_validator(mode="after")
    def _check(self) -> TrajectorySection:
        _ordered("speed_fraction", self.speed_fraction)
        _ordered("pause_s", self.pause_s)
        if not 0 < self.speed_fraction[1] <= 1:
            raise ValueError("speed_fraction must lie in (0, 1]")
        return self


class CollisionSection(_Section):
    """Collision sessions (DESIGN.md §4): forces on links 2..6, impacts to pushes, a switch label."""

    events_per_minute: float = Field(12.0, gt=0)
    impact_fraction: float = Field(0.3, ge=0, le=1, description="share of short hard impacts")
    impact_s: Range = (0.01, 0.05)
    push_s: Range = (0.1, 2.0)
    push_rise_s: Range = Field((0.02, 0.08), description="raised-cosine rise (and fall) time of a push")
    impact_force_n: Range = (150.0, 500.0)
    push_force_n: Range = (60.0, 180.0)
    switch_threshold_n: float = Field(5.0, gt=0, description="the collision tool's switch closes above this")
    link_radius_m: float = Field(0.06, gt=0)
    link_weights: tuple[float, float, float, float, float] = Field(
        (1.0, 1.0, 1.0, 1.0, 1.0), description="relative chance of a hit on links 2..6"
    )
    cone_deg: float = Field(40.0, ge=0, le=80, description="direction spread around the inward normal")
    min_lever_m: float = Field(
        0.15, ge=0, description="redraw a contact whose largest joint torque is below this many Nm per N"
    )
    horizontal_fraction: float = Field(
        0.85, ge=0, le=1, description="share of pushes from a world-horizontal direction"
    )
    probe_force_n: float = Field(150.0, gt=0, description="station probe: fixture impact peak force")
    probe_s: float = Field(0.03, gt=0)
    probe_period_s: float = Field(4.0, gt=0)

    @model_validator(mode="after")
    def _check(self) -> CollisionSection:
        for name in ("impact_s", "push_s", "push_rise_s", "impact_force_n", "push_force_n"):
            low, _ = _ordered(name, getattr(self, name))
            if not low > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        return self


class JointDefect(_Section):
    """A manufacturing defect on one joint of one unit: a tight or damaged gearbox, a dragging brake.

    The unit's drawn friction on that joint is multiplied by the factors (after the draw, so every
    other parameter of the unit, and every other unit, stays as it was).
    """

    serial: str = Field(min_length=1)
    joint: int = Field(ge=1, le=6, description="joint number 1..6")
    coulomb_factor: float = Field(3.0, gt=0, description="true Coulomb and static friction x this")
    viscous_factor: float = Field(3.0, gt=0, description="true viscous friction x this")


class DisturbanceSection(_Section):
    """Unmodelled joint torque: what neither the nominal model, the friction law nor the current sees.

    Off by default (std 0 on every joint). A real arm's free-motion residual, after a Coulomb +
    viscous fit, keeps torque the twin's physics does not make (gravity and tool model error, load-
    and position-dependent friction); on the real M0609 it is slow (correlation still 0.5 after 1 s)
    and largest on joint 2. Here it is a per-joint Ornstein-Uhlenbeck torque of std `std_nm` and
    correlation time `correlation_time_s`, acting on the joint and never measured.
    """

    std_nm: Joint6 = Field((0.0,) * 6, description="stationary std per joint, Nm")
    correlation_time_s: float = Field(1.0, gt=0, description="1/e time of its autocorrelation, s")

    @model_validator(mode="after")
    def _check(self) -> DisturbanceSection:
        if any(s < 0 for s in self.std_nm):
            raise ValueError(f"disturbance std_nm must be >= 0, got {self.std_nm}")
        return self

    @property
    def active(self) -> bool:
        """Return True when any joint has a disturbance."""
        return any(s > 0 for s in self.std_nm)


class TwinConfig(_Section):
    """Every parameter of the twin of one robot model; one instance describes the whole fleet."""

    robot: RobotSection
    friction: FrictionSection
    spread: SpreadSection = SpreadSection()
    controller: ControllerSection
    sensors: SensorSection = SensorSection()
    trajectory: TrajectorySection
    collisions: CollisionSection = CollisionSection()
    observer_gain: Joint6 = (20.0,) * 6
    defects: tuple[JointDefect, ...] = Field((), description="units drawn with a defective joint (default none)")
    disturbance: DisturbanceSection = Field(DisturbanceSection(), description="unmodelled torque (default none)")

    def sha256(self) -> str:
        """Return the hex sha256 of the canonical JSON of this config (recorded in headers).

        A config without defects, disturbance or reference lag hashes as it did before any existed.
        """
        exclude: dict[str, Any] = {"defects": True} if not self.defects else {}
        exclude |= {} if self.disturbance.active else {"disturbance": True}
        exclude |= {"controller": {"reference_lag_s"}} if self.controller.reference_lag_s == 0 else {}
        payload = self.model_dump(mode="json", exclude=exclude or None)
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()

    def with_defect(self, serial: str, joint: int, coulomb_factor: float = 3.0,
                    viscous_factor: float = 3.0) -> TwinConfig:
        """Return a copy in which unit `serial` has joint `joint` (1..6) with that much more friction."""
        defect = JointDefect(serial=serial, joint=joint, coulomb_factor=coulomb_factor, viscous_factor=viscous_factor)
        return self.model_copy(update={"defects": (*self.defects, defect)})

    def defect_of(self, serial: str) -> list[JointDefect]:
        """Return the defects drawn into unit `serial` (empty for a healthy unit)."""
        return [d for d in self.defects if d.serial == serial]

    def with_overrides(self, overrides: dict[str, Any]) -> TwinConfig:
        """Return a copy with nested fields replaced, e.g. {'spread': {'coulomb_rel': 0.05}}."""
        merged = _deep_merge(self.model_dump(mode="json"), overrides)
        try:
            return TwinConfig.model_validate(merged)
        except ValidationError as exc:
            where, msg = first_error(exc)
            raise SimConfigError(f"twin config {where}: {msg}") from exc


def _deep_merge(base: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in overrides.items():
        if key not in out:
            raise SimConfigError(f"unknown twin config field {key!r} (known: {', '.join(sorted(out))})")
        out[key] = (
            _deep_merge(out[key], value) if isinstance(value, dict) and isinstance(out[key], dict) else value
        )
    return out


_UR5 = dict(
    robot=dict(
        name="ur5",
        rotor_inertia_kgm2=(2.0, 2.0, 1.0, 0.4, 0.4, 0.4),
        torque_per_amp_nm=(13.5, 13.5, 13.5, 8.8, 8.8, 8.8),
        workspace_low_rad=(-3.0, -2.6, -2.4, -3.0, -3.0, -3.0),
        workspace_high_rad=(3.0, -0.5, 2.4, 3.0, 3.0, 3.0),
    ),
    friction=dict(
        coulomb_nm=(5.0, 5.0, 3.5, 1.8, 1.8, 1.8),
        viscous_nms=(6.0, 8.0, 5.0, 2.5, 2.5, 2.2),
        ripple_high_cycles_per_rad=(202.0,) * 6,
    ),
    controller=dict(
        kp_nm_rad=(2500.0, 2500.0, 1600.0, 1000.0, 1000.0, 1000.0),
        kd_nms_rad=(110.0, 110.0, 55.0, 26.0, 26.0, 22.0),
    ),
    trajectory=dict(acceleration_rad_s2=(1.5,) * 6),
    collisions=dict(impact_force_n=(100.0, 350.0), push_force_n=(45.0, 150.0)),
)

_M0609 = dict(
    robot=dict(
        name="m0609",
        rotor_inertia_kgm2=(2.648, 2.648, 1.370, 0.634, 0.634, 0.633),
        torque_limits_nm=(346.0, 346.0, 163.0, 50.0, 50.0, 50.0),
        torque_per_amp_nm=(
            0.09368 * 120,
            0.09368 * 120,
            0.09368 * 100,
            0.09064 * 80,
            0.09064 * 80,
            0.09064 * 80,
        ),
        workspace_low_rad=(-2.6, -1.2, -1.5, -2.6, -2.2, -2.6),
        workspace_high_rad=(2.6, 1.2, 1.5, 2.6, 2.0, 2.6),
    ),
    friction=dict(
        coulomb_nm=(10.5, 9.0, 5.5, 3.5, 3.5, 3.2),
        viscous_nms=(12.0, 20.0, 14.0, 5.0, 5.0, 4.3),
        ripple_high_cycles_per_rad=(240.0, 240.0, 200.0, 160.0, 160.0, 160.0),
    ),
    controller=dict(
        kp_nm_rad=(11000.0, 16000.0, 9000.0, 3500.0, 3500.0, 2500.0),
        kd_nms_rad=(250.0, 360.0, 170.0, 55.0, 55.0, 40.0),
    ),
    trajectory=dict(acceleration_rad_s2=(0.8,) * 6),
)

PRESETS: dict[str, dict[str, Any]] = {"ur5": _UR5, "m0609": _M0609}


def twin_config(robot: str = "ur5", urdf: str | Path | None = None) -> TwinConfig:
    """Return the preset twin config of a robot model ('ur5' or 'm0609'), optionally with a URDF path."""
    key = robot.lower()
    if key not in PRESETS:
        raise SimConfigError(f"no twin preset for robot {robot!r}; presets: {', '.join(sorted(PRESETS))}")
    config = TwinConfig.model_validate(PRESETS[key])
    return config if urdf is None else config.with_overrides({"robot": {"urdf": str(urdf)}})
