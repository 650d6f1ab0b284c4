"""The real Doosan M0609 as a new unit of the product (sim-to-real transfer).

The product's promise (DESIGN §1): a baseline trained on a few source units, fine-tuned with a new
unit's free motion only, mixed with source collisions at r_col, detects on that unit. Here the
sources are twin M0609 units (pipelines/sim/fleets/sim_to_real.toml, the real logs' 5 kg tool,
resampled to the real arm's 100 Hz) and the new unit is the real arm. Per seed:

- ``direct``: the twin baseline (MNN, Ver 4, `fleet train`'s default schedule) applied as it is;
- ``finetuned``: the baseline fine-tuned (the job's first schedule: lr 8e-4, `--finetune-epochs`) on
  the real arm's free motion (pipelines.experiments.sim_to_real_data.real_free_motion) mixed with
  the twin sources' collision windows at r_col (2.5 %, the paper's best);
- ``real``: an MNN trained the same way on the real collisions (the real train split);

each scored on the real validation collisions (tool5kg_log7 … 9; pipelines.experiments.sim_to_real_results
says how). With a residual-matched twin fleet (`matched_config`) and twin fleets calibrated to the
real logs' controller, encoder or contacts (`calibrated_configs`, each named by its TOML's `label`),
the direct and fine-tuned rows are repeated on each. Models, scores and recordings are cached in the
work folder under content hashes; the result is `<out>.json` beside the rendered `<out>` (Markdown).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.atomic import write_text_atomic
from pipelines.data.recording import Recording, read_recording
from pipelines.experiments.real_logs import DEFAULT_MAP, _cache_name, import_split, real_logs
from pipelines.experiments.runner import git_commit
from pipelines.experiments.sim_to_real_data import (
    FREE_AFTER_S,
    FREE_BEFORE_S,
    MIN_FREE_S,
    TwinSource,
    collision_contrast,
    contact_events,
    fitted_residual_std,
    free_motion_parts,
    real_free_motion,
    reference_lag,
    twin_sources,
    velocity_error_contrast,
)
from pipelines.experiments.sim_to_real_render import render_sim_to_real
from pipelines.experiments.sim_to_real_results import (
    ResidualRow,
    Row,
    SimToRealProvenance,
    SimToRealResult,
    evaluate_real,
)
from pipelines.experiments.spec import ModelSpec
from pipelines.experiments.training import TrainJob, run_train_job
from pipelines.experiments.transfer_runs import model_key as _model_key
from pipelines.models.base import DETECTOR_FILE, load_detector
from pipelines.models.neural import NeuralDetector
from pipelines.sim.fleet import load_fleet_config

__all__ = ["SimToRealError", "SimToRealSettings", "rerender", "run_sim_to_real"]

COLLISION = "collision_session"
FREE = "free_motion"
#: The fine-tuning rate of the committed docs/real_transfer.md (the job's rate when it was made; the job now
#: uses pipelines.train.FINETUNE_DEFAULTS, twice this).
SIM_TO_REAL_FINETUNE_LR = 8e-4
Log = Callable[[str], None]


class SimToRealError(ValueError):
    """A sim-to-real request that cannot run (no seeds, bad ratio or epochs, unreadable result)."""


@dataclass(frozen=True)
class SimToRealSettings:
    """Where the data is, how to train and fine-tune, where to write, and the command line to record."""

    shared: Path
    out: Path
    work: Path
    fleet_config: Path
    matched_config: Path | None = None
    #: Twin fleets calibrated to the real logs (all or some of controller, encoder, contacts), one row family each.
    calibrated_configs: tuple[Path, ...] = ()
    seeds: tuple[int, ...] = (1, 2, 3)
    baseline_epochs: int | None = None
    finetune_epochs: int = 20
    collision_ratio: float = 0.025
    threads: int = 1
    workers: int = 1
    command: str = ""
    budget_per_hour: float = 30.0
    #: Input versions of extra twin baselines (diagnostic rows), e.g. ('ver3',): τ_MOB and q̇ without tracking errors.
    diagnostic_inputs: tuple[str, ...] = ()
    #: Twin fleets besides the product's on which the diagnostic input versions are repeated.
    diagnostic_configs: tuple[Path, ...] = ()
    options: dict[str, Any] = field(default_factory=dict)

    def check(self) -> None:
        """Raise SimToRealError for no seeds, epochs < 1, r_col outside (0, 1) or threads < 1."""
        if not self.seeds:
            raise SimToRealError("give at least one seed (--seeds 1 2 3)")
        if self.baseline_epochs is not None and self.baseline_epochs < 1 or self.finetune_epochs < 1:
            raise SimToRealError("epochs must be >= 1")
        if not 0 < self.collision_ratio < 1:
            raise SimToRealError(f"--collision-ratio must lie in (0, 1), got {self.collision_ratio}")
        if self.threads < 1 or self.workers < 1:
            raise SimToRealError("--threads and --workers must be >= 1")
        if self.diagnostic_configs and not self.diagnostic_inputs:
            raise SimToRealError("--diagnostic-config needs at least one --diagnostic-input (e.g. ver3)")


def _digest(payload: Any) -> str:
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:16]


class _Scores:
    """Per-sample probabilities of a model on named recordings, cached as .npy under work/scores."""

    def __init__(self, work: Path) -> None:
        self.root = Path(work) / "scores"

    def get(self, model_dir: Path, named: Sequence[tuple[str, Recording]]) -> list[np.ndarray]:
        """Return the model's probability per recording, scoring only what is not cached."""
        folder = self.root / _model_key(model_dir)
        detector, out = None, []
        for name, recording in named:
            path = folder / f"{name}.npy"
            if not path.is_file():
                detector = detector or load_detector(model_dir)
                folder.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
                with tmp.open("wb") as fh:
                    np.save(fh, np.asarray(detector.score(recording), dtype=np.float32))
                os.replace(tmp, path)
            out.append(np.load(path))
        return out


