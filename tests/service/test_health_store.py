"""Unit health in the service database: latest figures per unit form the fleet a new unit is held against."""

from __future__ import annotations

from pathlib import Path

from fleet.service.health_store import HealthStore, assess_and_record
from pipelines.acceptance.health import JointFriction, UnitFriction


def friction(serial: str, scale: float = 1.0, model: str = "ur5", joint3: float = 1.0) -> UnitFriction:
    joints = [JointFriction(joint=j + 1, coulomb_nm=(5.0 - 0.5 * j) * scale * (joint3 if j == 2 else 1.0),
                            viscous_nm_s_per_rad=(6.0 - 0.6 * j) * scale, standstill_nm=1.0, residual_std_nm=0.5,
                            moving_fraction=0.8) for j in range(6)]
    return UnitFriction(serial=serial, robot_model=model, tool_kg=2.0, duration_s=3600.0, joints=joints)


def test_the_fleet_is_the_latest_figures_of_each_other_unit_of_the_model(tmp_path: Path):
    store = HealthStore(tmp_path / "service.sqlite")
    for i, scale in enumerate((0.9, 1.0, 1.1)):
        store.save(friction(f"SN-{i}", scale), None, upload_sha256=f"{i:064x}")
    store.save(friction("SN-0", 1.05), None)  # a later upload of the same unit replaces its figures
    store.save(friction("OTHER", 1.0, model="m0609"), None)
    fleet = store.fleet("ur5", exclude="SN-2")
    assert [u.serial for u in fleet] == ["SN-0", "SN-1"]
    assert fleet[0].joints[0].coulomb_nm == 5.0 * 1.05
    assert [u.serial for u in store.fleet("m0609")] == ["OTHER"]
    store.close()


def test_assess_and_record_flags_against_the_stored_fleet_and_keeps_the_verdict(tmp_path: Path):
    from pipelines.sim import Session, simulate, twin_config

    db = tmp_path / "service.sqlite"
    store = HealthStore(db)
    rec = simulate(twin_config("ur5").with_defect("SN-BAD", joint=3), Session("SN-BAD", 4, "free_motion", 2.0, 20.0))
    healthy = assess_and_record(store, rec, upload_sha256="a" * 64)
    assert not healthy.assessed and healthy.fleet_units == 0  # the first unit has no fleet yet
    found = store.fleet("ur5")[0]
    typical = [friction(f"SN-{i}", s) for i, s in enumerate((0.9, 1.0, 1.1, 0.95, 1.05))]
    for unit in typical:  # a fleet with the unit's own figures on joints other than 3
        joints = [j if j.joint != 3 else j.model_copy(update={"coulomb_nm": found.joints[2].coulomb_nm / 3.0,
                                                             "viscous_nm_s_per_rad":
                                                             found.joints[2].viscous_nm_s_per_rad / 3.0})
                  for j in found.joints]
        scaled = [j.model_copy(update={"coulomb_nm": j.coulomb_nm * unit.joints[0].coulomb_nm / 5.0,
                                       "viscous_nm_s_per_rad": j.viscous_nm_s_per_rad * unit.joints[0].coulomb_nm
                                       / 5.0}) for j in joints]
        store.save(unit.model_copy(update={"joints": scaled}), None)
    health = assess_and_record(store, rec, upload_sha256="b" * 64)
    assert health.assessed and health.flagged and [j.joint for j in health.joints if j.flagged] == [3]
    store.close()
    assert HealthStore(db).latest("SN-BAD") == health
