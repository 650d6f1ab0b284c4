"""From `fleet finetune` (accepted) to publish -> promote -> verify -> export -> evaluate the shipped
artifact, every step through the CLI as a separate process, as the EOL station and the quality
engineer run it (issue 16)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from transfer_helpers import LENIENT_GATES, publish_fixture_baseline, write_gates

from registry.api import Registry
from registry.maintenance import verify_export

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.e2e


def fleet(*args: str, code: int = 0) -> subprocess.CompletedProcess[str]:
    """Run `python -m fleet.cli ARGS` from this checkout; assert its exit code."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "COLUMNS": "200"}
    env.pop("FLEET_HOME", None)
    done = subprocess.run([sys.executable, "-m", "fleet.cli", *args], capture_output=True, text=True, env=env,
                          cwd=REPO, timeout=300, check=False)
    assert done.returncode == code, f"fleet {' '.join(args)}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done


def _finetune(data, out: Path, gates: Path, home: Path) -> list[str]:
    args = ["finetune", "--baseline", str(data.baseline_dir), "--out", str(out), "--holdout-minutes", "1",
            "--max-epochs", "1", "--batch-size", "64", "--threads", "1", "--gates", str(gates), "--publish",
            "--collision-ratio", "0.025",
            "--baseline-ref", "mnn-ur5@production", "--home", str(home), "--actor", "eol-station-3"]
    args += [x for p in data.target_upload for x in ("--target", str(p))]
    return args + [x for p in data.source_pool for x in ("--source-collisions", str(p))]


def test_an_accepted_unit_model_goes_from_finetune_to_a_verified_export(transfer_data, tmp_path: Path) -> None:
    home = tmp_path / "home"
    fleet("registry", "keygen", "--home", str(home), "--actor", "qe")
    with Registry.open_home(home) as reg:
        publish_fixture_baseline(reg, transfer_data.baseline_dir, transfer_data.source_collisions, tmp_path)

    job = fleet(*_finetune(transfer_data, tmp_path / "job", write_gates(tmp_path, LENIENT_GATES), home))
    assert "published unit/TGT-3:1" in job.stdout and "alias candidate" in job.stdout

    shown = json.loads(fleet("registry", "show", "unit/TGT-3@candidate", "--json", "--home", str(home)).stdout)
    manifest = shown["manifest"]
    assert manifest["parent"] == {"name": "mnn-ur5", "version": 1} and manifest["gate"]["accepted"] is True
    extra = json.loads((tmp_path / "job" / "manifest_extra.json").read_text())
    assert extra["parent"] == {"name": "mnn-ur5", "version": 1}
    assert [d["name"] for d in manifest["datasets"]] == [d["name"] for d in extra["datasets"]]

    moved = fleet("registry", "promote", "unit/TGT-3:1", "production", "--reason", "passed gates on the line",
                  "--actor", "alice", "--home", str(home))
    assert "unit/TGT-3@production: — -> 1 (set_alias by alice" in moved.stdout
    verified = fleet("registry", "verify", "--home", str(home))
    assert "OK: 2 model version(s) verified" in verified.stdout and "audit log: 6 event(s)" in verified.stdout
    exported = fleet("registry", "export", "unit/TGT-3@production", str(tmp_path / "out"), "--json",
                     "--home", str(home))
    assert "warning" not in exported.stderr
    files = json.loads(exported.stdout)
    assert verify_export(Path(files["artifact"]), Path(files["manifest"]), Path(files["public_key"])).ref == \
        "unit/TGT-3:1"
    assert Path(files["artifact"]).read_bytes() == (tmp_path / "job" / "model.onnx").read_bytes()

    holdout = [str(p) for p in transfer_data.source_pool]
    shipped = fleet("evaluate", *holdout, "--model", "unit/TGT-3@production", "--home", str(home),
                    "--json", str(tmp_path / "shipped.json"))
    local = fleet("evaluate", *holdout, "--model", str(tmp_path / "job" / "model.onnx"),
                  "--json", str(tmp_path / "local.json"))
    assert shipped.stdout == local.stdout
    report = json.loads((tmp_path / "shipped.json").read_text())
    assert report["events"] > 0 and report == json.loads((tmp_path / "local.json").read_text())


def test_fleet_train_exports_and_publishes_a_baseline(transfer_data, tmp_path: Path) -> None:
    home = tmp_path / "home"
    fleet("registry", "keygen", "--home", str(home))
    data = [x for p in transfer_data.source_collisions[:2] for x in ("--data", str(p))]
    trained = fleet("train", *data, "--out", str(tmp_path / "base"), "--max-epochs", "1", "--threads", "1",
                    "--publish", "mnn-ur5", "--alias", "production", "--home", str(home), "--actor", "trainer")
    assert "published mnn-ur5:1" in trained.stdout and (tmp_path / "base" / "model.onnx").is_file()
    shown = json.loads(fleet("registry", "show", "mnn-ur5@production", "--json", "--home", str(home)).stdout)
    assert shown["manifest"]["contract"]["feature_version"] == "ver4"
    assert len(shown["manifest"]["datasets"]) == 2
    fleet("registry", "verify", "--home", str(home))
