"""Unit health at the EOL station (DESIGN.md §3.6): each joint's friction, held against the fleet's.

In free motion the nominal model's residual τ_MOB is mostly friction, so a least-squares fit per
joint — Coulomb + viscous while moving, a level of its own at standstill (the regressors of the
model-based detector, reference/003 eq. 18, without its q̇² term) — identifies the unit's friction.
Against the units of the same robot model, each figure gets a robust z-score on a log scale
(friction spreads between units by factors, not by newton-metres): (ln x − median) / s with
s = 1.4826 × MAD of the fleet's ln x, floored at `log_floor` (0.2: a 20 % spread) so that a small
or very tight fleet does not flag a normal unit. A joint beyond `z_limit` on Coulomb or viscous
friction is flagged, with how many times the fleet median it is; a flag is evidence for a person,
not a rejection. With the defaults a joint is flagged from about 2× (or ½×) the fleet median.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pipelines.data.recording import N_JOINTS, Recording
from pipelines.dynamics.friction import friction_regressors

HEALTH_SCHEMA_VERSION = 1
#: Columns of the eq. 18 regressors used here: sgn(q̇) while moving, rest level, breakaway, q̇ while moving.
_COLUMNS = (0, 1, 2, 4)
_STRIDE = 10  # fit at 100 Hz from 1 kHz data, as training does
FIGURES = ("coulomb_nm", "viscous_nm_s_per_rad")


class JointFriction(BaseModel):
    """One joint's identified friction: magnitudes opposing motion, and what the fit leaves."""

    model_config = ConfigDict(frozen=True)
    joint: int = Field(ge=1, le=N_JOINTS, description="joint number 1..6")
    coulomb_nm: float = Field(description="Coulomb friction seen in the residual, Nm")
    viscous_nm_s_per_rad: float = Field(description="viscous friction, Nm·s/rad")
    standstill_nm: float = Field(description="level held at standstill (static part), Nm")
    residual_std_nm: float = Field(description="std of τ_MOB after the fit, Nm")
    moving_fraction: float = Field(ge=0, le=1, description="share of samples with |q̇| above the standstill speed")


class UnitFriction(BaseModel):
    """A unit's friction per joint, identified from its free-motion upload."""

    schema_version: Literal[1] = HEALTH_SCHEMA_VERSION
    serial: str
    robot_model: str
    tool_kg: float
    duration_s: float
    joints: list[JointFriction] = Field(min_length=N_JOINTS, max_length=N_JOINTS)


class JointHealth(BaseModel):
    """One joint held against the fleet: its figures, z-scores, the fleet's values, and a flag."""

    joint: int = Field(ge=1, le=N_JOINTS)
    coulomb_nm: float
    viscous_nm_s_per_rad: float
    residual_std_nm: float
    z_coulomb: float | None = Field(description="robust z-score against the fleet; None without a fleet")
    z_viscous: float | None
    ratio_coulomb: float | None = Field(description="this unit / the fleet median")
    ratio_viscous: float | None
    fleet_coulomb_nm: list[float] = Field(description="the fleet's units, for plotting")
    fleet_viscous_nm_s_per_rad: list[float]
    flagged: bool
    reason: str | None = None


class UnitHealth(BaseModel):
    """The health verdict of one unit: per joint figures and flags, `flagged` when any joint is."""

    schema_version: Literal[1] = HEALTH_SCHEMA_VERSION
    serial: str
    robot_model: str
    fleet_units: int = Field(description="units of the same model compared against")
    z_limit: float
    assessed: bool = Field(description="False when the fleet was too small to compare against")
    joints: list[JointHealth]
    flagged: bool
    reasons: list[str]


def identify_joint_friction(recording: Recording, velocity_eps_rad_s: float = 0.01,
                            settle_s: float = 0.15) -> UnitFriction:
    """Fit each joint's Coulomb + viscous friction (and standstill level) to τ_MOB of a free-motion recording."""
    rows = _fit_rows(recording, settle_s)
    dq = recording.dq[rows].astype(np.float64)
    x = friction_regressors(dq, recording.dq_d[rows].astype(np.float64),
                            (recording.q_d[rows] - recording.q[rows]).astype(np.float64), velocity_eps_rad_s, 1e-3)
    x = x[:, :, _COLUMNS]
    y = recording.tau_mob[rows].astype(np.float64)
    joints = []
    for j in range(N_JOINTS):
        coef = np.linalg.lstsq(x[:, j, :], y[:, j], rcond=None)[0]
        residual = y[:, j] - x[:, j, :] @ coef
        # τ_f = −f(q̇): the residual carries friction with the sign opposing motion
        joints.append(JointFriction(joint=j + 1, coulomb_nm=float(-coef[0]), viscous_nm_s_per_rad=float(-coef[3]),
                                    standstill_nm=float(abs(coef[1])), residual_std_nm=float(residual.std()),
                                    moving_fraction=float(np.mean(np.abs(dq[:, j]) >= velocity_eps_rad_s))))
    header = recording.header
    return UnitFriction(serial=header.serial, robot_model=header.robot_model, tool_kg=header.tool_mass_kg,
                        duration_s=recording.duration_s, joints=joints)


