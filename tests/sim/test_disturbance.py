"""The twin's opt-in unmodelled joint torque: off by default (same hash, same bits), a slow OU torque when on."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from pipelines.sim.config import DisturbanceSection, SimConfigError, twin_config
from pipelines.sim.disturbance import disturbance_torque
from pipelines.sim.runner import Session, simulate


def test_off_by_default_and_the_config_hash_is_what_it_was():
    config = twin_config("ur5")
    assert not config.disturbance.active
    before = config.model_dump(mode="json", exclude={"defects": True, "disturbance": True,
                                                     "controller": {"reference_lag_s"}})
    assert config.sha256() == hashlib.sha256(json.dumps(before, sort_keys=True).encode()).hexdigest()
    assert config.sha256() == "bc9c63fce132acf5b0ab3cb0b1bd8444dd3926a8e7c7346c11997935c5908358"
    on = config.with_overrides({"disturbance": {"std_nm": [0, 5, 0, 0, 0, 0]}})
    assert on.sha256() != config.sha256()
    assert np.array_equal(disturbance_torque(config.disturbance, 1, 100, 1e-3), np.zeros((100, 6)))


def test_a_negative_std_is_refused_by_name():
    with pytest.raises(SimConfigError, match="disturbance"):
        twin_config("ur5").with_overrides({"disturbance": {"std_nm": [0, -1, 0, 0, 0, 0]}})


def test_the_torque_has_its_std_and_correlation_time_and_is_seeded():
    section = DisturbanceSection(std_nm=(1.0, 4.0, 0.0, 0.0, 0.0, 2.0), correlation_time_s=0.02)
    d = disturbance_torque(section, 7, 400_000, 1e-3)
    assert np.allclose(d.std(axis=0), [1.0, 4.0, 0.0, 0.0, 0.0, 2.0], rtol=0.05)
    x = d[:, 1] / 4.0
    assert np.corrcoef(x[:-20], x[20:])[0, 1] == pytest.approx(np.exp(-1.0), abs=0.03)  # lag = τ
    assert np.array_equal(d, disturbance_torque(section, 7, 400_000, 1e-3))
    assert not np.array_equal(d, disturbance_torque(section, 8, 400_000, 1e-3))


def test_the_observer_sees_it_and_nothing_else_of_the_session_changes():
    base = twin_config("ur5")
    on = base.with_overrides({"disturbance": {"std_nm": [0, 20, 0, 0, 0, 0], "correlation_time_s": 0.2}})
    session = Session("UR5-D-1", 3, "free_motion", 2.0, 2.0)
    quiet, loud = simulate(base, session), simulate(on, session)
    assert np.array_equal(quiet.q_d, loud.q_d) and np.array_equal(quiet.collision, loud.collision)
    gap = np.abs(loud.tau_mob.astype(float) - quiet.tau_mob.astype(float)).mean(axis=0)
    assert gap[1] > 5.0  # joint 2 carries the 20 Nm disturbance in its residual
    assert gap[1] > 5 * max(gap[0], gap[2])
