"""`fleet sim unit`, `fleet sim fleet` and `fleet sim scenarios` through the real typer app."""

from __future__ import annotations

import hashlib

from typer.testing import CliRunner

from fleet.cli import app
from pipelines.data.recording import read_recording
from pipelines.sim.fleet import read_manifest

runner = CliRunner()


def test_sim_unit_writes_the_recording_and_is_reproducible(tmp_path) -> None:
    args = [
        "sim",
        "unit",
        "--robot",
        "ur5",
        "--serial",
        "SN-CLI",
        "--scenario",
        "collision_session",
        "--tool-kg",
        "2",
        "--minutes",
        "0.1",
        "--seed",
        "7",
    ]
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "a.parquet")])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and "6000 samples at 1000 Hz" in result.output
    rec = read_recording(tmp_path / "a.parquet")
    assert (rec.header.serial, rec.header.seed, rec.header.tool_mass_kg, rec.header.source) == (
        "SN-CLI",
        7,
        2.0,
        "sim",
    )
    again = runner.invoke(app, [*args, "--out", str(tmp_path / "b.parquet")])
    assert again.exit_code == 0
    digest = [hashlib.sha256((tmp_path / n).read_bytes()).hexdigest() for n in ("a.parquet", "b.parquet")]
    assert digest[0] == digest[1]


def test_sim_unit_takes_twin_overrides_from_toml(tmp_path) -> None:
    overrides = tmp_path / "twin.toml"
    overrides.write_text("[twin.sensors]\ncurrent_lsb_a = 0.05\n")
    out = tmp_path / "r.parquet"
    result = runner.invoke(
        app,
        [
            "sim",
            "unit",
            "--serial",
            "SN-T",
            "--minutes",
            "0.02",
            "--config",
            str(overrides),
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    steps = read_recording(out).tau_m[:, 0] / 13.5
    assert abs(steps[1:] - steps[:-1]).max() > 0.049  # the coarser current quantization is in the data


def test_sim_unit_errors_are_one_clear_line(tmp_path) -> None:
    cases = [
        (["--scenario", "fly"], "unknown scenario 'fly'"),
        (["--robot", "kuka"], "no twin preset for robot 'kuka'"),
        (["--robot", "m0609", "--urdf", str(tmp_path / "none.urdf")], "pass a URDF path"),
        (["--minutes", "0"], "'--minutes': must be a finite number > 0, got 0"),
    ]
    for extra, message in cases:
        result = runner.invoke(
            app, ["sim", "unit", "--serial", "X", "--out", str(tmp_path / "x.parquet"), *extra]
        )
        assert result.exit_code == 2, (extra, result.output)
        assert message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "x.parquet").exists()


def test_sim_fleet_runs_a_config_and_prints_what_it_made(tmp_path) -> None:
    config = tmp_path / "fleet.toml"
    config.write_text(
        'fleet_seed = 1\nscale = 0.001\n[[units]]\nserial = "A-1"\nrole = "source"\n'
        '[[units]]\nserial = "B-1"\nrole = "target"\n'
        '[[sessions]]\nsplit = "test"\nscenario = "free_motion"\nroles = ["source", "target"]\n'
        "tools_kg = [0.0, 5.0]\nminutes = 15\n"
    )
    result = runner.invoke(
        app, ["sim", "fleet", "--config", str(config), "--out", str(tmp_path / "out"), "--workers", "1"]
    )
    assert result.exit_code == 0, result.output
    assert "fleet seed 1: 4 recordings" in result.output and "manifest" in result.output
    assert len(read_manifest(tmp_path / "out")["recordings"]) == 4
    bad = runner.invoke(
        app, ["sim", "fleet", "--config", str(tmp_path / "none.toml"), "--out", str(tmp_path)]
    )
    assert bad.exit_code == 2 and "no such fleet config" in bad.output


def test_sim_scenarios_lists_every_scenario_with_tags() -> None:
    result = runner.invoke(app, ["sim", "scenarios"])
    assert result.exit_code == 0
    for name in ("free_motion", "collision_session", "station_probe"):
        assert name in result.output
    assert "acceptance" in result.output