def _fit_rows(recording: Recording, settle_s: float) -> np.ndarray:
    """Return the rows to fit on: every 10th sample, free of labels and of observer restarts."""
    settle = int(round(settle_s * recording.header.rate_hz))
    ok = ~np.asarray(recording.collision, dtype=bool)
    for start in np.flatnonzero(np.asarray(recording.segment_start, dtype=bool)):
        ok[start:start + settle] = False
    return np.flatnonzero(ok)[::_STRIDE]


def robust_z(value: float, fleet: np.ndarray, log_floor: float) -> tuple[float, float]:
    """Return (robust z-score of `value` against `fleet` on a log scale, the fleet median in the value's unit).

    z = (ln x − median(ln fleet)) / max(1.4826 · MAD(ln fleet), log_floor); values must be positive.
    """
    logs = np.log(np.maximum(fleet, 1e-9))
    median = float(np.median(logs))
    scale = max(1.4826 * float(np.median(np.abs(logs - median))), log_floor)
    return (float(np.log(max(value, 1e-9))) - median) / scale, float(np.exp(median))


def assess_unit_health(unit: UnitFriction, fleet: list[UnitFriction], z_limit: float = 3.5, *,
                       min_fleet: int = 3, log_floor: float = 0.2) -> UnitHealth:
    """Compare a unit's friction with the fleet's units of the same robot model (itself excluded); flag outliers.

    Needs at least `min_fleet` other units of the model; with fewer the health is reported but not assessed.
    """
    peers = [f for f in fleet if f.robot_model == unit.robot_model and f.serial != unit.serial]
    assessed = len(peers) >= min_fleet
    joints = [_joint_health(unit, peers, j, z_limit, assessed, log_floor) for j in range(N_JOINTS)]
    reasons = [j.reason for j in joints if j.flagged and j.reason]
    if not assessed:
        reasons = [f"not compared: {len(peers)} other {unit.robot_model} unit(s) on record, {min_fleet} needed"]
    return UnitHealth(serial=unit.serial, robot_model=unit.robot_model, fleet_units=len(peers), z_limit=z_limit,
                      assessed=assessed, joints=joints, flagged=any(j.flagged for j in joints), reasons=reasons)


def _joint_health(unit: UnitFriction, peers: list[UnitFriction], j: int, z_limit: float, assessed: bool,
                  log_floor: float) -> JointHealth:
    mine = unit.joints[j]
    fleet = {f: np.array([getattr(p.joints[j], f) for p in peers]) for f in FIGURES}
    z: dict[str, float | None] = dict.fromkeys(FIGURES)
    ratio: dict[str, float | None] = dict.fromkeys(FIGURES)
    words = []
    for figure, what, unit_text in (("coulomb_nm", "Coulomb friction", "Nm"),
                                    ("viscous_nm_s_per_rad", "viscous friction", "Nm·s/rad")):
        if not assessed:
            continue
        score, median = robust_z(getattr(mine, figure), fleet[figure], log_floor)
        z[figure], ratio[figure] = score, (getattr(mine, figure) / median if median else None)
        if abs(score) > z_limit:
            times = f"{ratio[figure]:.2g}× " if ratio[figure] is not None else ""
            words.append(f"{what} {getattr(mine, figure):.3g} {unit_text} is {times}the fleet median "
                         f"{median:.3g} {unit_text} (z = {score:+.1f})")
    reason = f"joint {j + 1}: " + "; ".join(words) if words else None
    return JointHealth(joint=j + 1, coulomb_nm=mine.coulomb_nm, viscous_nm_s_per_rad=mine.viscous_nm_s_per_rad,
                       residual_std_nm=mine.residual_std_nm, z_coulomb=z["coulomb_nm"],
                       z_viscous=z["viscous_nm_s_per_rad"], ratio_coulomb=ratio["coulomb_nm"],
                       ratio_viscous=ratio["viscous_nm_s_per_rad"], fleet_coulomb_nm=fleet["coulomb_nm"].tolist(),
                       fleet_viscous_nm_s_per_rad=fleet["viscous_nm_s_per_rad"].tolist(),
                       flagged=bool(words), reason=reason)
