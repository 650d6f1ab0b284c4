"""`make demo`: the fleet over Zenoh on one machine with the embedded defaults (loopback peers, SQLite).

Simulates the source units' collision sessions that their baseline never saw (the digital twin),
publishes the baseline they trained once (deploy/baselines/mnn-ur5-twin) to a local registry, starts
`fleet service run`, then runs three EOL stations at once against it (`fleet station run`, one unit
with a defective joint 2): each unit's free motion goes up over Zenoh, the service fine-tunes, gates,
signs and offers the model, the unit installs it and the station verifies it on the unit and writes
its verdict. Ends with the registry listing and each unit's verdict. Durations are the full-scale
ones (60 min upload) times `--scale`; the run prints what full scale would take.

    python -m fleet.demo [DIR] [--scale=0.5]
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import torch
from rich.console import Console

from fleet.demo_fleet import run_stations, seed_fleet_health, start_service, summarize, write_config
from fleet.publish import publish_baseline
from pipelines.data.recording import read_recording
from pipelines.export import export_detector
from pipelines.models import NeuralDetector, load_detector
from pipelines.sim.fleet import load_fleet_config, read_manifest, run_fleet
from registry.api import Registry

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
FLEETS = Path(__file__).resolve().parent.parent / "pipelines" / "sim" / "fleets"
REPO = Path(__file__).resolve().parent.parent
#: The source units' baseline, trained once (its README gives the command).
BASELINE = REPO / "deploy" / "baselines" / "mnn-ur5-twin"
console = Console()


def _files(data: Path, role: str, split: str, scenario: str | None = None) -> list[Path]:
    return [data / r["path"] for r in read_manifest(data)["recordings"]
            if r["role"] == role and r["split"] == split and (scenario is None or r["scenario"] == scenario)]


def _bare_arm_free_motion(data: Path) -> list[Path]:
    """The fleet's free motion without a tool: the reference the new units' friction is held against
    (friction depends on the load, so units are compared at the tool they are inspected with)."""
    return [data / r["path"] for r in read_manifest(data)["recordings"]
            if r["scenario"] == "free_motion" and r["tool_kg"] == 0.0]


def simulate(root: Path) -> Path:
    """Simulate the demo fleet (skipped when a manifest of the same fleet config is already there)."""
    data = root / "fleet"
    config = load_fleet_config(FLEETS / "demo.toml")
    if not (data / "manifest.json").exists() or read_manifest(data)["fleet"] != config.model_dump(mode="json"):
        shutil.rmtree(data, ignore_errors=True)
        run_fleet(config, data, workers=2,
                  on_done=lambda e: console.print(f"  simulated {e['path']}: {e['duration_s']:.0f} s, "
                                                  f"{e['collision_events']} collisions", highlight=False))
    return data


def baseline(root: Path, data: Path, reg: Registry) -> Path:
    """Publish the source units' committed baseline MNN (deploy/baselines) as mnn-ur5@production."""
    out = root / "baseline"
    shutil.rmtree(out, ignore_errors=True)
    shutil.copytree(BASELINE, out, ignore=shutil.ignore_patterns("README.md"))
    detector = load_detector(out)
    assert isinstance(detector, NeuralDetector)
    hashes = [d["content_sha256"] for d in json.loads((out / "train_config.json").read_text())["data"]]
    recs = [read_recording(p) for p in _files(data, "source", "pool", "collision_session")[:2]]
    onnx = export_detector(detector, out / "model.onnx", recs, model_version="baseline", threshold=0.99, cf_ms=3,
                           training_data_sha256=hashes)
    manifest = publish_baseline(reg, onnx, out, name="mnn-ur5", actor="demo", training_data_sha256=hashes,
                                model_version="baseline", threshold=0.99, alias="production",
                                reason="demo baseline")
    console.print(f"  baseline mnn-ur5:{manifest.version} ({BASELINE.relative_to(REPO)}, trained on "
                  f"{len(hashes)} source recordings) published and promoted to production", highlight=False)
    return out


def main(argv: list[str]) -> None:
    """Run the demo into runs/demo (or DIR) at `--scale` of the full-scale durations."""
    torch.set_num_threads(1)
    args = [a for a in argv if not a.startswith("--scale")]
    scale = float(next((a.split("=", 1)[1] for a in argv if a.startswith("--scale=")), 0.5))
    root = Path(args[0]) if args else Path("runs/demo")
    for stale in ("job", "home", "stations"):
        shutil.rmtree(root / stale, ignore_errors=True)
    started = time.perf_counter()
    console.rule("1. digital twin: the source units")
    data = simulate(root)
    home = root / "home"
    with Registry.open_home(home) as reg:
        reg.keygen(actor="demo")
        console.rule("2. the source units' baseline MNN")
        base = baseline(root, data, reg)
    seed_fleet_health(home, _bare_arm_free_motion(data))
    config = write_config(root, home, base, _files(data, "source", "pool", "collision_session"),
                          DEPLOY / "gates_demo.toml", scale)
    console.rule(f"3. fleet service and three EOL stations at once (scale {scale:g} of a 60-minute upload)")
    service, endpoint = start_service(root, config)
    try:
        results = run_stations(root, home, endpoint, scale, console)
    finally:
        service.terminate()
        service.wait(30)
    console.rule("4. registry and verdicts")
    summarize(home, results, scale, time.perf_counter() - started, console)


if __name__ == "__main__":
    main(sys.argv[1:])
