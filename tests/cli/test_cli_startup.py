"""`fleet` starts without the heavy libraries, and its help, version and completion work.

The start-up checks run in a fresh interpreter (a subprocess), since this test process may already
hold torch from other tests.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fleet.cli import FleetGroup, app, package_version

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "lightning", "pinocchio", "onnxruntime")
runner = CliRunner()


def _heavy_modules_after(code: str, tmp_path: Path) -> list[str]:
    probe = f"import sys\n{code}\nprint('heavy:' + ','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "FLEET_HOME": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, cwd=ROOT,
                          timeout=120, check=True)
    last = done.stdout.strip().splitlines()[-1]
    assert last.startswith("heavy:"), done.stdout
    return [m for m in last.removeprefix("heavy:").split(",") if m]


def test_importing_fleet_cli_loads_no_heavy_library(tmp_path: Path) -> None:
    assert _heavy_modules_after("import fleet.cli", tmp_path) == []


@pytest.mark.parametrize("argv", [["--help"], ["registry", "list"], ["registry", "--help"], ["--version"]])
def test_help_and_registry_verbs_load_no_heavy_library(tmp_path: Path, argv: list[str]) -> None:
    code = ("from typer.testing import CliRunner\nfrom fleet.cli import app\n"
            f"result = CliRunner().invoke(app, {argv!r}, prog_name='fleet')\n"
            "assert result.exit_code == 0, result.output")
    assert _heavy_modules_after(code, tmp_path) == []


def test_fleet_help_lists_every_verb_with_its_summary() -> None:
    result = runner.invoke(app, ["--help"], prog_name="fleet")
    text = " ".join(result.output.replace("│", " ").split())
    assert result.exit_code == 0
    for name, verb in FleetGroup.verbs.items():
        assert f"{name} {verb.summary}" in text


def test_each_summary_is_what_the_verb_itself_says() -> None:
    from fleet.lazy import load_verb

    for name, verb in FleetGroup.verbs.items():
        command = load_verb(name, verb)
        assert " ".join((command.help or "").split()).startswith(verb.summary), name


@pytest.mark.parametrize("argv", [["--help"], ["evaluate", "--help"], ["sim", "unit", "--help"],
                                  ["registry", "publish", "--help"], ["experiment", "transfer", "--help"]])
def test_help_pages_show_click_types_not_python_types(argv: list[str]) -> None:
    result = runner.invoke(app, argv, prog_name="fleet")
    assert result.exit_code == 0, result.output
    assert re.search(r"<(list\[|bool|str|int|float|Path)", result.output) is None, result.output
    assert "--help" in result.output


def test_verb_help_still_shows_its_options() -> None:
    result = runner.invoke(app, ["evaluate", "--help"], prog_name="fleet")
    for option in ("--model", "--threshold", "--cf-ms", "--grace-ms", "--json"):
        assert option in result.output
    assert "FLOAT" in result.output and "PATH" in result.output


def test_version_prints_the_package_version() -> None:
    result = runner.invoke(app, ["--version"], prog_name="fleet")
    assert result.exit_code == 0
    assert result.output == f"fleet {package_version()}\n"
    assert re.fullmatch(r"\d+\.\d+\.\d+.*", package_version())


def test_shell_completion_script_and_verb_names() -> None:
    script = runner.invoke(app, ["--show-completion", "bash"], prog_name="fleet")
    assert script.exit_code == 0 and "_FLEET_COMPLETE=complete_bash" in script.output
    env = {"_FLEET_COMPLETE": "complete_bash", "COMP_WORDS": "fleet reg", "COMP_CWORD": "1"}
    completed = runner.invoke(app, [], prog_name="fleet", env=env)
    assert completed.output.split() == ["registry"]


def test_experiments_write_under_runs_by_default_not_the_committed_docs() -> None:
    result = runner.invoke(app, ["experiment", "structure", "--help"], prog_name="fleet")
    text = " ".join(result.output.replace("│", " ").split())
    assert "[default: runs/experiments/tables]" in text
    transfer = runner.invoke(app, ["experiment", "transfer", "--help"], prog_name="fleet")
    assert "[default: runs/transfer/tables]" in " ".join(transfer.output.replace("│", " ").split())


def test_the_readme_lists_every_experiment_verb() -> None:
    from fleet.commands.experiment import experiment_app
    from fleet.lazy import load_verb

    readme = (ROOT / "README.md").read_text()
    listed = re.search(r"`fleet experiment \{([^}]*)\}", readme)
    assert listed is not None
    names = set(listed.group(1).split(",")) | set(re.findall(r"`fleet experiment (\w+) ", readme))
    group = load_verb("experiment", FleetGroup.verbs["experiment"])
    assert set(group.commands) == names
    assert experiment_app.info.help.startswith(FleetGroup.verbs["experiment"].summary)
