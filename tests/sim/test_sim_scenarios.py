"""Every registered scenario: deterministic bytes, declared shapes and dtypes, finite values, labels."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from pipelines.data.recording import SIGNALS, read_recording
from pipelines.sim import SCENARIOS, Session, SimConfigError, simulate_to_file
from pipelines.sim.scenarios import ScenarioRegistry

SECONDS = 3.0
SPEC_SECONDS = 8.0  # long enough for the first collision of every collision scenario
TRUTH = (
    {f"truth_tau_ext_{j}" for j in range(6)}
    | {f"truth_tau_f_{j}" for j in range(6)}
    | {"truth_force_n", "truth_contact_link"}
)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_registry_lists_scenarios_by_tag() -> None:
    assert SCENARIOS.names() == ["collision_session", "free_motion", "station_probe"]
    assert SCENARIOS.names(tag="free") == ["free_motion"]
    assert SCENARIOS.names(tag="collision") == ["collision_session", "station_probe"]
    assert SCENARIOS.names(tag="acceptance") == ["station_probe"]
    with pytest.raises(SimConfigError, match="unknown scenario 'crash'; known: collision_session"):
        SCENARIOS.get("crash")


def test_registry_refuses_a_name_twice() -> None:
    registry = ScenarioRegistry()
    registry.add("x")(lambda ctx: None)
    with pytest.raises(ValueError, match="registered twice"):
        registry.add("x")(lambda ctx: None)


@pytest.mark.parametrize("scenario", SCENARIOS.names())
def test_same_seed_same_bytes(ur5, scenario: str, tmp_path: Path) -> None:
    session = Session("DET-1", 9, scenario, 3.3, SECONDS)
    first = simulate_to_file(ur5, session, tmp_path / "a.parquet")
    second = simulate_to_file(ur5, session, tmp_path / "b.parquet")
    assert _sha256(first) == _sha256(second)
    other = simulate_to_file(
        ur5, Session("DET-1", 9, scenario, 3.3, SECONDS, session="1"), tmp_path / "c.parquet"
    )
    assert _sha256(other) != _sha256(first)


@pytest.mark.parametrize("scenario", SCENARIOS.names())
def test_recording_matches_its_spec(ur5, scenario: str, tmp_path: Path) -> None:
    path = simulate_to_file(ur5, Session("SPEC-1", 9, scenario, 2.0, SPEC_SECONDS), tmp_path / "r.parquet")
    rec = read_recording(path, with_truth=True)
    n = int(SPEC_SECONDS * 1000)
    assert len(rec) == n and rec.header.rate_hz == 1000.0
    assert (rec.header.source, rec.header.scenario, rec.header.serial) == ("sim", scenario, "SPEC-1")
    assert rec.header.robot_model == "ur5" and rec.header.tool_mass_kg == 2.0 and rec.header.seed == 9
    for name in SIGNALS:
        assert rec.signals[name].shape == (n, 6) and rec.signals[name].dtype == np.float32
        assert np.all(np.isfinite(rec.signals[name]))
    assert set(rec.truth) == TRUTH and all(np.all(np.isfinite(v)) for v in rec.truth.values())
    assert rec.segment_start[0] and not rec.segment_start[1:].any()
    np.testing.assert_allclose(np.diff(rec.t), 1e-3, rtol=1e-9)
    spec = SCENARIOS.get(scenario)
    if "free" in spec.tags:
        assert not rec.collision.any() and np.all(rec.truth["truth_force_n"] == 0.0)
    if "collision" in spec.tags:
        assert rec.collision.any()
        np.testing.assert_array_equal(
            rec.collision, rec.truth["truth_force_n"] > ur5.collisions.switch_threshold_n
        )
        assert not np.isin(rec.truth["truth_contact_link"], [1.0]).any()