class _Context:
    """The experiment's data and caches, loaded once per run."""

    def __init__(self, settings: SimToRealSettings, log: Log) -> None:
        self.s, self.log = settings, log
        real_cache = settings.work / "real"
        self.train = import_split(settings.shared, "train", real_cache)
        self.validation = import_split(settings.shared, "validation", real_cache)
        #: The no-payload sample: only for the residual and drive tables (the twin's M0609 preset was set on it).
        self.sample = import_split(settings.shared, "sample", real_cache)
        self.train_paths = [real_cache / _cache_name(lg, Path(DEFAULT_MAP))
                            for lg in real_logs(settings.shared, "train")]
        self.real_files = {lg.path.name: lg.sha256 for split in ("train", "validation", "sample")
                           for lg in real_logs(settings.shared, split)}  # type: ignore[arg-type]
        self.upload = real_free_motion(self.train)
        self.val_named = [(f"{r.header.session}-{self.real_files[f'{r.header.session}.csv.gz'][:16]}", r)
                          for r in self.validation]
        self.scores = _Scores(settings.work)

    def model_folder(self, name: str, payload: dict[str, Any]) -> Path:
        """Return the cache folder of a model named `name` whose inputs are `payload`."""
        return self.s.work / "models" / f"{name}-{_digest(payload)}"


def _train(ctx: _Context, name: str, paths: Sequence[Path], seed: int, input_version: str = "ver4") -> Path:
    """Train (or reuse) an MNN with `fleet train`'s default schedule on `paths`; return its folder."""
    hashes = [hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths]
    payload: dict[str, Any] = {"files": hashes, "seed": seed, "epochs": ctx.s.baseline_epochs}
    if input_version != "ver4":
        name, payload = f"{name}-{input_version}", payload | {"input": input_version}
    folder = ctx.model_folder(f"{name}-s{seed}", payload)
    if not (folder / DETECTOR_FILE).is_file():
        ctx.log(f"training {folder.name} on {len(paths)} recording(s)")
        run_train_job(TrainJob(ModelSpec("mnn", input_version), seed, ctx.s.baseline_epochs, tuple(map(str, paths)),
                               str(folder), ctx.s.threads))
    return folder


