"""The runs behind the transfer experiments, each cached in the work folder under a content hash.

- Trained models (baselines, the specific-robot model): `pipelines.experiments.training.run_train_job`,
  folders named by configuration, seed, epochs and the sha256 of every training file.
- Test scores: one float32 .npy per (model weights, test recording), so a table is re-rendered or a
  model re-evaluated at another threshold without scoring again.
- Fine-tunings on the target's whole upload (`pipelines.train.finetune.finetune_network` with the
  per-epoch probe on the target's test set): the final detector and every probed epoch.
- Fine-tuning jobs (`pipelines.jobs.finetune_job.run_finetune_job`): the job folder plus the experiment's
  summary, written last (its presence marks the run complete).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipelines.atomic import write_text_atomic
from pipelines.data.recording import read_recording
from pipelines.experiments.spec import THRESHOLD
from pipelines.experiments.training import TrainJob, run_train_job
from pipelines.experiments.transfer_data import FleetFile, TestUnit
from pipelines.experiments.transfer_results import CurvePoint, Evaluated, FinetuneRun, JobRun
from pipelines.models.base import DETECTOR_FILE, load_detector
from pipelines.models.neural import SCALER_FILE, WEIGHTS_FILE, NeuralDetector
from pipelines.train.data import WindowSet
from pipelines.train.mixture import MixtureError, collision_windows, free_windows, mix

__all__ = ["FinetuneRequest", "JobRequest", "cached_scores", "model_key", "run_finetune", "run_job", "train_all"]

RUN_FILE = "experiment_run.json"
Log = Callable[[str], None]


def _digest(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]


def model_key(model_dir: Path) -> str:
    """Return a 16-hex key of a neural detector's weights and scaler (what its scores depend on)."""
    h = hashlib.sha256()
    for name in (WEIGHTS_FILE, SCALER_FILE):
        h.update((Path(model_dir) / name).read_bytes())
    return h.hexdigest()[:16]


def train_all(jobs: Sequence[TrainJob], workers: int, log: Log) -> None:
    """Train every job whose folder has no detector yet, `workers` processes at a time (spawned)."""
    todo = [j for j in jobs if not (Path(j.out_dir) / DETECTOR_FILE).is_file()]
    log(f"models: {len(jobs)} needed, {len(jobs) - len(todo)} cached, {len(todo)} to train")
    if workers <= 1 or len(todo) <= 1:
        for job in todo:
            run_train_job(job)
            log(f"trained {Path(job.out_dir).name}")
        return
    with ProcessPoolExecutor(max_workers=min(workers, len(todo)),
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(run_train_job, job): job for job in todo}
        for future in as_completed(futures):
            future.result()
            log(f"trained {Path(futures[future].out_dir).name}")


def cached_scores(work: Path, model_dir: Path, unit: TestUnit) -> list[np.ndarray]:
    """Return the model's 1 kHz collision probability per test recording of `unit`, scoring what is missing."""
    folder = Path(work) / "scores" / model_key(model_dir)
    detector = None
    out = []
    for file, recording in zip(unit.files, unit.recordings, strict=True):
        path = folder / f"{file.sha256[:16]}.npy"
        if not path.is_file():
            detector = detector or load_detector(model_dir)
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
            with os.fdopen(fd, "wb") as fh:
                np.save(fh, np.asarray(detector.score(recording), dtype=np.float32))
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        out.append(np.load(path))
    return out


def score_unit(detector: NeuralDetector, unit: TestUnit) -> list[np.ndarray]:
    """Return the detector's probabilities for every test recording of `unit` (no cache)."""
    return [detector.score(r) for r in unit.recordings]


def mixture_inputs(upload: Sequence[FleetFile], source_collisions: Sequence[FleetFile],
                   baseline: NeuralDetector) -> tuple[WindowSet, WindowSet]:
    """Return (target free windows of the whole upload, source collision windows), scaled as the baseline."""
    iv, scaler = baseline.input_version, baseline._scaler()
    free = [free_windows([read_recording(f.path)], iv, scaler) for f in upload]
    pool = []
    for f in source_collisions:
        try:
            pool.append(collision_windows([read_recording(f.path)], iv, scaler))
        except MixtureError:
            continue  # a part without any labelled collision window adds nothing to the pool
    if not pool:
        raise MixtureError("the source collision sessions hold no labelled collision window")
    return _concat(free), _concat(pool)


