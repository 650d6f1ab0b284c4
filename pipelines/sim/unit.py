"""One manufactured unit: its true parameters, drawn deterministically from (robot, serial, fleet seed).

The serial string is hashed with sha256 into a numpy SeedSequence (never Python's salted `hash()`),
so a unit is the same on every machine and every run. Standard-normal and uniform deviates are
drawn first, in a fixed order, and only then scaled by the config's spread: re-tuning a spread
makes a unit differ more or less from the nominal one but keeps the direction in which it differs.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

import numpy as np

from pipelines.dynamics.friction import FrictionParameters
from pipelines.sim.config import TwinConfig

N_JOINTS = 6
#: Number of standard-normal rows drawn per unit (fixed so that adding a spread keeps old draws).
_NORMAL_ROWS = 16


def seed_entropy(*parts: object) -> int:
    """Return a 256-bit integer from the sha256 of the parts joined by '|' (a stable seed for numpy)."""
    text = "|".join(str(p) for p in parts)
    return int.from_bytes(hashlib.sha256(text.encode()).digest(), "big")


def unit_seed_sequence(robot: str, serial: str, fleet_seed: int) -> np.random.SeedSequence:
    """Return the SeedSequence of a unit: sha256 of 'unit|robot|serial|fleet_seed'."""
    return np.random.SeedSequence(seed_entropy("unit", robot.lower(), serial, int(fleet_seed)))


@dataclass(frozen=True)
class UnitParameters:
    """The true parameters of one unit (what the controller's nominal model does not know)."""

    robot: str
    serial: str
    fleet_seed: int
    link_mass_scale: np.ndarray  # [6] true / URDF mass of links 1..6
    com_offset_m: np.ndarray  # [6, 3] centre-of-mass offset in each link frame, m
    rotor_inertia_kgm2: np.ndarray  # [6] true reflected rotor inertia
    torque_constant_ratio: np.ndarray  # [6] true k_t / nominal k_t
    friction: FrictionParameters  # warm friction of this unit
    warmup_time_constant_s: float

    def summary(self) -> dict[str, object]:
        """Return the unit's parameters as plain values (for manifests and the calibration doc)."""
        return {
            "serial": self.serial,
            "robot": self.robot,
            "fleet_seed": self.fleet_seed,
            "link_mass_scale": self.link_mass_scale.round(5).tolist(),
            "com_offset_mm": (self.com_offset_m * 1e3).round(3).tolist(),
            "rotor_inertia_kgm2": self.rotor_inertia_kgm2.round(5).tolist(),
            "torque_constant_ratio": self.torque_constant_ratio.round(5).tolist(),
            "coulomb_nm": self.friction.coulomb_nm.round(4).tolist(),
            "static_nm": self.friction.static_nm.round(4).tolist(),
            "viscous_nms": self.friction.viscous_nms.round(4).tolist(),
            "warmup_time_constant_s": round(self.warmup_time_constant_s, 2),
        }


def draw_unit(config: TwinConfig, serial: str, fleet_seed: int) -> UnitParameters:
    """Draw the unit `serial` of the fleet `fleet_seed`: masses, centres of mass, k_t, rotor, friction."""
    if not serial or not serial.strip():
        raise ValueError("a unit needs a non-empty serial")
    rng = np.random.default_rng(unit_seed_sequence(config.robot.name, serial, fleet_seed))
    z = rng.standard_normal((_NORMAL_ROWS, N_JOINTS))
    u = rng.uniform(-1.0, 1.0, (4, N_JOINTS))
    com_z = rng.standard_normal((N_JOINTS, 3))
    phases = rng.uniform(0.0, 2.0 * np.pi, (2, N_JOINTS))
    sp = config.spread
    return UnitParameters(
        robot=config.robot.name,
        serial=serial,
        fleet_seed=int(fleet_seed),
        link_mass_scale=1.0 + sp.link_mass_rel * u[0],
        com_offset_m=sp.com_offset_m * com_z,
        rotor_inertia_kgm2=np.asarray(config.robot.rotor_inertia_kgm2) * (1.0 + sp.rotor_inertia_rel * u[1]),
        torque_constant_ratio=1.0 + sp.torque_constant_rel * u[2],
        friction=_with_defects(_draw_friction(config, z, phases), config, serial),
        warmup_time_constant_s=float(config.friction.warmup_time_constant_s * np.exp(sp.drift_rel * z[9, 0])),
    )


def _with_defects(friction: FrictionParameters, config: TwinConfig, serial: str) -> FrictionParameters:
    """Apply the config's joint defects of this unit: its friction on that joint times the factors."""
    defects = config.defect_of(serial)
    if not defects:
        return friction
    coulomb, static, viscous = friction.coulomb_nm.copy(), friction.static_nm.copy(), friction.viscous_nms.copy()
    for d in defects:
        coulomb[d.joint - 1] *= d.coulomb_factor
        static[d.joint - 1] *= d.coulomb_factor
        viscous[d.joint - 1] *= d.viscous_factor
    return replace(friction, coulomb_nm=coulomb, static_nm=static, viscous_nms=viscous)


def _draw_friction(config: TwinConfig, z: np.ndarray, phases: np.ndarray) -> FrictionParameters:
    fr, sp = config.friction, config.spread
    ones = np.ones(N_JOINTS)
    coulomb = np.asarray(fr.coulomb_nm) * np.exp(sp.coulomb_rel * z[0])
    static = coulomb * np.maximum(1.0, fr.static_over_coulomb * np.exp(sp.static_rel * z[1]))
    return FrictionParameters(
        coulomb_nm=coulomb,
        static_nm=static,
        viscous_nms=np.asarray(fr.viscous_nms) * np.exp(sp.viscous_rel * z[2]),
        stribeck_velocity=fr.stribeck_velocity_rad_s * np.exp(sp.stribeck_rel * z[3]),
        smoothing_velocity=fr.smoothing_velocity_rad_s * ones,
        load_coefficient=fr.load_coefficient * np.exp(sp.load_rel * z[4]),
        ripple_low_amplitude=fr.ripple_low_amplitude * np.exp(sp.ripple_rel * z[5]),
        ripple_low_cycles_per_rad=fr.ripple_low_cycles_per_rad * ones,
        ripple_low_phase=phases[0],
        ripple_high_amplitude=fr.ripple_high_amplitude * np.exp(sp.ripple_rel * z[6]),
        ripple_high_cycles_per_rad=np.asarray(fr.ripple_high_cycles_per_rad),
        ripple_high_phase=phases[1],
        cold_coulomb_excess=fr.cold_coulomb_excess * np.exp(sp.drift_rel * z[7]),
        cold_viscous_excess=fr.cold_viscous_excess * np.exp(sp.drift_rel * z[8]),
    )