def _finetune(ctx: _Context, baseline: Path, collisions: Sequence[Path], seed: int, name: str = "finetuned") -> Path:
    """Fine-tune (or reuse) the baseline on the real upload + twin collisions at r_col; return its folder."""
    from pipelines.train.finetune import finetune_network
    from pipelines.train.mixture import collision_windows, free_windows, mix

    payload = {"baseline": _model_key(baseline), "r_col": ctx.s.collision_ratio, "seed": seed,
               "epochs": ctx.s.finetune_epochs, "upload": [len(r) for r in ctx.upload],
               "collisions": [p.name for p in collisions]}
    folder = ctx.model_folder(f"{name}-s{seed}", payload)
    if (folder / DETECTOR_FILE).is_file():
        return folder
    detector = load_detector(baseline)
    if not isinstance(detector, NeuralDetector):
        raise SimToRealError(f"{baseline}: the baseline must be a neural detector")
    scaler, iv = detector._scaler(), detector.input_version
    free = free_windows(ctx.upload, iv, scaler)
    pool = collision_windows([read_recording(p) for p in collisions], iv, scaler)
    mixture = mix(free, pool, ctx.s.collision_ratio, seed)
    ctx.log(f"fine-tuning {baseline.name} into {folder.name}: {len(free)} real free windows + "
            f"{len(mixture) - len(free)} collision windows of {len(collisions)} recording(s) "
            f"(r_col {ctx.s.collision_ratio:g})")
    tmp = folder.with_name(f".{folder.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tuned, _ = finetune_network(detector, mixture, tmp / "train", seed=seed, max_epochs=ctx.s.finetune_epochs,
                                    lr=SIM_TO_REAL_FINETUNE_LR, num_threads=ctx.s.threads)
        tuned.save(tmp)
        shutil.rmtree(tmp / "train", ignore_errors=True)
        os.replace(tmp, folder)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return folder


@dataclass(frozen=True)
class _Variant:
    """One twin baseline family: row-label suffix, model-name suffix, twin fleet, input version."""

    tag: str
    slug: str
    fleet: Path
    input_version: str = "ver4"


def _twin_rows(ctx: _Context, sources: list[TwinSource], variant: _Variant, seed: int,
               oracle: bool = False) -> list[Row]:
    """Return the direct and fine-tuned rows of one twin fleet, input version and seed (and the diagnostic)."""
    train = [t.path for t in sources if t.split == "train"]
    collisions = [t.path for t in sources if t.split == "train" and t.scenario == COLLISION]
    test = [(f"{t.path.stem}", read_recording(t.path)) for t in sources if t.split == "test"]
    tag = variant.tag
    baseline = _train(ctx, "twin-baseline" + variant.slug, train, seed, variant.input_version)
    tuned = _finetune(ctx, baseline, collisions, seed)
    rows = []
    for label, recipe, folder in ((f"direct transfer of the twin baseline{tag}", "direct", baseline),
                                  (f"product recipe: fine-tuned, r_col {ctx.s.collision_ratio * 100:g} %{tag}",
                                   "finetuned", tuned)):
        real = evaluate_real(ctx.scores.get(folder, ctx.val_named), ctx.validation, budget=ctx.s.budget_per_hour)
        twin = evaluate_real(ctx.scores.get(folder, test), [r for _, r in test], budget=None) if test else None
        rows.append(Row(label=label, recipe=recipe + tag, seed=seed, model=str(folder), real=real, twin=twin))
    if oracle:
        rows.append(_oracle_row(ctx, baseline, seed))
    return rows


def _oracle_row(ctx: _Context, baseline: Path, seed: int) -> Row:
    """The diagnostic row: the same fine-tuning with the real train split's collisions instead of the twin's."""
    folder = _finetune(ctx, baseline, ctx.train_paths[:-1], seed, "finetuned-realcoll")
    real = evaluate_real(ctx.scores.get(folder, ctx.val_named), ctx.validation, budget=ctx.s.budget_per_hour)
    label = f"diagnostic: fine-tuned with real instead of twin collisions, r_col {ctx.s.collision_ratio * 100:g} %"
    return Row(label=label, recipe="finetuned-real-collisions", seed=seed, model=str(folder), real=real)


