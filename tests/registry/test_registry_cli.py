"""`fleet registry …` end to end on a temporary registry: from --help to rollback, tables and JSON."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from blob_backends import overwrite_blob_in
from typer.testing import CliRunner

from registry.api import default_actor
from registry.cli import EXIT_ERROR, EXIT_VERIFY_FAILED, registry_app
from registry.manifest import ManifestExtra

Onnx = Callable[..., bytes]


class Cli:
    """Runs `fleet registry --home HOME …` in-process."""

    def __init__(self, home: Path) -> None:
        self.home = home
        self.runner = CliRunner()

    def __call__(self, *args: str, code: int = 0) -> Any:
        result = self.runner.invoke(registry_app, ["--home", str(self.home), *args])
        assert result.exit_code == code, f"{args}: exit {result.exit_code}\n{result.stdout}\n{result.stderr}"
        return result

    def json(self, *args: str, code: int = 0) -> Any:
        return json.loads(self(*args, "--json", code=code).stdout)


@pytest.fixture
def cli(registry_home: Path) -> Cli:
    return Cli(registry_home)


def _files(tmp_path: Path, onnx_bytes: Onnx, training_extra: Callable[..., ManifestExtra]) -> dict[str, Path]:
    paths = {}
    runs = [(0.025, 12.7, None), (0.1, 10.1, None), (0.025, 13.0, ("mnn-ur5", 1))]
    for i, (r_col, dd, parent) in enumerate(runs):
        (tmp_path / f"m{i}.onnx").write_bytes(onnx_bytes(i))
        extra = training_extra(r_col, dd, parent=parent)
        (tmp_path / f"extra{i}.json").write_text(extra.model_dump_json(exclude_none=True))
        paths[f"m{i}"], paths[f"extra{i}"] = tmp_path / f"m{i}.onnx", tmp_path / f"extra{i}.json"
    return paths


def test_end_to_end_from_help_to_rollback(cli: Cli, tmp_path: Path, onnx_bytes: Onnx,
                                          training_extra: Callable[..., ManifestExtra]) -> None:
    files = _files(tmp_path, onnx_bytes, training_extra)
    help_text = cli("--help").stdout
    for command in ("keygen", "publish", "list", "show", "diff", "promote", "rollback", "verify", "history",
                    "export", "gc"):
        assert command in help_text
    key = cli.json("keygen")
    assert len(key["key_id"]) == 16 and Path(key["public_key"]).is_file()

    v1 = cli.json("publish", str(files["m0"]), "--name", "mnn-ur5", "--kind", "baseline",
                  "--manifest", str(files["extra0"]), "--actor", "trainer")
    v2 = cli.json("publish", str(files["m1"]), "--name", "mnn-ur5", "--kind", "baseline",
                  "--manifest", str(files["extra1"]))
    unit = cli.json("publish", str(files["m2"]), "--name", "unit/UR5-0042", "--kind", "unit",
                    "--serial", "UR5-0042", "--manifest", str(files["extra2"]))
    assert (v1["version"], v2["version"], unit["version"]) == (1, 2, 1)
    assert unit["parent"] == {"name": "mnn-ur5", "version": 1} and v1["metrics"]["dd_mean_ms"] == 12.7
    (tmp_path / "m3.onnx").write_bytes(onnx_bytes(3))
    assert "Published mnn-ur5:3" in cli("publish", str(tmp_path / "m3.onnx"), "--name", "mnn-ur5", "--kind",
                                        "baseline").stdout

    listed = cli.json("list")
    assert [(m["name"], m["version"]) for m in listed] == [("mnn-ur5", 1), ("mnn-ur5", 2), ("mnn-ur5", 3),
                                                           ("unit/UR5-0042", 1)]
    assert "unit/UR5-0042" in cli("list", "unit/").stdout

    shown = cli.json("show", "unit/UR5-0042")
    assert shown["ref"] == "unit/UR5-0042:1" and shown["manifest"]["serial"] == "UR5-0042"
    table = cli("show", "mnn-ur5:1").stdout
    assert "Metrics" in table and "dd_mean_ms" in table and "target-free-motion" in table

    moved = cli.json("promote", "mnn-ur5:1", "production", "--reason", "first release", "--actor", "alice")
    assert (moved["from_version"], moved["to_version"], moved["actor"]) == (None, 1, "alice")
    assert "mnn-ur5@production: 1 -> 2" in cli("promote", "mnn-ur5:2", "production", "-m", "lower DD").stdout

    diff = cli.json("diff", "mnn-ur5:1", "mnn-ur5@production")
    changed = {(e["section"], e["key"]): (e["a"], e["b"]) for e in diff["entries"]}
    assert changed[("hyperparameters", "r_col")] == (0.025, 0.1)
    assert changed[("metrics", "dd_mean_ms")] == (12.7, 10.1)
    assert "r_col" in cli("diff", "mnn-ur5:1", "mnn-ur5:2").stdout

    rolled = cli.json("rollback", "mnn-ur5@production", "--reason", "FPn too high on SN12", "--actor", "bob")
    assert (rolled["action"], rolled["from_version"], rolled["to_version"]) == ("rollback", 2, 1)
    assert cli.json("show", "mnn-ur5@production")["ref"] == "mnn-ur5:1"
    history = cli.json("history", "mnn-ur5@production")
    assert [(e["actor"], e["action"], e["to_version"], e["reason"]) for e in history] == [
        ("alice", "set_alias", 1, "first release"), (default_actor(), "set_alias", 2, "lower DD"),
        ("bob", "rollback", 1, "FPn too high on SN12")]
    assert "rollback" in cli("history", "mnn-ur5@production").stdout

    assert cli.json("verify") == {"checked": 4, "problems": [], "events": 8, "unchained_events": 0, "ok": True}
    assert "OK: 4 model version(s) verified" in cli("verify").stdout
    exported = cli.json("export", "unit/UR5-0042:1", str(tmp_path / "out"))
    assert Path(exported["artifact"]).read_bytes() == onnx_bytes(2)
    assert cli.json("gc") == {"dry_run": False, "removed": [], "bytes_freed": 0, "kept": 4, "temp_removed": 0}


def test_a_tampered_blob_fails_verify_with_exit_code_3(cli: Cli, tmp_path: Path, onnx_bytes: Onnx) -> None:
    (tmp_path / "m.onnx").write_bytes(onnx_bytes(0))
    cli("keygen")
    published = cli.json("publish", str(tmp_path / "m.onnx"), "--name", "mnn-ur5", "--kind", "baseline")
    digest = published["artifact"]["sha256"]
    overwrite_blob_in(cli.home, digest, b"not the model")
    report = cli.json("verify", code=EXIT_VERIFY_FAILED)
    assert report["ok"] is False
    assert [(p["ref"], p["what"]) for p in report["problems"]] == [("mnn-ur5:1", "blob")]
    assert "mnn-ur5:1" in cli("verify", code=EXIT_VERIFY_FAILED).stdout
    assert "altered" in cli("export", "mnn-ur5:1", str(tmp_path / "out"), code=EXIT_ERROR).stderr


def test_errors_are_one_line_messages_and_json_documents(cli: Cli, tmp_path: Path, onnx_bytes: Onnx) -> None:
    (tmp_path / "m.onnx").write_bytes(onnx_bytes(0))
    (tmp_path / "future.json").write_text(json.dumps({"schema_version": 3, "metrics": {}}))
    cli("keygen")
    assert "already exists" in cli("keygen", code=EXIT_ERROR).stderr
    refused = cli.json("publish", str(tmp_path / "m.onnx"), "--name", "mnn-ur5", "--kind", "baseline",
                       "--manifest", str(tmp_path / "future.json"), code=EXIT_ERROR)
    assert refused["ok"] is False and refused["error"]["type"] == "UnknownSchemaVersionError"
    assert "future.json: extra manifest has schema_version 3" in refused["error"]["message"]
    missing = cli("show", "mnn-ur5", code=EXIT_ERROR)
    assert missing.stderr.strip() == "error: no model named 'mnn-ur5' in the registry"
    assert missing.stdout == ""
    assert "expected NAME@ALIAS" in cli("rollback", "mnn-ur5", code=EXIT_ERROR).stderr
    assert "needs the unit's serial" in cli("publish", str(tmp_path / "m.onnx"), "--name", "unit/X",
                                            "--kind", "unit", code=EXIT_ERROR).stderr
    cli("publish", str(tmp_path / "nope.onnx"), "--name", "mnn-ur5", "--kind", "baseline", code=2)


def test_home_comes_from_fleet_home(tmp_path: Path) -> None:
    result = CliRunner().invoke(registry_app, ["keygen", "--json"], env={"FLEET_HOME": str(tmp_path / "h")})
    assert result.exit_code == 0, result.stderr
    assert Path(json.loads(result.stdout)["public_key"]).is_relative_to(tmp_path / "h" / "registry")


def test_schema_command_prints_the_json_schema() -> None:
    schema = json.loads(CliRunner().invoke(registry_app, ["schema"]).stdout)
    assert schema["title"] == "Manifest" and "artifact" in schema["required"]
    extra = json.loads(CliRunner().invoke(registry_app, ["schema", "--extra"]).stdout)
    assert extra["title"] == "ManifestExtra"


def test_fleet_cli_has_the_registry_group() -> None:
    from fleet.cli import app

    result = CliRunner().invoke(app, ["registry", "--help"])
    assert result.exit_code == 0 and "rollback" in result.stdout