def _concat(sets: Sequence[WindowSet]) -> WindowSet:
    return WindowSet(torch.cat([s.windows for s in sets]), torch.cat([s.labels for s in sets]))


class FinetuneRequest:
    """One fine-tuning of the baseline on the whole upload at a collision ratio, and the epochs to probe."""

    def __init__(self, label: str, collision_ratio: float, seed: int, epochs: int, lr: float,
                 probe_epochs: set[int], batch: int) -> None:
        self.label, self.collision_ratio, self.seed = label, float(collision_ratio), int(seed)
        self.epochs, self.lr, self.batch = int(epochs), float(lr), int(batch)
        self.probe_epochs = {e for e in probe_epochs if 1 <= e <= epochs} | {self.epochs}

    def folder(self, work: Path, baseline_key: str, data_key: str) -> Path:
        """Return the cache folder of this fine-tuning (hash of baseline, data, ratio, seed, schedule)."""
        key = _digest({"baseline": baseline_key, "data": data_key, "r_col": self.collision_ratio,
                       "seed": self.seed, "epochs": self.epochs, "lr": self.lr, "batch": self.batch, "version": 2})
        return Path(work) / "finetune" / f"r{self.collision_ratio:g}-s{self.seed}-{key}"


def _cached_run(folder: Path, request: FinetuneRequest) -> FinetuneRun | None:
    path = folder / RUN_FILE
    if not path.is_file():
        return None
    run = FinetuneRun.model_validate_json(path.read_text())
    have = {p.epoch for p in run.points}
    return run.model_copy(update={"label": request.label}) if request.probe_epochs <= have else None


