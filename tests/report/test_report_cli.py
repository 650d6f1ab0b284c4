import json
import os
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from fleet.cli import app
from pipelines.report.model import read_report
from pipelines.report.verdict import write_verdict

REPO = Path(__file__).resolve().parents[2]


def test_fleet_report_rebuilds_a_units_report_and_the_index(unit_verdicts, tmp_path):
    home = tmp_path / "home"
    for verdict in unit_verdicts.values():
        write_verdict(home, verdict)
    runner = CliRunner()
    done = runner.invoke(app, ["report", "--serial", "TGT-4", "--home", str(home)])
    assert done.exit_code == 0, done.output
    folder = home / "units" / "TGT-4" / "report"
    assert done.output.splitlines() == [f"report: {folder / 'report.html'}", f"index:  {home / 'units' / 'index.html'}"]
    report = read_report(folder / "report.json")
    assert report.headline.outcome == "rejected" and report.unit.serial == "TGT-4"
    assert not list(folder.glob(".*.tmp"))
    index = (home / "units" / "index.html").read_text()
    assert 'href="TGT-4/report/report.html"' in index and "TGT-3" in index  # TGT-3: listed from its verdict
    other = runner.invoke(app, ["report", "--serial", "TGT-3", "--home", str(home), "--out", str(tmp_path / "out")])
    assert other.exit_code == 0 and (tmp_path / "out" / "report.html").is_file()
    listed = runner.invoke(app, ["report", "index", "--home", str(home)])
    assert listed.exit_code == 0 and listed.output.strip() == f"index: {home / 'units' / 'index.html'} (3 unit(s))"


def test_fleet_report_refuses_a_missing_or_unknown_verdict_clearly(unit_verdicts, tmp_path):
    home = tmp_path / "home"
    runner = CliRunner()
    missing = runner.invoke(app, ["report", "--serial", "NOPE-1", "--home", str(home)])
    assert missing.exit_code == 2 and "NOPE-1/verdict.json: no unit verdict there" in missing.output
    path = write_verdict(home, unit_verdicts["TGT-3"])
    path.write_text(json.dumps(json.loads(path.read_text()) | {"schema_version": 9}))
    old = runner.invoke(app, ["report", "--serial", "TGT-3", "--home", str(home)])
    assert old.exit_code == 2 and "unit verdict schema_version 9 is not supported (this version reads 1)" in old.output
    assert not (home / "units" / "TGT-3" / "report").exists()
    none = runner.invoke(app, ["report", "--home", str(home)])
    assert none.exit_code == 2 and "fleet report index" in none.output


def test_the_report_command_runs_as_a_process_from_fleet_home(unit_verdicts, tmp_path):
    home = tmp_path / "home"
    write_verdict(home, unit_verdicts["TGT-9"])
    env = {**os.environ, "FLEET_HOME": str(home), "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-m", "fleet.cli", "report", "--serial", "TGT-9"], env=env,
                          capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    assert read_report(home / "units" / "TGT-9" / "report" / "report.json").headline.health_flagged
