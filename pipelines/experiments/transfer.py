"""Transfer learning to a new unit, regenerated on twin units (reference/003 §V, DESIGN §1, §3.5).

`run_transfer(parts, settings)` reads a simulated transfer fleet (two source units with training
data, a target unit with an hour of EOL free motion, test sets for all three, and optionally the
target's own training data) and regenerates, one part each:

- ``table6``: baselines from ONE source unit (all its data) vs TWO (the first half of every
  recording of both: equal total data), applied directly to every unit's test set;
- ``fig9``: fine-tuning on the target's free motion alone vs the data mixture (r_col 5 %), target
  test DF / DD / FPn after every epoch;
- ``fig10``: the collision-ratio sweep 10 % → 0.3125 % (halving) on the target test set;
- ``table7``: the transferred model (r_col 2.5 % and 'auto', through the production job, with and
  without per-unit threshold calibration) vs the specific-robot model trained on the target's own data.

Fine-tuning only ever sees the target's `upload`; every number is measured on the target's `test`
recordings, which a production line does not have. Results go to ``<out>/transfer.json`` (merged
with the parts already there) and ``<out>/transfer.md`` (rendered from the JSON).
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipelines.atomic import write_text_atomic
from pipelines.experiments.runner import git_commit
from pipelines.experiments.spec import CF_MS, GRACE_MS, THRESHOLD, ModelSpec
from pipelines.experiments.training import TrainJob
from pipelines.experiments.transfer_data import (
    COLLISION,
    TestUnit,
    TransferDataError,
    TransferFleet,
    check_transfer_fleet,
    load_fleet,
)
from pipelines.experiments.transfer_render import render_transfer
from pipelines.experiments.transfer_results import (
    BaselineRun,
    Fig9Result,
    Fig10Result,
    SpecificRun,
    Table6Result,
    Table7Result,
    TransferProvenance,
    TransferResult,
)
from pipelines.experiments.transfer_runs import (
    FinetuneRequest,
    JobRequest,
    _digest,
    cached_scores,
    mixture_inputs,
    model_key,
    run_finetune,
    run_job,
    train_all,
)
from pipelines.models.base import DETECTOR_FILE, load_detector
from pipelines.models.neural import NeuralDetector
from pipelines.train.fit import TRAIN_CONFIG_FILE

__all__ = ["PARTS", "RATIOS", "TransferError", "TransferSettings", "rerender", "run_transfer"]

PARTS = ("table6", "fig9", "fig10", "table7")
#: Fig. 10's collision ratios: 10 % halving to 0.3125 %.
RATIOS = (0.1, 0.05, 0.025, 0.0125, 0.00625, 0.003125)
FIG9_RATIO = 0.05
FINAL_RATIO = 0.025
Log = Callable[[str], None]


class TransferError(ValueError):
    """A transfer experiment request that cannot run (unknown part, bad seeds or epochs, bad baseline)."""


@dataclass(frozen=True)
class TransferSettings:
    """Where the data is, how to train and fine-tune, where to write, and the command line to record."""

    data: Path
    out_dir: Path
    work_dir: Path
    target_train: Path | None = None
    baseline: Path | None = None
    seeds: int = 1
    baseline_epochs: int = 15
    finetune_epochs: int = 20
    lr: float = 2e-4
    #: The committed tables fine-tune at batch 512 on 1 thread (the job's default is FINETUNE_DEFAULTS).
    finetune_batch: int = 512
    fig10_probe_every: int = 5
    holdout_minutes: float = 15.0
    select_minutes: float = 10.0
    jobs: int = 1
    command: str = ""
    ratios: tuple[float, ...] = field(default=RATIOS)

    def check(self) -> None:
        """Raise TransferError for seeds, epochs, jobs or probe spacing below 1, or lr <= 0."""
        for name in ("seeds", "baseline_epochs", "finetune_epochs", "jobs", "fig10_probe_every"):
            if getattr(self, name) < 1:
                raise TransferError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise TransferError(f"--lr must be > 0, got {self.lr}")
        if self.finetune_batch < 2:
            raise TransferError(f"--finetune-batch must be >= 2, got {self.finetune_batch}")


def resolve_parts(names: Sequence[str]) -> list[str]:
    """Return the parts to run in dependency-friendly order ('all' = every part)."""
    if "all" in names:
        return list(PARTS)
    unknown = [n for n in names if n not in PARTS]
    if unknown:
        raise TransferError(f"unknown transfer part {unknown[0]!r}; known: {', '.join(PARTS)}, all")
    return [p for p in PARTS if p in names]


class _Context:
    """The fleet, the target's test set, the fine-tuning baseline and its inputs, loaded once per run."""

    def __init__(self, settings: TransferSettings, log: Log) -> None:
        self.settings, self.log = settings, log
        self.fleet: TransferFleet = load_fleet(settings.data)
        self.sources, self.target = self.fleet.serials("source"), self.fleet.serials("target")[0:1]
        check_transfer_fleet(self.fleet, 1)
        self.target_serial = self.target[0]
        self.upload = self.fleet.select(self.target_serial, "upload")
        self.source_collisions = [f for s in self.sources for f in self.fleet.select(s, "train", COLLISION)]
        # the jobs' gate evidence must come from collisions the baseline never saw: the 'pool' split
        pool = [f for s in self.sources for f in self.fleet.select(s, "pool", COLLISION)]
        self.job_pool = pool or self.source_collisions
        self.data_key = _digest({"upload": [f.sha256 for f in self.upload],
                                 "pool": [f.sha256 for f in self.source_collisions]})
        self._unit: TestUnit | None = None
        self._baseline_dir: Path | None = None
        self._inputs: Any = None
        self._direct: Any = None
        self.seeds = list(range(settings.seeds))

    def unit(self) -> TestUnit:
        """Return the target's test set (read once)."""
        if self._unit is None:
            self.log(f"reading the test set of {self.target_serial}")
            self._unit = TestUnit.load(self.fleet, self.target_serial)
        return self._unit

    def train_job(self, name: str, files: Sequence[Any], fraction: float, seed: int) -> TrainJob:
        """Return the cached-model training job of an MNN (Ver 4) on `files` (first `fraction` of each)."""
        spec = ModelSpec("mnn", "ver4", fraction)
        key = _digest({"spec": [spec.detector, spec.input, fraction], "seed": seed, "files": [f.sha256 for f in files],
                       "epochs": self.settings.baseline_epochs})
        out = self.settings.work_dir / "models" / f"{name}-s{seed}-{key}"
        return TrainJob(spec, seed, self.settings.baseline_epochs, tuple(str(f.path) for f in files), str(out), 1)

    def baseline_job(self) -> TrainJob | None:
        """Return the job that trains the fine-tuning baseline (all data of every source), None if given."""
        if self.settings.baseline is not None:
            return None
        files = [f for s in self.sources for f in self.fleet.select(s, "train")]
        return self.train_job("baseline-all-sources", files, 1.0, 0)

    def baseline_dir(self) -> Path:
        """Return the fine-tuning baseline's folder (given, or trained into the work folder)."""
        if self._baseline_dir is None:
            job = self.baseline_job()
            if job is not None:
                train_all([job], 1, self.log)
                self._baseline_dir = Path(job.out_dir)
            else:
                self._baseline_dir = Path(self.settings.baseline)  # type: ignore[arg-type]
            if not (self._baseline_dir / DETECTOR_FILE).is_file():
                raise TransferError(f"{self._baseline_dir}: not a trained detector folder (no {DETECTOR_FILE})")
        return self._baseline_dir

    def baseline(self) -> NeuralDetector:
        """Return the fine-tuning baseline detector."""
        detector = load_detector(self.baseline_dir())
        if not isinstance(detector, NeuralDetector):
            raise TransferError(f"{self.baseline_dir()}: the baseline must be a neural detector")
        return detector

    def direct(self) -> Any:
        """Return the baseline's evaluation on the target test set before any fine-tuning (cached)."""
        if self._direct is None:
            self._direct = self.unit().evaluate(cached_scores(self.settings.work_dir, self.baseline_dir(),
                                                              self.unit()), THRESHOLD)
        return self._direct

    def finetune(self, label: str, ratio: float, seed: int, probe_epochs: set[int]) -> Any:
        """Return one fine-tuning on the whole upload (cached), probed at `probe_epochs`."""
        s = self.settings
        request = FinetuneRequest(label, ratio, seed, s.finetune_epochs, s.lr, probe_epochs, s.finetune_batch)
        folder = request.folder(s.work_dir, model_key(self.baseline_dir()), self.data_key)
        minutes = sum(f.duration_s for f in self.upload) / 60.0
        return run_finetune(request, folder, self.baseline(), self.inputs, self.unit(), self.direct(), minutes,
                            self.log)

    def inputs(self) -> Any:
        """Return (target upload windows, source collision windows) scaled as the baseline (built once)."""
        if self._inputs is None:
            self.log("building the mixture inputs (target upload windows, source collision windows)")
            self._inputs = mixture_inputs(self.upload, self.source_collisions, self.baseline())
        return self._inputs

    def provenance(self, started: float) -> TransferProvenance:
        """Return the provenance block of a part that started at `started` (perf_counter)."""
        s, m = self.settings, self.fleet.manifest
        units = self.sources + self.target
        minutes = {u: {split: self.fleet.minutes(u, split) for split in ("train", "upload", "test")
                       if self.fleet.select(u, split)} for u in units}
        return TransferProvenance(
            command=s.command, commit=git_commit(), wall_s=time.perf_counter() - started,
            generated_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"), data=str(s.data),
            target_train=None if s.target_train is None else str(s.target_train),
            twin_config_sha256=self.fleet.twin_config_sha256, fleet_seed=int(m["fleet"]["fleet_seed"]),
            scale=float(m["fleet"]["scale"]), sources=self.sources, target=self.target_serial, seeds=self.seeds,
            baseline=str(self.baseline_dir()), baseline_epochs=s.baseline_epochs, finetune_epochs=s.finetune_epochs,
            finetune_lr=s.lr, finetune_batch=s.finetune_batch, threshold=THRESHOLD, grace_ms=GRACE_MS, cf_ms=CF_MS,
            minutes=minutes,
            spread=dict(m["twin_config"].get("spread", {})), units=[self.fleet.unit_summary(u) for u in units])


