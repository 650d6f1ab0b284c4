"""The twin's one typed config: presets, overrides, hashing and clear errors."""

from __future__ import annotations

import pytest

from pipelines.sim.config import PRESETS, SimConfigError, TwinConfig, twin_config


def test_presets_are_valid_and_distinct() -> None:
    configs = {name: twin_config(name) for name in PRESETS}
    assert {c.robot.name for c in configs.values()} == set(PRESETS)
    assert len({c.sha256() for c in configs.values()}) == len(PRESETS)
    assert twin_config("ur5").sha256() == twin_config("ur5").sha256()
    m0609 = configs["m0609"]
    assert m0609.robot.torque_limits_nm == (346.0, 346.0, 163.0, 50.0, 50.0, 50.0)  # URDF says 30 Nm: wrong
    assert m0609.robot.rotor_inertia_kgm2[0] == pytest.approx(2.648)


def test_config_round_trips_through_json() -> None:
    config = twin_config("m0609")
    assert TwinConfig.model_validate_json(config.model_dump_json()) == config


def test_overrides_replace_nested_fields_and_change_the_hash() -> None:
    base = twin_config("ur5")
    tuned = base.with_overrides({"spread": {"coulomb_rel": 0.05}, "collisions": {"events_per_minute": 6}})
    assert tuned.spread.coulomb_rel == 0.05 and tuned.collisions.events_per_minute == 6
    assert tuned.spread.viscous_rel == base.spread.viscous_rel
    assert tuned.sha256() != base.sha256()
    assert twin_config("ur5", "/some/arm.urdf").robot.urdf == "/some/arm.urdf"


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"spred": {}}, "unknown twin config field 'spred'"),
        ({"spread": {"coulomb": 0.1}}, "unknown twin config field 'coulomb'"),
        ({"spread": {"coulomb_rel": -1}}, "spread.coulomb_rel"),
        ({"controller": {"kp_nm_rad": [1, 2, 3]}}, "controller.kp_nm_rad"),
        ({"trajectory": {"pause_s": [3.0, 1.0]}}, "pause_s must be"),
    ],
)
def test_bad_overrides_name_the_field(overrides: dict, message: str) -> None:
    with pytest.raises(SimConfigError, match=message):
        twin_config("ur5").with_overrides(overrides)


def test_unknown_preset_lists_the_known_ones() -> None:
    with pytest.raises(SimConfigError, match="no twin preset for robot 'kuka'; presets: m0609, ur5"):
        twin_config("kuka")