def _real_row(ctx: _Context, seed: int) -> Row:
    folder = _train(ctx, "real-train", ctx.train_paths, seed)
    real = evaluate_real(ctx.scores.get(folder, ctx.val_named), ctx.validation, budget=ctx.s.budget_per_hour)
    return Row(label="trained on the real collisions (real train split)", recipe="real", seed=seed,
               model=str(folder), real=real)


def _rounded(values: Sequence[float] | None, digits: int) -> list[float] | None:
    return None if values is None else [round(x, digits) for x in values]


def _residual_row(name: str, free: Sequence[Recording], labelled: Sequence[Recording],
                  whole: Sequence[Recording]) -> ResidualRow:
    """The residual, drive and contact figures of one recording group (`whole`: every recording, once)."""
    contrast = collision_contrast(labelled) if labelled else (None, None)
    velocity = velocity_error_contrast(labelled) if labelled else (None, None)
    drive, events = reference_lag(whole), contact_events(labelled)
    return ResidualRow(name=name, minutes=round(sum(r.duration_s for r in free) / 60, 2),
                       std_nm=[round(x, 3) for x in fitted_residual_std(free)],
                       p95_collision_nm=_rounded(contrast[0], 2), p95_free_nm=_rounded(contrast[1], 2),
                       p95_dq_err_collision=_rounded(velocity[0], 5), p95_dq_err_free=_rounded(velocity[1], 5),
                       lag_ms=_rounded([x * 1e3 for x in drive.lag_s], 2),
                       p95_q_err_collision=_rounded(drive.p95_collision_rad, 7),
                       p95_q_err_free=_rounded(drive.p95_free_rad, 7),
                       events_per_minute=None if events is None else round(events.per_minute, 2),
                       event_median_s=None if events is None else round(events.median_s, 3),
                       event_peak_median_nm=None if events is None else _rounded(events.peak_median_nm, 2))


def _residuals(ctx: _Context, sources: list[TwinSource], tag: str) -> list[ResidualRow]:
    """Return the residual figures of every twin unit (train sessions) and, once, of every real train log."""
    rows = []
    for serial in sorted({t.serial for t in sources}):
        mine = [t for t in sources if t.serial == serial and t.split == "train"]
        free = [read_recording(t.path) for t in mine if t.scenario == FREE]
        labelled = [read_recording(t.path) for t in mine if t.scenario == COLLISION]
        rows.append(_residual_row(f"twin {serial}{tag}", free, labelled, free + labelled))
    if tag:
        return rows
    for rec, what in [(r, "") for r in ctx.train] + [(r, " (sample, no tool)") for r in ctx.sample]:
        labelled = [rec] if rec.collision.any() else []
        rows.append(_residual_row(f"real {rec.header.session}{what}", free_motion_parts(rec), labelled, [rec]))
    return rows


def _provenance(ctx: _Context, sources: list[TwinSource], started: float) -> SimToRealProvenance:
    config = load_fleet_config(ctx.s.fleet_config)
    s = ctx.s
    settings = {"seeds": list(s.seeds), "baseline_epochs": s.baseline_epochs, "finetune_epochs": s.finetune_epochs,
                "collision_ratio": s.collision_ratio, "threshold": 0.99, "onset_tolerance_ms": 200.0,
                "cf_ms": 30.0, "grace_ms": 50.0, "budget_per_hour": s.budget_per_hour,
                "matched_config": None if s.matched_config is None else str(s.matched_config),
                "calibrated_configs": ",".join(map(str, s.calibrated_configs)) or None,
                "diagnostic_inputs": ",".join(s.diagnostic_inputs) or None,
                "diagnostic_configs": ",".join(map(str, s.diagnostic_configs)) or None}
    return SimToRealProvenance(
        command=s.command, commit=git_commit(), wall_s=round(time.perf_counter() - started, 1),
        generated_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"), twin_config=str(s.fleet_config),
        twin_config_sha256=config.twin_config().sha256(), twin_files={t.path.name: t.sha256 for t in sources},
        real_files=ctx.real_files, settings=settings)


