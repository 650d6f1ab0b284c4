"""Fine-tune job wall time: a 1-hour 1 kHz target upload on disk → gated, exported ONNX (budget ≤ 120 s).

Uses the twin fleet of pipelines/sim/fleets/transfer.toml (simulate it first:
`fleet sim fleet --config pipelines/sim/fleets/transfer.toml --out data/transfer --workers 2`) and a
baseline directory (`fleet train ... --out runs/baseline_2src`). Prints the job's wall time with
the time to merely read the same recordings measured in this process, and the gate verdict.

    .venv/bin/python benchmarks/bench_finetune.py [--data data/transfer] [--baseline runs/baseline_2src]
        [--collision-ratio 0.025|auto]

With 'auto' the job runs one fine-tuning per ratio the line search tries, so its wall time is about
that many times the fixed-ratio job's: the line reports how many it ran. The schedule defaults to
the job's (FINETUNE_DEFAULTS); `--batch-size 512 --lr 2e-4 --threads 1` is the one before it.

A job exports model.onnx (then checks torch parity and re-scores the target holdout with
onnxruntime) only when the gates pass; a rejected job stops at its verdict. The budget is for the
whole path, so `--gates benchmarks/gates_open.toml` (detection and false-alarm limits no model
fails; for timing, never for a release) makes the job take it: the same seed trains the same
model, and the line says whether the time includes the export.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from pipelines.data.recording import read_recording
from pipelines.jobs.finetune_job import FinetuneJobSpec, run_finetune_job
from pipelines.sim.fleet import read_manifest
from pipelines.train.config import FINETUNE_DEFAULTS

BUDGET_S = 120.0


def files(data: Path, serial_role: str, split: str, scenario: str) -> list[Path]:
    """Recording paths of the fleet manifest for one role, split and scenario, in manifest order."""
    manifest = read_manifest(data)
    return [data / r["path"] for r in manifest["recordings"]
            if r["role"] == serial_role and r["split"] == split and r["scenario"] == scenario]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/transfer"))
    parser.add_argument("--baseline", type=Path, default=Path("runs/baseline_2src"))
    parser.add_argument("--epochs", type=int, default=FINETUNE_DEFAULTS["max_epochs"])
    parser.add_argument("--collision-ratio", default="0.025", help="a ratio, or 'auto' for the line search")
    parser.add_argument("--batch-size", type=int, default=FINETUNE_DEFAULTS["batch_size"])
    parser.add_argument("--lr", type=float, default=FINETUNE_DEFAULTS["lr"])
    parser.add_argument("--threads", type=int, default=FINETUNE_DEFAULTS["num_threads"], help="fine-tuning threads")
    parser.add_argument("--gates", type=Path, default=None, help="gate file (default: the job's default gates)")
    args = parser.parse_args()
    ratio = args.collision_ratio if args.collision_ratio == "auto" else float(args.collision_ratio)
    upload = files(args.data, "target", "upload", "free_motion")
    # the pool the baseline never trained on (the gates refuse its training collisions as evidence)
    sources = files(args.data, "source", "pool", "collision_session") or files(args.data, "source", "train",
                                                                            "collision_session")
    t0 = time.perf_counter()
    minutes = sum(read_recording(p).duration_s for p in upload) / 60
    for p in sources:
        read_recording(p)
    read_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        spec = FinetuneJobSpec(baseline=args.baseline, target=upload, source_collisions=sources,
                               out=Path(tmp) / "job", max_epochs=args.epochs, batch_size=args.batch_size,
                               lr=args.lr, threads=args.threads, collision_ratio=ratio, gates=args.gates)
        t0 = time.perf_counter()
        result = run_finetune_job(spec)
        job_s = time.perf_counter() - t0
        artifact = (f"exported model.onnx ({result.model_path.stat().st_size / 1024:.0f} KiB, parity and ONNX "
                    "holdout re-scoring included)") if result.model_path else "no export (the gates rejected it)"
    print(f"target upload {minutes:.1f} min at 1 kHz in {len(upload)} files, {len(sources)} source collision files; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"reading all inputs once: {read_s:6.1f} s")
    tried = ", ".join(f"{t.collision_ratio:g}" for t in result.tries)
    print(f"fine-tune job ({args.epochs} epochs of batch {args.batch_size}, lr {args.lr:g}, {args.threads} "
          f"thread(s); r_col {args.collision_ratio}; {len(result.tries)} "
          f"training run(s) at r_col {tried}, chose {result.collision_ratio:g}): {job_s:6.1f} s = "
          f"{job_s / read_s:.1f}x the read time, {job_s / BUDGET_S:.2f}x the {BUDGET_S:g} s budget "
          f"({'met' if job_s <= BUDGET_S else 'NOT met'}); {artifact}")
    print(f"verdict: {result.verdict.summary()}")


if __name__ == "__main__":
    main()
