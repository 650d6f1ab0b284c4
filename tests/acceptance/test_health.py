"""Unit health: per-joint friction identified from free motion; a defective joint stands out of the fleet."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from pipelines.acceptance.health import UnitFriction, UnitHealth, assess_unit_health, identify_joint_friction
from pipelines.sim import Session, simulate, twin_config
from pipelines.sim.unit import draw_unit

HEALTHY = [f"UR5-H{i}" for i in range(1, 7)]
DEFECTIVE = "UR5-BAD"


@cache
def twin():
    return twin_config("ur5").with_defect(DEFECTIVE, joint=3)


@cache
def unit_friction(serial: str) -> UnitFriction:
    rec = simulate(twin(), Session(serial, 4, "free_motion", 2.0, 30.0, program="eol"))
    return identify_joint_friction(rec)


def test_identified_friction_is_the_twin_units_true_friction():
    for serial in HEALTHY[:3]:
        found = unit_friction(serial)
        true = draw_unit(twin(), serial, 4).friction
        coulomb = np.array([j.coulomb_nm for j in found.joints])
        viscous = np.array([j.viscous_nm_s_per_rad for j in found.joints])
        # against the warm, unloaded values: a cold joint and the load-dependent part (gravity on joints 2-3)
        # add friction on top, so the residual shows up to about 1.5x of them
        for found_values, warm in ((coulomb, true.coulomb_nm), (viscous, true.viscous_nms)):
            ratio = found_values / warm
            assert np.all(ratio > 0.8) and np.all(ratio < 1.6), (found_values, warm)
        assert all(j.residual_std_nm > 0 for j in found.joints)


def test_a_defective_joint_is_flagged_among_healthy_units_and_the_healthy_are_not():
    fleet = [unit_friction(s) for s in HEALTHY + [DEFECTIVE]]
    bad = assess_unit_health(unit_friction(DEFECTIVE), fleet)
    assert bad.assessed and bad.flagged and bad.fleet_units == 6
    assert [j.joint for j in bad.joints if j.flagged] == [3]
    joint3 = bad.joints[2]
    assert joint3.z_coulomb > 3.5 and joint3.ratio_coulomb == pytest.approx(3.0, rel=0.35)
    assert "joint 3: Coulomb friction" in bad.reasons[0] and "the fleet median" in bad.reasons[0]
    assert len(joint3.fleet_coulomb_nm) == 6
    for serial in HEALTHY:
        health = assess_unit_health(unit_friction(serial), fleet)
        assert not health.flagged, health.reasons
        assert max(abs(j.z_coulomb) for j in health.joints) < 3.5


def test_a_unit_is_not_assessed_against_too_small_a_fleet_or_another_model():
    me = unit_friction(HEALTHY[0])
    other_model = [u.model_copy(update={"robot_model": "m0609"}) for u in map(unit_friction, HEALTHY[1:])]
    health = assess_unit_health(me, [me, unit_friction(HEALTHY[1])] + other_model)
    assert not health.assessed and not health.flagged and health.fleet_units == 1
    assert "1 other ur5 unit(s)" in health.reasons[0]
    assert all(j.z_coulomb is None for j in health.joints)


def test_health_round_trips_as_json():
    fleet = [unit_friction(s) for s in HEALTHY]
    health = assess_unit_health(fleet[0], fleet)
    assert UnitHealth.model_validate_json(health.model_dump_json()) == health
    assert UnitFriction.model_validate_json(fleet[0].model_dump_json()) == fleet[0]
