"""First-pass yield: every new unit through the shipped fine-tune job, judged by the default gates.

Per unit and recipe the job runs once (its folder under `work/jobs/<recipe>/<serial>`; `unit.json`,
written last, marks it complete, so an interrupted run resumes at the first unit without one). The
accepted model, and the baseline beside it, are also scored on the unit's `revisit` session: free
motion of another day that neither the job nor its gates ever saw.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict

from pipelines.acceptance.gates import load_gates
from pipelines.atomic import write_json_atomic
from pipelines.data.recording import read_recording
from pipelines.evaluate import DetectionReport
from pipelines.evaluate.scoring import evaluate_detectors
from pipelines.experiments.yield_delays import delay_table, event_delays
from pipelines.experiments.yield_units import YieldUnit
from pipelines.jobs.finetune_job import FinetuneJobError, FinetuneJobSpec, run_finetune_job
from pipelines.models.base import load_detector
from pipelines.train.mixture import split_source

UNIT_FILE = "unit.json"
Log = Callable[[str], None]


class Recipe(BaseModel):
    """A named fine-tune recipe: the job spec fields it changes from the shipped defaults."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    summary: str
    job: dict[str, Any] = {}


RECIPES: dict[str, Recipe] = {r.name: r for r in (
    Recipe(name="search-up-20", summary="the job's first schedule: r_col 'auto' searched upwards from 2.5 % "
                                        "(doubling while slower than the target), 20 epochs at lr 8e-4",
           job={"line_search": {"start": 0.025}, "max_epochs": 20, "lr": 0.0008}),
    Recipe(name="top-down-40", summary="line search from the top of the paper's sweep (10 %, halving on false "
                                       "alarms), 40 epochs at lr 1.6e-3: the job's defaults since this comparison",
           job={"line_search": {"start": 0.1}, "max_epochs": 40, "lr": 0.0016}),
)}


class FreeMotionCheck(BaseModel):
    """False alarms of one model on free motion at the job's threshold, with CF."""

    false_alarms: int
    hours: float
    fpn_per_hour: float | None
    fpn_per_hour_upper95: float | None


class DelayClass(BaseModel):
    """The gates' held-out source collisions of one label-length class: events, missed, mean delay (ms)."""

    label: str
    events: int
    missed: int
    dd_mean_ms: float | None


class UnitResult(BaseModel):
    """One unit's job under one recipe: verdict, the gates' figures, the revisit check, wall time."""

    serial: str
    tool_kg: float
    held_out: bool
    recipe: str
    spec_sha256: str
    commit: str = ""
    accepted: bool
    error: str | None = None
    failed_checks: dict[str, dict[str, float | None]] = {}
    collision_ratio: float | None = None
    threshold: float | None = None
    tries: int = 0
    events: int | None = None
    missed: int | None = None
    df_rate_upper95: float | None = None
    dd_mean_ms: float | None = None
    dd_p95_ms: float | None = None
    dd_mean_ms_by_tool: dict[str, float | None] = {}
    delay_classes: list[DelayClass] = []
    holdout: FreeMotionCheck | None = None
    revisit: FreeMotionCheck | None = None
    revisit_baseline: FreeMotionCheck | None = None
    wall_s: float


def job_spec(unit: YieldUnit, recipe: Recipe, baseline: Path, source: Sequence[Path], work: Path,
             gates: Path | None) -> FinetuneJobSpec:
    """Return the job spec of one unit under one recipe: the service's job with the recipe's changes."""
    base = {"baseline": baseline, "target": list(unit.upload), "source_collisions": list(source),
            "out": work / "jobs" / recipe.name / unit.serial, "gates": gates, "collision_ratio": "auto",
            "threads": 1, "seed": 0, "model_version": f"{unit.serial}-{recipe.name}"}
    return FinetuneJobSpec.model_validate({**base, **recipe.job})


def spec_digest(spec: FinetuneJobSpec, unit: YieldUnit) -> str:
    """Return the sha256 of what decides a job's figures: its spec (less where it writes and the version
    name the artifact carries) and the unit's recordings."""
    payload = {"spec": spec.model_dump(mode="json", exclude={"out", "model_version"}), "unit": unit.manifest_sha256}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def _free_check(report: DetectionReport) -> FreeMotionCheck:
    return FreeMotionCheck(false_alarms=report.false_positives, hours=report.free_motion_hours,
                           fpn_per_hour=report.fpn_per_hour, fpn_per_hour_upper95=report.fpn_per_hour_upper95)


def _revisit(model_dir: Path, unit: YieldUnit, threshold: float, cf_ms: float, grace_ms: float) -> FreeMotionCheck:
    recordings = [read_recording(p) for p in unit.revisit]
    report = evaluate_detectors([load_detector(model_dir)], recordings, threshold=threshold, cf_ms=cf_ms,
                                grace_ms=grace_ms)
    return _free_check(report)