def _table6_jobs(ctx: _Context) -> list[tuple[str, str, TrainJob]]:
    """Return (label, training description, job) of Table VI's baselines for every seed."""
    if len(ctx.sources) < 2:
        raise TransferDataError(f"{ctx.fleet.root}: Table VI needs two source units, found {ctx.sources}")
    one, two = ctx.sources[0], ctx.sources[1]
    one_files = ctx.fleet.select(one, "train")
    two_files = one_files + ctx.fleet.select(two, "train")
    out = []
    for seed in ctx.seeds:
        out.append(("Unit 1", f"{one}: all training data", ctx.train_job("unit1-all", one_files, 1.0, seed)))
        out.append(("Unit 1, 2", f"{one} + {two}: first half of every recording",
                    ctx.train_job("unit12-half", two_files, 0.5, seed)))
    return out


def _train_minutes(job: TrainJob | None, ctx: _Context, model_dir: Path) -> float | None:
    """Return the minutes of training data a model was given (from its job, else its train_config.json)."""
    if job is not None:
        by_path = {str(f.path): f for f in ctx.fleet.files}
        return round(sum(by_path[p].duration_s for p in job.train_paths) * job.spec.data_fraction / 60.0, 3)
    try:
        data = json.loads((model_dir / TRAIN_CONFIG_FILE).read_text())["data"]
        return round(sum(d["samples"] / d["rate_hz"] for d in data) / 60.0, 3)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def table6(ctx: _Context) -> Table6Result:
    """Table VI: train the one- and two-source baselines, apply them directly to every unit's test set."""
    started = time.perf_counter()
    jobs = _table6_jobs(ctx)
    train_all([j for _, _, j in jobs], ctx.settings.jobs, ctx.log)
    lines = [(label, text, Path(j.out_dir), j.seed, _train_minutes(j, ctx, Path(j.out_dir))) for label, text, j in jobs]
    base_job = ctx.baseline_job()
    lines.append(("Unit 1, 2 (all data)", "the fine-tuning baseline: "
                  + ("all training data of both sources" if base_job else str(ctx.settings.baseline)),
                  ctx.baseline_dir(), 0, _train_minutes(base_job, ctx, ctx.baseline_dir())))
    evaluations: dict[int, list[Any]] = {i: [] for i in range(len(lines))}
    for serial in ctx.sources[:2] + ctx.target:
        unit = ctx.unit() if serial == ctx.target_serial else TestUnit.load(ctx.fleet, serial)
        ctx.log(f"scoring the test set of {serial} with {len(lines)} baselines")
        for i, (_, _, folder, _, _) in enumerate(lines):
            evaluations[i].append(unit.evaluate(cached_scores(ctx.settings.work_dir, folder, unit), THRESHOLD))
        del unit
    runs = [BaselineRun(label=label, training=text, train_minutes=minutes, seed=seed, model=str(folder),
                        evaluations=evaluations[i]) for i, (label, text, folder, seed, minutes) in enumerate(lines)]
    return Table6Result(provenance=ctx.provenance(started), baselines=runs)


