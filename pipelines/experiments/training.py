"""Train the models an experiment needs, once per (configuration, seed), cached in the work folder.

A model's folder is named by the sha256 of its configuration, seed, epoch cap and the cache names
of its training recordings (which already hash the twin config), so a changed twin, a changed
scale or another seed never reuses a stale model. A folder appears only complete: training writes
into a temporary sibling that is renamed at the end. Every model trains with
``pipelines.train.train_detector``; the MOB + friction detector (deterministic) is fitted once and
stands for every seed.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import shutil
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pipelines.data.recording import Recording, read_recording
from pipelines.experiments.datasets import TwinDataset
from pipelines.experiments.spec import ModelSpec
from pipelines.models.base import DETECTOR_FILE

__all__ = ["ExperimentTrainingError", "TrainJob", "model_dir", "take_fraction", "train_models"]

SPEC_FILE = "experiment_model.json"
#: MOB presets: '' = the paper's thresholds (25 % / 100 % of the max training error), 'ksigma' = k·σ.
MOB_PRESETS = {"": "paper", "ksigma": "ksigma"}
ModelKey = tuple[ModelSpec, int]


class ExperimentTrainingError(RuntimeError):
    """A model of an experiment could not be trained (missing trainer, bad data share, …)."""


@dataclass(frozen=True)
class TrainJob:
    """One model to train: configuration, seed, epoch cap, training recordings, output folder."""

    spec: ModelSpec
    seed: int
    max_epochs: int | None
    train_paths: tuple[str, ...]
    out_dir: str
    threads: int = 1


def fit_settings(spec: ModelSpec, max_epochs: int | None) -> dict[str, Any]:
    """Return the resolved fit settings of a model (trainer config or MOB config), part of its cache key."""
    if spec.deterministic:
        from pipelines.models.mob import MOBConfig

        return MOBConfig(policy=MOB_PRESETS.get(spec.preset, "paper")).model_dump(mode="json")
    from pipelines.train import resolve_config

    return resolve_config(max_epochs=max_epochs).model_dump(mode="json", exclude={"seed", "num_threads"})


def model_dir(work: Path, spec: ModelSpec, seed: int, dataset: TwinDataset, max_epochs: int | None) -> Path:
    """Return the cache folder of one trained model under `work`/models."""
    payload = {"spec": asdict(spec), "seed": 0 if spec.deterministic else seed,
               "fit": fit_settings(spec, max_epochs), "train": sorted(f.path.name for f in dataset.train)}
    key = hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:16]
    tag = "fit" if spec.deterministic else f"s{seed}"
    return Path(work) / "models" / f"{spec.name.replace('%', 'pct')}-{tag}-{key}"


def take_fraction(recording: Recording, fraction: float) -> Recording:
    """Return the first `fraction` of a recording (Table X's 25/50/75/100 % of the training data)."""
    if not 0 < fraction <= 1:
        raise ExperimentTrainingError(f"data fraction must be in (0, 1], got {fraction}")
    if fraction == 1.0:
        return recording
    return recording.slice(0, max(2, int(round(len(recording) * fraction))))


def _fit(job: TrainJob, recordings: list[Recording], out: Path) -> None:
    """Train one model with pipelines.train (its default schedule unless an epoch cap is given)."""
    from pipelines.train import train_detector

    if job.spec.deterministic:
        if job.spec.preset not in MOB_PRESETS:
            raise ExperimentTrainingError(f"unknown MOB preset {job.spec.preset!r}; "
                                          f"known: {sorted(MOB_PRESETS)}")
        train_detector(job.spec.detector, recordings=recordings, out_dir=out,
                       policy=MOB_PRESETS[job.spec.preset])
        return
    if job.spec.preset:
        raise ExperimentTrainingError(f"no option preset {job.spec.preset!r} for {job.spec.detector!r}")
    train_detector(job.spec.detector, job.spec.input or "ver4", recordings, out, max_epochs=job.max_epochs,
                   seed=job.seed, num_threads=job.threads)


def run_train_job(job: TrainJob) -> str:
    """Train one model into its folder (atomically, via a temporary sibling); return the folder."""
    import torch

    torch.set_num_threads(max(1, job.threads))
    final = Path(job.out_dir)
    if (final / DETECTOR_FILE).is_file():
        return str(final)
    recordings = [take_fraction(read_recording(p), job.spec.data_fraction) for p in job.train_paths]
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        _fit(job, recordings, tmp)
        (tmp / SPEC_FILE).write_text(json.dumps({"spec": asdict(job.spec), "seed": job.seed,
                                                 "max_epochs": job.max_epochs,
                                                 "train": [Path(p).name for p in job.train_paths]}, indent=2))
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return str(final)


def _jobs(work: Path, dataset: TwinDataset, keys: Sequence[ModelKey], max_epochs: int | None,
          threads: int) -> dict[ModelKey, TrainJob]:
    paths = tuple(str(f.path) for f in dataset.train)
    return {key: TrainJob(key[0], key[1], max_epochs, paths,
                          str(model_dir(work, key[0], key[1], dataset, max_epochs)), threads) for key in keys}


def train_models(work: Path, dataset: TwinDataset, keys: Sequence[ModelKey], max_epochs: int | None,
                 workers: int = 2, log: Callable[[str], None] = lambda _: None) -> dict[ModelKey, Path]:
    """Train every (configuration, seed) not yet in the cache, `workers` at a time; return their folders."""
    jobs = _jobs(work, dataset, keys, max_epochs, threads=1 if workers > 1 else 2)
    todo = [j for j in jobs.values() if not (Path(j.out_dir) / DETECTOR_FILE).is_file()]
    log(f"models: {len(jobs)} needed, {len(jobs) - len(todo)} cached, {len(todo)} to train")
    if workers <= 1 or len(todo) <= 1:
        for job in todo:
            run_train_job(job)
            log(f"trained {job.spec.name} seed {job.seed}")
    else:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=context) as pool:
            futures = {pool.submit(run_train_job, job): job for job in todo}
            for future in as_completed(futures):
                future.result()
                log(f"trained {futures[future].spec.name} seed {futures[future].seed}")
    return {key: Path(job.out_dir) for key, job in jobs.items()}

