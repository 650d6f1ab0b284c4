"""Fleet configs (TOML), the paper's Table I/II layout, and running a small fleet in a process pool."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from pipelines.data.recording import read_header, read_recording
from pipelines.sim import SimConfigError, simulate
from pipelines.sim.fleet import load_fleet_config, plan_fleet, read_manifest, run_fleet

REPO = Path(__file__).resolve().parents[2]
FLEETS = REPO / "pipelines/sim/fleets"
TINY = """
fleet_seed = 3
robot = "ur5"
scale = 0.002
max_part_minutes = 0.1

[[units]]
serial = "SRC-1"
role = "source"

[[units]]
serial = "TGT-1"
role = "target"

[[sessions]]
split = "train"
scenario = "collision_session"
roles = ["source"]
tools_kg = [2.0]
minutes = 100

[[sessions]]
split = "test"
scenario = "free_motion"
roles = ["source", "target"]
tools_kg = [0.0, 3.3]
minutes = 15

[twin.spread]
coulomb_rel = 0.05
"""


def _minutes(jobs, **match) -> float:
    chosen = [
        j for j in jobs if all(getattr(j, k, getattr(j.session, k, None)) == v for k, v in match.items())
    ]
    return round(sum(j.session.duration_s for j in chosen) / 60.0, 6)


def test_paper_layout_is_tables_one_and_two() -> None:
    jobs = plan_fleet(load_fleet_config(REPO / "pipelines/sim/fleets/paper.toml"))
    for tool in (0.0, 2.0, 5.0):
        assert _minutes(jobs, role="source", split="train", scenario="free_motion", tool_kg=tool) == 240
        assert _minutes(jobs, role="source", split="train", scenario="collision_session", tool_kg=tool) == 140
        assert _minutes(jobs, role="target", split="train", scenario="free_motion", tool_kg=tool) == 25
    assert _minutes(jobs, role="target", split="train", scenario="collision_session") == 0
    for tool in (0.0, 2.0, 3.3, 5.0):
        assert _minutes(jobs, split="test", scenario="free_motion", tool_kg=tool) == 45
        assert _minutes(jobs, split="test", scenario="collision_session", tool_kg=tool) == 15
    assert max(j.session.duration_s for j in jobs) == 600.0
    assert len({j.relative_path for j in jobs}) == len(jobs)


def test_small_fleet_is_the_paper_layout_scaled() -> None:
    small, paper = (load_fleet_config(REPO / f"pipelines/sim/fleets/{n}.toml") for n in ("small", "paper"))
    small_jobs, paper_jobs = plan_fleet(small), plan_fleet(paper)
    assert {u.role for u in small.units} == {"source", "target"} and len(small.units) == 3
    ratio = sum(j.session.duration_s for j in small_jobs) / sum(j.session.duration_s for j in paper_jobs)
    assert ratio == pytest.approx(small.scale / paper.scale)


def test_tiny_fleet_runs_in_a_pool_and_the_same_bytes_come_out(tmp_path: Path) -> None:
    config_path = tmp_path / "fleet.toml"
    config_path.write_text(TINY)
    config = load_fleet_config(config_path)
    assert config.twin_config().spread.coulomb_rel == 0.05
    done = []
    manifest_path = run_fleet(config, tmp_path / "pool", workers=2, on_done=done.append)
    manifest = read_manifest(tmp_path / "pool")
    assert manifest_path == tmp_path / "pool" / "manifest.json"
    entries = manifest["recordings"]
    assert len(entries) == len(done) == len(plan_fleet(config)) == 2 + 2 * 2 * 1
    assert manifest["twin_config"]["spread"]["coulomb_rel"] == 0.05
    assert [u["serial"] for u in manifest["units"]] == ["SRC-1", "TGT-1"]
    for entry in entries:
        path = tmp_path / "pool" / entry["path"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == entry["sha256"]
        assert read_header(path).serial == entry["serial"]
    collision = [e for e in entries if e["scenario"] == "collision_session"]
    assert [e["part"] for e in collision] == [0, 1] and sum(e["collision_events"] for e in collision) >= 1
    serial = read_manifest(run_fleet(config, tmp_path / "serial", workers=1))["recordings"]
    assert [e["sha256"] for e in serial] == [e["sha256"] for e in entries]
    rec = read_recording(tmp_path / "pool" / collision[1]["path"])
    assert rec.header.extra["time_offset_s"] == 6.0 and rec.header.session == "train"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (('role = "target"', 'role = "spare"'), "name roles \\['target'\\] no unit has"),
        (('serial = "TGT-1"', 'serial = "SRC-1"'), "unit serials must be unique"),
        (('scenario = "free_motion"', 'scenario = "dance"'), "unknown scenario 'dance'"),
        (("coulomb_rel = 0.05", "coulombs = 0.05"), "unknown twin config field 'coulombs'"),
        (("scale = 0.002", "scale = -1"), "scale"),
        (("fleet_seed = 3", "fleet_seed = [3"), "not valid TOML"),
    ],
)
def test_bad_fleet_configs_are_refused_with_the_file_named(tmp_path: Path, change, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(TINY.replace(*change))
    with pytest.raises(SimConfigError, match=message) as info:
        load_fleet_config(path)
    assert str(path) in str(info.value)


def test_missing_fleet_config_and_manifest(tmp_path: Path) -> None:
    with pytest.raises(SimConfigError, match="no such fleet config"):
        load_fleet_config(tmp_path / "none.toml")
    with pytest.raises(SimConfigError, match="no readable fleet manifest"):
        read_manifest(tmp_path)


def test_a_session_program_gives_every_unit_the_same_moves(tmp_path: Path) -> None:
    path = tmp_path / "eol.toml"
    path.write_text(TINY.replace("minutes = 15\n", 'minutes = 15\nprogram = "eol-v1"\n'))
    config = load_fleet_config(path)
    jobs = [j for j in plan_fleet(config) if j.split == "test" and j.session.tool_kg == 0.0]
    assert {j.session.program for j in jobs} == {"eol-v1"} and len({j.serial for j in jobs}) == 2
    first, second = (simulate(config.twin_config(), j.session) for j in jobs)
    np.testing.assert_array_equal(first.q_d, second.q_d)
    assert not np.array_equal(first.tau_mob, second.tau_mob)


def test_a_label_names_a_fleet_without_changing_its_content() -> None:
    plain = load_fleet_config(FLEETS / "sim_to_real.toml")
    calibrated = load_fleet_config(FLEETS / "sim_to_real_calibrated.toml")
    assert plain.label is None and calibrated.label == "calibrated to the real logs"
    relabelled = calibrated.model_copy(update={"label": "another name"})
    assert relabelled.model_dump(mode="json") == calibrated.model_dump(mode="json")  # manifests compare this
    assert "label" not in calibrated.model_dump(mode="json")


def test_the_calibrated_sim_to_real_twins_differ_from_the_default_only_where_they_say() -> None:
    default = load_fleet_config(FLEETS / "sim_to_real_matched.toml").twin_config()
    full = load_fleet_config(FLEETS / "sim_to_real_calibrated.toml").twin_config()
    controller = load_fleet_config(FLEETS / "sim_to_real_controller.toml").twin_config()
    contacts = load_fleet_config(FLEETS / "sim_to_real_contacts.toml").twin_config()
    assert full.controller.reference_lag_s == controller.controller.reference_lag_s == 0.005
    assert controller.collisions == default.collisions and contacts.controller == default.controller
    assert contacts.sensors == default.sensors and controller.sensors == full.sensors
    assert contacts.collisions == full.collisions and full.disturbance == default.disturbance
    assert len({c.sha256() for c in (default, full, controller, contacts)}) == 4