def fig9(ctx: _Context) -> Fig9Result:
    """Fig. 9: free-motion-only vs data-mixture (5 %) fine-tuning, target test metrics after every epoch."""
    started = time.perf_counter()
    every = set(range(1, ctx.settings.finetune_epochs + 1))
    runs = [ctx.finetune(label, ratio, seed, every) for seed in ctx.seeds
            for label, ratio in (("free motion only", 0.0), (f"data mixture {FIG9_RATIO * 100:g} %", FIG9_RATIO))]
    return Fig9Result(provenance=ctx.provenance(started), runs=runs)


def fig10(ctx: _Context) -> Fig10Result:
    """Fig. 10: fine-tuning at every collision ratio of the sweep, target test metrics every few epochs."""
    started = time.perf_counter()
    step = ctx.settings.fig10_probe_every
    probes = set(range(step, ctx.settings.finetune_epochs + 1, step))
    runs = [ctx.finetune(f"r_col {ratio * 100:g} %", ratio, seed, probes) for seed in ctx.seeds
            for ratio in ctx.settings.ratios]
    return Fig10Result(provenance=ctx.provenance(started), baseline=ctx.direct(), runs=runs)


def _specific(ctx: _Context) -> list[SpecificRun]:
    if ctx.settings.target_train is None:
        return []
    own = load_fleet(ctx.settings.target_train)
    if own.twin_config_sha256 != ctx.fleet.twin_config_sha256 or ctx.target_serial not in own.serials("target"):
        raise TransferDataError(f"{own.root} is not the same target unit: it needs unit {ctx.target_serial} with "
                                f"twin config {ctx.fleet.twin_config_sha256[:12]}")
    files = own.select(ctx.target_serial, "train")
    jobs = [ctx.train_job("specific-target", files, 1.0, seed) for seed in ctx.seeds]
    train_all(jobs, ctx.settings.jobs, ctx.log)
    minutes = round(sum(f.duration_s for f in files) / 60.0, 3)
    unit = ctx.unit()
    return [SpecificRun(seed=j.seed, train_minutes=minutes, model=j.out_dir,
                        evaluated=unit.evaluate(cached_scores(ctx.settings.work_dir, Path(j.out_dir), unit), THRESHOLD))
            for j in jobs]