def run_unit(unit: YieldUnit, recipe: Recipe, spec: FinetuneJobSpec) -> UnitResult:
    """Run one unit's job, then score its model and the baseline on the revisit session."""
    digest, started = spec_digest(spec, unit), time.perf_counter()
    common = {"serial": unit.serial, "tool_kg": unit.tool_kg, "held_out": unit.held_out, "recipe": recipe.name,
              "spec_sha256": digest}
    try:
        result = run_finetune_job(spec)
    except FinetuneJobError as exc:
        return UnitResult(**common, accepted=False, error=str(exc), wall_s=time.perf_counter() - started)
    wall = time.perf_counter() - started
    gates = load_gates(spec.gates)
    source, dd = result.holdout_source, result.holdout_source.detection_delay_ms
    failed = {c.name: {"measured": _num(c.measured), "bound": _num(c.bound), "limit": _num(c.limit)}
              for c in result.verdict.checks if not c.passed}
    revisit = _revisit(spec.out / "detector", unit, result.threshold, gates.cf_ms, gates.grace_ms)
    classes = delay_classes(spec, result.threshold)
    base = _revisit(spec.baseline, unit, result.threshold, gates.cf_ms, gates.grace_ms)
    return UnitResult(**common, accepted=result.accepted, failed_checks=failed,
                      collision_ratio=result.collision_ratio, threshold=result.threshold, tries=len(result.tries),
                      events=source.events, missed=source.missed, df_rate_upper95=source.df_rate_upper95,
                      dd_mean_ms=dd.mean, dd_p95_ms=dd.p95,
                      dd_mean_ms_by_tool={f"{k:g}": v.detection_delay_ms.mean for k, v in source.per_tool.items()},
                      delay_classes=classes,
                      holdout=_free_check(result.holdout_target), revisit=revisit, revisit_baseline=base,
                      wall_s=wall)


def delay_classes(spec: FinetuneJobSpec, threshold: float) -> list[DelayClass]:
    """Return the job model's misses and mean delay per label-length class on the gates' source holdout."""
    gates = load_gates(spec.gates)
    holdout = split_source([read_recording(p) for p in spec.source_collisions], spec.source_holdout_fraction).holdout
    events = event_delays(spec.out / "detector", holdout, threshold, gates.cf_ms, gates.grace_ms)
    return [DelayClass(label=r.label, events=r.events, missed=r.missed, dd_mean_ms=r.dd_mean_ms)
            for r in delay_table(events)]


def _num(value: Any) -> float | None:
    return None if value is None else float(value)


def _run_and_save(unit: YieldUnit, recipe: Recipe, spec: FinetuneJobSpec, commit: str) -> UnitResult:
    result = run_unit(unit, recipe, spec).model_copy(update={"commit": commit})
    write_json_atomic(spec.out / UNIT_FILE, result.model_dump(mode="json"))
    return result


def cached(spec: FinetuneJobSpec, unit: YieldUnit) -> UnitResult | None:
    """Return a finished unit's result when its spec and recordings are unchanged; None otherwise."""
    path = spec.out / UNIT_FILE
    if not path.is_file():
        return None
    result = UnitResult.model_validate_json(path.read_text(encoding="utf-8"))
    return result if result.spec_sha256 == spec_digest(spec, unit) else None


def run_recipe(units: Sequence[YieldUnit], recipe: Recipe, baseline: Path, source: Sequence[Path], work: Path,
               gates: Path | None, workers: int, log: Log, commit: str = "") -> list[UnitResult]:
    """Run (or reuse) every unit's job under `recipe`, `workers` jobs at a time; results in unit order.

    `commit` (the code's git commit) is recorded with each new result: a cached result keeps the commit
    that made it."""
    specs = {u.serial: job_spec(u, recipe, baseline, source, work, gates) for u in units}
    done = {u.serial: r for u in units if (r := cached(specs[u.serial], u)) is not None}
    todo = [u for u in units if u.serial not in done]
    if todo:
        log(f"{recipe.name}: {len(todo)} job(s) to run, {len(done)} cached")
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(_run_and_save, u, recipe, specs[u.serial], commit): u for u in todo}
        for future in as_completed(futures):
            result = future.result()
            done[result.serial] = result
            log(f"{recipe.name}: {result.serial} {'accepted' if result.accepted else 'rejected'} "
                f"(r_col {result.collision_ratio}, DD {_fmt(result.dd_mean_ms)} ms, {result.wall_s:.0f} s)")
    return [done[u.serial] for u in units]


def _fmt(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}"
