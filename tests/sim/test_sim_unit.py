"""Units drawn from (robot, serial, fleet seed): deterministic, distinct, spread as configured."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from pipelines.sim import draw_unit, twin_config
from pipelines.sim.unit import unit_seed_sequence


def _arrays(unit) -> list[np.ndarray]:
    f = unit.friction
    return [
        unit.link_mass_scale,
        unit.com_offset_m,
        unit.rotor_inertia_kgm2,
        unit.torque_constant_ratio,
        f.coulomb_nm,
        f.static_nm,
        f.viscous_nms,
        f.ripple_low_phase,
        np.array([unit.warmup_time_constant_s]),
    ]


def test_same_serial_same_unit_and_other_serials_differ(ur5) -> None:
    a, again = draw_unit(ur5, "UR5-0001", 7), draw_unit(ur5, "UR5-0001", 7)
    for x, y in zip(_arrays(a), _arrays(again), strict=True):
        np.testing.assert_array_equal(x, y)
    for other in (draw_unit(ur5, "UR5-0002", 7), draw_unit(ur5, "UR5-0001", 8)):
        assert all(not np.array_equal(x, y) for x, y in zip(_arrays(a), _arrays(other), strict=True))


def test_seed_is_the_sha256_of_the_serial_not_python_hash() -> None:
    expected = int.from_bytes(hashlib.sha256(b"unit|ur5|SN 42|7").digest(), "big")
    assert unit_seed_sequence("UR5", "SN 42", 7).entropy == expected


def test_zero_spread_gives_the_nominal_arm(ur5) -> None:
    zero = ur5.with_overrides({"spread": {k: 0.0 for k in ur5.spread.model_dump()}})
    unit = draw_unit(zero, "ANY", 1)
    assert np.all(unit.link_mass_scale == 1.0) and np.all(unit.com_offset_m == 0.0)
    np.testing.assert_allclose(unit.friction.coulomb_nm, ur5.friction.coulomb_nm)
    np.testing.assert_allclose(unit.friction.static_nm, np.asarray(ur5.friction.coulomb_nm) * 1.3)
    np.testing.assert_allclose(unit.rotor_inertia_kgm2, ur5.robot.rotor_inertia_kgm2)


def test_retuning_a_spread_keeps_the_direction_of_each_unit(ur5) -> None:
    narrow = draw_unit(ur5.with_overrides({"spread": {"coulomb_rel": 0.1}}), "UR5-0009", 3)
    wide = draw_unit(ur5.with_overrides({"spread": {"coulomb_rel": 0.3}}), "UR5-0009", 3)
    log_narrow = np.log(narrow.friction.coulomb_nm / np.asarray(ur5.friction.coulomb_nm))
    log_wide = np.log(wide.friction.coulomb_nm / np.asarray(ur5.friction.coulomb_nm))
    np.testing.assert_allclose(log_wide, 3 * log_narrow, rtol=1e-9)


def test_population_spread_matches_the_config(ur5) -> None:
    units = [draw_unit(ur5, f"UR5-{i:04d}", 1) for i in range(300)]
    masses = np.array([u.link_mass_scale for u in units])
    kt = np.array([u.torque_constant_ratio for u in units])
    assert np.abs(masses - 1).max() <= ur5.spread.link_mass_rel and np.abs(masses - 1).max() > 0.9 * 0.03
    assert np.abs(kt - 1).max() <= ur5.spread.torque_constant_rel
    log_coulomb = np.log([u.friction.coulomb_nm / np.asarray(ur5.friction.coulomb_nm) for u in units])
    assert log_coulomb.std() == pytest.approx(ur5.spread.coulomb_rel, rel=0.1)
    assert np.all([u.friction.static_nm >= u.friction.coulomb_nm for u in units])


def test_empty_serial_is_refused(ur5) -> None:
    with pytest.raises(ValueError, match="non-empty serial"):
        draw_unit(ur5, " ", 1)


def test_m0609_units_use_its_preset() -> None:
    unit = draw_unit(twin_config("m0609"), "M0609-1", 1)
    assert unit.robot == "m0609" and unit.friction.coulomb_nm[0] > 5.0


def test_a_defective_joint_changes_only_that_units_joint_and_keeps_old_draws() -> None:
    from pipelines.sim.config import twin_config

    base = twin_config("ur5")
    sick = base.with_defect("SN-BAD", joint=2, coulomb_factor=2.5, viscous_factor=3.0)
    assert base.sha256() == twin_config("ur5").sha256() and sick.sha256() != base.sha256()
    a, b = draw_unit(base, "SN-BAD", 3), draw_unit(sick, "SN-BAD", 3)
    ratio_c, ratio_v = b.friction.coulomb_nm / a.friction.coulomb_nm, b.friction.viscous_nms / a.friction.viscous_nms
    np.testing.assert_allclose(ratio_c, [1, 2.5, 1, 1, 1, 1])
    np.testing.assert_allclose(ratio_v, [1, 3.0, 1, 1, 1, 1])
    np.testing.assert_allclose(b.friction.static_nm / a.friction.static_nm, [1, 2.5, 1, 1, 1, 1])
    assert a.summary()["link_mass_scale"] == b.summary()["link_mass_scale"]
    assert draw_unit(sick, "SN-OK", 3).summary() == draw_unit(base, "SN-OK", 3).summary()
    assert sick.with_overrides({}).defects == sick.defects