def table7(ctx: _Context) -> Table7Result:
    """Table VII: the transferred model (whole upload and production job) vs the specific-robot model."""
    started = time.perf_counter()
    specific = _specific(ctx)
    s = ctx.settings
    whole = [ctx.finetune(f"r_col {FINAL_RATIO * 100:g} %", FINAL_RATIO, seed, {s.finetune_epochs})
             for seed in ctx.seeds]
    options = {"max_epochs": s.finetune_epochs, "lr": s.lr, "batch_size": s.finetune_batch, "threads": 1,
               "holdout_minutes": s.holdout_minutes, "select_minutes": s.select_minutes}
    requests = [JobRequest(label, ratio, calibrate, seed, options) for seed in ctx.seeds
                for label, ratio, calibrate in ((f"job r_col {FINAL_RATIO * 100:g} %", FINAL_RATIO, False),
                                                (f"job r_col {FINAL_RATIO * 100:g} %, calibrated", FINAL_RATIO, True),
                                                ("job r_col auto, calibrated", "auto", True))]
    key = model_key(ctx.baseline_dir())
    jobs = [run_job(r, r.folder(s.work_dir, key, ctx.data_key), ctx.baseline_dir(), ctx.upload,
                    ctx.job_pool, ctx.unit(), s.work_dir, ctx.log) for r in requests]
    return Table7Result(provenance=ctx.provenance(started), direct=ctx.direct(), specific=specific,
                        whole_upload=whole, jobs=jobs)


