"""`fleet experiment …` from the command line: clear refusals, and every table end to end (slow)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fleet.cli import app
from fleet.commands.experiment import command_line
from pipelines.experiments.results import ExperimentResult
from pipelines.experiments.runner import EXPERIMENTS

runner = CliRunner()


@pytest.mark.parametrize(("args", "message"), [
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--max-epochs", "0"], "--max-epochs must be >= 1"),
    (["--scale", "0"], "scale must be a number > 0"),
    (["--robot", "kuka"], "no twin preset for robot 'kuka'"),
])
def test_bad_options_exit_2_with_a_clear_message(tmp_path: Path, args: list[str], message: str) -> None:
    result = runner.invoke(app, ["experiment", "structure", "--work", str(tmp_path), "--out", str(tmp_path),
                                 *args])
    assert result.exit_code == 2
    assert message in " ".join(result.output.split())


def test_the_recorded_command_line_names_only_what_changes_the_numbers() -> None:
    assert command_line("inputs", 0.25, Path("docs/experiments"), 3, None, "ur5", "EXP-U1", 1) == \
        "fleet experiment inputs --scale 0.25 --out docs/experiments --seeds 3"
    assert command_line("all", 1.0, Path("out"), 2, 30, "m0609", "U9", 4) == \
        "fleet experiment all --scale 1 --out out --seeds 2 --max-epochs 30 --robot m0609 --serial U9 " \
        "--fleet-seed 4"


@pytest.mark.slow
def test_all_tables_at_a_tiny_scale(tmp_path: Path) -> None:
    out = tmp_path / "docs"
    result = runner.invoke(app, ["experiment", "all", "--scale", "0.003", "--seeds", "1", "--max-epochs", "1",
                                 "--out", str(out), "--work", str(tmp_path / "work")])
    assert result.exit_code == 0, result.output
    for name, spec in EXPERIMENTS.items():
        text = (out / f"{name}.md").read_text()
        assert text.startswith(f"# Table {spec.paper_table} on the twin: ")
        assert "Command: `fleet experiment all --scale 0.003" in text
        parsed = ExperimentResult.model_validate(json.loads((out / f"{name}.json").read_text()))
        assert [v.label for v in parsed.variants] == [v.label for v in spec.variants]
        assert all(v.total and v.total[0].events > 0 for v in parsed.variants)
    again = runner.invoke(app, ["experiment", "existing", "--scale", "0.003", "--seeds", "1", "--max-epochs",
                                "1", "--out", str(out), "--work", str(tmp_path / "work")])
    assert again.exit_code == 0 and "0 to train" in again.output  # every model came from the cache


@pytest.mark.parametrize(("content", "message"), [
    (None, "no such file"),
    ("{\"schema_version\": 99}", "not a sim-to-real result this build reads"),
    ("not json", "not a sim-to-real result this build reads"),
])
def test_a_bad_sim_to_real_file_for_the_real_page_is_refused_before_any_training(
        tmp_path: Path, content: str | None, message: str) -> None:
    transfer = tmp_path / "transfer.json"
    if content is not None:
        transfer.write_text(content)
    result = runner.invoke(app, ["experiment", "real", "--out", str(tmp_path / "real.md"), "--work",
                                 str(tmp_path / "work"), "--shared", str(tmp_path / "nowhere"),
                                 "--transfer", str(transfer)])
    assert result.exit_code == 2 and message in " ".join(result.output.split())
    assert not (tmp_path / "work").exists() and not (tmp_path / "real.md").exists()