def run_finetune(request: FinetuneRequest, folder: Path, baseline: NeuralDetector,
                 inputs: Callable[[], tuple[WindowSet, WindowSet]], unit: TestUnit, direct: Evaluated,
                 upload_minutes: float, log: Log) -> FinetuneRun:
    """Fine-tune (or reuse the cached run), probing the target test set at the requested epochs.

    `inputs` returns (target free windows, source collision windows); it is only called when the run
    is not cached.
    """
    from pipelines.train.finetune import finetune_network

    cached = _cached_run(folder, request)
    if cached is not None:
        log(f"fine-tuning {request.label} (r_col {request.collision_ratio:g}, seed {request.seed}): cached")
        return cached
    free, pool = inputs()
    mixture = mix(free, pool if request.collision_ratio > 0 else None, request.collision_ratio, request.seed)
    probed: dict[int, Evaluated] = {}

    def probe(epoch: int, detector: NeuralDetector) -> dict[str, Any]:
        if epoch not in request.probe_epochs:
            return {}
        probed[epoch] = unit.evaluate(score_unit(detector, unit), THRESHOLD)
        m = probed[epoch]
        log(f"  {request.label} epoch {epoch}: DF {m.raw.missed}/{m.raw.events}, DD {m.raw.dd_mean_ms or 0:.1f} ms, "
            f"FPn/h {m.raw.fpn_per_hour or 0:.1f} (CF {m.cf.fpn_per_hour or 0:.1f})")
        return {"missed": m.raw.missed, "fpn_per_hour": m.raw.fpn_per_hour}

    tmp = folder.with_name(f".{folder.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        detector, _ = finetune_network(baseline, mixture, tmp / "train", seed=request.seed, probe=probe,
                                       max_epochs=request.epochs, lr=request.lr, batch_size=request.batch,
                                       num_threads=1)
        detector.save(tmp / "detector")
        n_free = len(free)
        run = FinetuneRun(label=request.label, collision_ratio=request.collision_ratio, seed=request.seed,
                          epochs=request.epochs, lr=request.lr, target_windows=n_free,
                          collision_windows=len(mixture) - n_free, upload_minutes=upload_minutes,
                          model=str(folder / "detector"),
                          points=[CurvePoint(epoch=0, evaluated=direct)]
                          + [CurvePoint(epoch=e, evaluated=probed[e]) for e in sorted(probed)])
        write_text_atomic(tmp / RUN_FILE, run.model_dump_json(indent=1))
        shutil.rmtree(folder, ignore_errors=True)
        os.replace(tmp, folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return run


class JobRequest:
    """One `run_finetune_job` of the experiment: collision ratio (or 'auto') and threshold calibration."""

    def __init__(self, label: str, collision_ratio: float | str, calibrate_threshold: bool, seed: int,
                 options: dict[str, Any]) -> None:
        self.label, self.collision_ratio, self.calibrate = label, collision_ratio, calibrate_threshold
        self.seed, self.options = int(seed), dict(options)

    def folder(self, work: Path, baseline_key: str, data_key: str) -> Path:
        """Return the job folder (hash of baseline, data, ratio, calibration, seed and job options).

        The options the experiment leaves at the job's defaults are part of the hash as the current
        code resolves them: a changed default (e.g. the line search's range) is a new job, not a hit.
        """
        key = _digest({"baseline": baseline_key, "data": data_key, "r_col": self.collision_ratio,
                       "calibrate": self.calibrate, "seed": self.seed, "options": self.options,
                       "defaults": _job_defaults(), "version": 2})
        tag = "auto" if self.collision_ratio == "auto" else f"r{float(self.collision_ratio):g}"
        return Path(work) / "jobs" / f"{tag}{'-cal' if self.calibrate else ''}-s{self.seed}-{key}"


def _job_defaults() -> dict[str, Any]:
    """Return every optional FinetuneJobSpec field at its current default, JSON-ready."""
    from pipelines.jobs.finetune_job import FinetuneJobSpec

    values = {name: field.get_default(call_default_factory=True)
              for name, field in FinetuneJobSpec.model_fields.items() if not field.is_required()}
    return {name: v.model_dump() if hasattr(v, "model_dump") else v for name, v in values.items()}


def run_job(request: JobRequest, folder: Path, baseline_dir: Path, upload: Sequence[FleetFile],
            source_collisions: Sequence[FleetFile], unit: TestUnit, work: Path, log: Log) -> JobRun:
    """Run the production fine-tuning job (or reuse it) and evaluate its model on the target test set."""
    from pipelines.jobs.finetune_job import FinetuneJobSpec, run_finetune_job

    summary = folder / RUN_FILE
    if summary.is_file():
        log(f"job {request.label} (seed {request.seed}): cached")
        return JobRun.model_validate_json(summary.read_text()).model_copy(update={"label": request.label})
    spec = FinetuneJobSpec(baseline=baseline_dir, target=[f.path for f in upload],
                           source_collisions=[f.path for f in source_collisions], out=folder,
                           collision_ratio=request.collision_ratio, calibrate_threshold=request.calibrate,
                           seed=request.seed, **request.options)
    result = run_finetune_job(spec)
    job = json.loads((folder / "job.json").read_text())
    fixed = unit.evaluate(cached_scores(work, folder / "detector", unit), THRESHOLD)
    calibrated = unit.evaluate(cached_scores(work, folder / "detector", unit), result.threshold) \
        if request.calibrate else None
    run = JobRun(label=request.label, requested_ratio=request.collision_ratio, collision_ratio=result.collision_ratio,
                 calibrate_threshold=request.calibrate, threshold=result.threshold, accepted=result.accepted,
                 failed_checks=[f"{c.name}: {c.reason}" for c in result.verdict.checks if not c.passed],
                 tries=[t.model_dump() for t in result.tries], split_minutes=job["split_minutes"]["target"],
                 seed=request.seed, out=str(folder), fixed=fixed, calibrated=calibrated)
    write_text_atomic(summary, run.model_dump_json(indent=1))
    log(f"job {request.label}: r_col {run.collision_ratio:g}, threshold {run.threshold:g}, "
        f"{'accepted' if run.accepted else 'rejected'}")
    return run