RUNNERS: dict[str, Callable[[_Context], Any]] = {"table6": table6, "fig9": fig9, "fig10": fig10, "table7": table7}


def _previous(path: Path, log: Log) -> TransferResult:
    if not path.is_file():
        return TransferResult()
    try:
        return TransferResult.model_validate_json(path.read_text())
    except ValueError as exc:
        log(f"ignoring the unreadable previous {path} ({str(exc).splitlines()[0]})")
        return TransferResult()


def write_transfer(result: TransferResult, out_dir: Path) -> tuple[Path, Path]:
    """Write transfer.json and transfer.md (rendered from it) atomically; return both paths."""
    md, js = Path(out_dir) / "transfer.md", Path(out_dir) / "transfer.json"
    write_text_atomic(js, result.model_dump_json(indent=1) + "\n")
    write_text_atomic(md, render_transfer(result))
    return md, js


def rerender(out_dir: Path) -> Path:
    """Re-render <out>/transfer.md from <out>/transfer.json (no training, no scoring); return the .md path."""
    path = Path(out_dir) / "transfer.json"
    if not path.is_file():
        raise TransferError(f"{path}: no transfer results to render; run `fleet experiment transfer` first")
    try:
        result = TransferResult.model_validate_json(path.read_text())
    except ValueError as exc:
        raise TransferError(f"{path}: not a transfer result ({str(exc).splitlines()[0]})") from None
    md = Path(out_dir) / "transfer.md"
    write_text_atomic(md, render_transfer(result))
    return md


def run_transfer(parts: Sequence[str], settings: TransferSettings, log: Log = lambda _: None) -> tuple[Path, Path]:
    """Run the named parts ('all' = every part); merge into <out>/transfer.json and render transfer.md."""
    settings.check()
    names = resolve_parts(parts)
    ctx = _Context(settings, log)
    result = _previous(Path(settings.out_dir) / "transfer.json", log)
    for name in names:
        log(f"part {name}")
        result = result.model_copy(update={name: RUNNERS[name](ctx)})
        paths = write_transfer(result, settings.out_dir)
        log(f"wrote {paths[0]}")
    return paths