def _notes(out: Path) -> str:
    """Return the hand-written notes beside the output (`<stem>.notes.md`), empty when there are none."""
    path = Path(out).with_suffix(".notes.md")
    return path.read_text() if path.is_file() else ""


def write_result(result: SimToRealResult, out: Path) -> tuple[Path, Path]:
    """Write `<out>.json` and `<out>` (Markdown rendered from it, with the notes) atomically; return both."""
    out = Path(out)
    js = out.with_suffix(".json")
    write_text_atomic(js, result.model_dump_json(indent=1) + "\n")
    write_text_atomic(out, render_sim_to_real(result, _notes(out)))
    return out, js


def rerender(out: Path) -> Path:
    """Re-render `<out>` from `<out>.json` (no training, no scoring); return the Markdown path."""
    js = Path(out).with_suffix(".json")
    if not js.is_file():
        raise SimToRealError(f"{js}: no sim-to-real result to render; run `fleet experiment sim-to-real` first")
    try:
        result = SimToRealResult.model_validate_json(js.read_text())
    except ValueError as exc:
        raise SimToRealError(f"{js}: not a sim-to-real result ({str(exc).splitlines()[0]})") from None
    write_text_atomic(Path(out), render_sim_to_real(result, _notes(Path(out))))
    return Path(out)


def _label(fleet: Path) -> str:
    """Return how the tables name a twin fleet: its TOML's label, else its file name."""
    return load_fleet_config(fleet).label or Path(fleet).stem


def _slug(fleet: Path) -> str:
    """Return the model-name suffix of a twin fleet's baselines, e.g. '-calibrated' for sim_to_real_calibrated."""
    return f"-{Path(fleet).stem.removeprefix('sim_to_real_')}"


def _variants(settings: SimToRealSettings) -> list[_Variant]:
    """Return every twin baseline family, the product's first."""
    out = [_Variant("", "", settings.fleet_config)]
    matched = () if settings.matched_config is None else (settings.matched_config,)
    out += [_Variant(f" (twin {_label(path)})", _slug(path), path) for path in (*matched, *settings.calibrated_configs)]
    out += [_Variant(f" ({iv}: no tracking-error input)", "", settings.fleet_config, iv)
            for iv in settings.diagnostic_inputs]
    out += [_Variant(f" ({iv}: no tracking-error input, twin {_label(path)})", _slug(path), path, iv)
            for path in settings.diagnostic_configs for iv in settings.diagnostic_inputs]
    return out


def run_sim_to_real(settings: SimToRealSettings, log: Log = lambda _: None) -> tuple[Path, Path]:
    """Run the experiment (reusing every cached recording, model and score); write and return (md, json)."""
    import torch

    settings.check()
    torch.set_num_threads(settings.threads)
    started = time.perf_counter()
    ctx = _Context(settings, log)
    rows: list[Row] = []
    residual: list[ResidualRow] = []
    matched: list[ResidualRow] = []
    fleets: dict[Path, list[TwinSource]] = {}
    for variant in _variants(settings):
        tag, path = variant.tag, variant.fleet
        if path not in fleets:
            fleets[path] = twin_sources(load_fleet_config(path), settings.work / "twin", settings.workers, log)
            (matched if tag else residual).extend(_residuals(ctx, fleets[path], tag))
        for seed in settings.seeds:
            rows += _twin_rows(ctx, fleets[path], variant, seed, oracle=not tag)
        if not tag:
            rows += [_real_row(ctx, seed) for seed in settings.seeds]
    first = fleets[settings.fleet_config]
    upload = {"minutes": round(sum(r.duration_s for r in ctx.upload) / 60, 2), "stretches": len(ctx.upload),
              "before_s": FREE_BEFORE_S, "after_s": FREE_AFTER_S, "min_s": MIN_FREE_S}
    result = SimToRealResult(provenance=_provenance(ctx, first, started), upload=upload, residual=residual,
                             rows=rows, matched_residual=matched)
    return write_result(result, settings.out)
