"""`fleet import` and `fleet inspect` through the real typer app."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from fleet.cli import app
from pipelines.data.recording import read_recording

runner = CliRunner()


def test_import_then_inspect(tmp_path, csv_log, map_file):
    out = tmp_path / "rec.parquet"
    result = runner.invoke(app, ["import", "--map", str(map_file), "--urdf", "ur5", str(csv_log), str(out),
                                 "--serial", "SN-CLI"])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and "300 samples" in result.output
    assert read_recording(out).header.serial == "SN-CLI"
    shown = runner.invoke(app, ["inspect", str(out), "--json"])
    assert shown.exit_code == 0, shown.output
    payload = json.loads(shown.stdout)
    assert payload["header"]["source"] == "import" and payload["header"]["serial"] == "SN-CLI"
    assert payload["summary"]["samples"] == 300 and len(payload["summary"]["joints"]) == 6
    assert payload["summary"]["events"] == 2
    table = runner.invoke(app, ["inspect", str(out)])
    assert table.exit_code == 0 and "SN-CLI" in table.output and "per joint" in table.output


def test_import_error_is_one_clear_line(tmp_path, csv_log, logkit):
    bad_map = logkit.write_map(tmp_path / "bad.toml", {'angle_unit = "rad"': 'angle_unit = "grad"'})
    result = runner.invoke(app, ["import", "--map", str(bad_map), "--urdf", "ur5", str(csv_log),
                                 str(tmp_path / "rec.parquet")])
    assert result.exit_code == 2
    assert "signals.angle_unit" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "rec.parquet").exists()


def test_import_bad_urdf_and_inspect_bad_file(tmp_path, csv_log, map_file):
    result = runner.invoke(app, ["import", "--map", str(map_file), "--urdf", str(tmp_path / "none.urdf"),
                                 str(csv_log), str(tmp_path / "rec.parquet")])
    assert result.exit_code == 2 and "no URDF" in result.output
    (tmp_path / "junk.parquet").write_text("hello")
    shown = runner.invoke(app, ["inspect", str(tmp_path / "junk.parquet")])
    assert shown.exit_code == 2 and "not a readable Parquet recording" in shown.output
