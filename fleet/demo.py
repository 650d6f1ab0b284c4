"""`make demo`: the whole Cobot Fleet path on one machine with the embedded defaults.

Simulates two source units and one target (the digital twin), trains a baseline MNN on the sources,
publishes it to a local registry, fine-tunes it on the target's free-motion upload with the data
mixture, checks the (demo) acceptance gates, and publishes the signed unit model as a candidate.
Everything lands under runs/demo (or DIR): recordings, models, the job folder and the registry.

    python -m fleet.demo [DIR]
"""

from __future__ import annotations

import shutil
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import torch
from rich.console import Console

from fleet.publish import publish_baseline, publish_unit_model
from pipelines.data.recording import read_recording
from pipelines.export import export_detector
from pipelines.jobs.finetune_job import FinetuneJobSpec, FinetuneResult, run_finetune_job
from pipelines.sim.fleet import load_fleet_config, read_manifest, run_fleet
from pipelines.train import train_detector
from registry.api import Registry

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
console = Console()


def _files(data: Path, role: str, split: str, scenario: str | None = None) -> list[Path]:
    return [data / r["path"] for r in read_manifest(data)["recordings"]
            if r["role"] == role and r["split"] == split and (scenario is None or r["scenario"] == scenario)]


def simulate(root: Path) -> Path:
    """Simulate the demo fleet (skipped when its manifest is already there)."""
    data = root / "fleet"
    if not (data / "manifest.json").exists():
        run_fleet(load_fleet_config(DEPLOY / "fleet_demo.toml"), data, workers=2,
                  on_done=lambda e: console.print(f"  simulated {e['path']}: {e['duration_s']:.0f} s, "
                                                  f"{e['collision_events']} collisions", highlight=False))
    return data


def baseline(root: Path, data: Path, reg: Registry) -> Path:
    """Train the baseline MNN on both source units and publish it as mnn-ur5@production."""
    out = root / "baseline"
    files = _files(data, "source", "train")
    detector = train_detector("mnn", "ver4", files, out_dir=out, seed=0, num_threads=1)
    recs = [read_recording(p) for p in files[:2]]
    onnx = export_detector(detector, out / "model.onnx", recs, model_version="baseline", threshold=0.99, cf_ms=3,
                           training_data_sha256=[])
    manifest = publish_baseline(reg, onnx, out, name="mnn-ur5", actor="demo", training_data_sha256=[],
                                model_version="baseline", threshold=0.99, alias="production",
                                reason="demo baseline")
    console.print(f"  baseline mnn-ur5:{manifest.version} published and promoted to production", highlight=False)
    return out


def finetune(root: Path, data: Path, base: Path, reg: Registry) -> tuple[FinetuneJobSpec, FinetuneResult]:
    """Fine-tune for the target unit, gate it, and publish the signed model as unit/SN@candidate."""
    spec = FinetuneJobSpec(baseline=base, target=_files(data, "target", "upload"),
                           source_collisions=_files(data, "source", "pool", "collision_session"),
                           out=root / "job", gates=DEPLOY / "gates_demo.toml", holdout_minutes=4.0, max_epochs=15)
    result = run_finetune_job(spec)
    console.print(f"  {result.verdict.summary()}", highlight=False)
    for check in result.verdict.checks:
        shown = "–" if check.measured is None else f"{check.measured:.3g}"
        bound = "" if check.bound is None else f" (95 % bound {check.bound:.3g})"
        console.print(f"    {check.name:36s} {shown}{bound} {check.comparison} {check.limit:g}  "
                      f"{'pass' if check.passed else 'FAIL'}", highlight=False)
    if not result.accepted or result.model_path is None:
        console.print("  no model published: a model that fails its gates is never released", highlight=False)
        return spec, result
    manifest = publish_unit_model(reg, result, spec, baseline_ref="mnn-ur5@production", actor="demo")
    report = reg.verify()
    key = manifest.signature.key_id if manifest.signature else "-"
    console.print(f"  {manifest.ref} signed (key {key}) and set as candidate; "
                  f"registry verify: {report.checked} models, "
                  f"{'ok' if report.ok else report.problems}", highlight=False)
    return spec, result


def report(home: Path, spec: FinetuneJobSpec, result: FinetuneResult, started: datetime) -> Path:
    """Write the unit's verdict as a station would, its acceptance report and the line's index; return the index."""
    from fleet.commands.report import write_unit_reports
    from pipelines.report.verdict import ModelRef, UnitVerdict, write_verdict

    header = read_recording(spec.target[0]).header
    model = None
    if result.model_path is not None:
        with Registry.open_home(home) as reg:
            m = reg.resolve(f"unit/{header.serial}@candidate")
        model = ModelRef(name=m.name, version=m.version, sha256=m.artifact.sha256,
                         parent=f"{m.parent.name}:{m.parent.version}" if m.parent else None)
    verdict = UnitVerdict(serial=header.serial, robot_model=header.robot_model, tool_kg=header.tool_mass_kg,
                          station="demo", started_at=started, finished_at=datetime.now(UTC),
                          outcome="accepted" if result.accepted else "rejected", exit_code=0 if result.accepted else 1,
                          reasons=[] if result.accepted else [result.verdict.summary()], job_dir=spec.out.resolve(),
                          model=model)
    write_verdict(home, verdict)
    html, index = write_unit_reports(home, header.serial)
    console.print(f"  acceptance report of {header.serial}: {html}", highlight=False)
    return index


def main(argv: list[str]) -> None:
    """Run the demo into runs/demo or the folder given as the only argument."""
    torch.set_num_threads(1)
    root = Path(argv[0]) if argv else Path("runs/demo")
    for stale in ("job", "baseline", "home"):
        shutil.rmtree(root / stale, ignore_errors=True)
    started, started_at = time.perf_counter(), datetime.now(UTC)
    console.rule("1. digital twin: two source units and one target")
    data = simulate(root)
    with Registry.open_home(root / "home") as reg:
        reg.keygen(actor="demo")
        console.rule("2. baseline MNN on the source units")
        base = baseline(root, data, reg)
        console.rule("3. fine-tune for the target unit: data mixture, gates, signed ONNX")
        spec, result = finetune(root, data, base, reg)
    console.rule("4. acceptance report and the index of the line")
    index = report(root / "home", spec, result, started_at)
    elapsed = time.perf_counter() - started
    console.rule(f"done in {elapsed:.0f} s; inspect with: fleet registry list --home {root / 'home'}")
    console.print(f"index of the line: {index}", highlight=False)


if __name__ == "__main__":
    main(sys.argv[1:])
