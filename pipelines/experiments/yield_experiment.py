"""`fleet experiment yield`: new twin units through the shipped fine-tune job; the first-pass yield.

Steps, each cached under the work folder: the source collision pool (the `pool` split of the source
fleet that trained the baseline), the new units (`pipelines.experiments.yield_units`), then every
recipe's job on every unit (`pipelines.experiments.yield_run`). The results of each robot model go
into one JSON beside the page (other robots' results in it are kept), and the page is rendered from
the whole JSON.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict

from pipelines.acceptance.gates import load_gates
from pipelines.atomic import write_json_atomic, write_text_atomic
from pipelines.experiments.runner import git_commit
from pipelines.experiments.yield_run import RECIPES, Log, UnitResult, run_recipe
from pipelines.experiments.yield_units import (
    REVISIT_MINUTES,
    UNIT_TOOLS_KG,
    UPLOAD_MINUTES,
    YieldUnit,
    simulate_units,
)
from pipelines.jobs.finetune_job import baseline_sha256
from pipelines.sim.fleet import FleetConfig, is_simulated, load_fleet_config, read_manifest, run_fleet

GROUPS = ("tuning", "held-out")


class YieldError(ValueError):
    """A yield experiment that cannot run: unknown recipe, a source fleet without a pool, …"""


class YieldSettings(BaseModel):
    """One robot model's yield run: baseline, source fleet, unit counts, recipes, folders."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    robot: str
    baseline: Path | None = None  # None: the first of `baseline_seeds`, trained by the run
    source_fleet: Path
    tuning: int = 20
    held_out: int = 20
    recipes: tuple[str, ...] = ("search-up-20", "top-down-40")
    baseline_seeds: tuple[int, ...] = ()
    groups: tuple[str, ...] = GROUPS
    work: Path
    out: Path
    gates: Path | None = None
    workers: int = 2
    upload_minutes: float = UPLOAD_MINUTES
    revisit_minutes: float = REVISIT_MINUTES
    command: str


def fleet_split(config: FleetConfig, split: str, why: str) -> FleetConfig:
    """Return the part of a fleet config that records `split`: its sessions, and the units that record them."""
    sessions = [s for s in config.sessions if s.split == split]
    if not sessions:
        raise YieldError(f"no {split!r} sessions: {why}")
    roles = {r for s in sessions for r in s.roles}
    return config.model_copy(update={"sessions": sessions, "units": [u for u in config.units if u.role in roles]})


def source_pool(source_fleet: Path, work: Path, workers: int, log: Log) -> tuple[list[Path], dict]:
    """Simulate (once) the source units' `pool` split of the source fleet; return its files and manifest."""
    config = load_fleet_config(source_fleet)
    pool = fleet_split(config, "pool", f"{source_fleet}: the jobs need source collisions the baseline never "
                                       "trained on")
    folder = work / "pool"
    if not is_simulated(folder, pool):
        log(f"simulating the source collision pool of {source_fleet}")
        run_fleet(pool, folder, workers=workers)
    manifest = read_manifest(folder)
    return [folder / r["path"] for r in manifest["recordings"]], manifest


#: How the extra baselines are trained: the committed baseline's recipe (deploy/baselines/*/README.md).
BASELINE_TRAINING: dict[str, Any] = {"max_epochs": 40, "batch_size": 512, "val_fraction": 0.15, "num_threads": 2}


def seeded_baselines(source_fleet: Path, seeds: tuple[int, ...], work: Path, workers: int, log: Log) -> dict[int, Path]:
    """Train (once) one baseline MNN per seed on the source fleet's `train` split; return their folders."""
    from pipelines.train import train_detector
    from pipelines.train.fit import TRAIN_CONFIG_FILE

    if not seeds:
        return {}
    config = load_fleet_config(source_fleet)
    train = fleet_split(config, "train", f"{source_fleet}: extra baselines train on the source units' data")
    data = work / "source_train"
    if not is_simulated(data, train):
        log(f"simulating the source units' training data of {source_fleet}")
        run_fleet(train, data, workers=workers)
    files = [data / r["path"] for r in read_manifest(data)["recordings"]]
    out = {}
    for seed in seeds:
        folder = work / "baselines" / f"seed{seed}"
        if not (folder / TRAIN_CONFIG_FILE).is_file():
            log(f"training baseline seed {seed} on {len(files)} recordings")
            partial = folder.with_name(folder.name + ".partial")
            shutil.rmtree(partial, ignore_errors=True)
            train_detector("mnn", "ver4", files, out_dir=partial, seed=seed, **BASELINE_TRAINING)
            shutil.rmtree(partial / "checkpoints", ignore_errors=True)
            partial.rename(folder)
        out[seed] = folder
    return out


def _digest(rows: list[dict]) -> str:
    return hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()


def _unit_rows(units: list[YieldUnit]) -> list[dict]:
    return [{"serial": u.serial, "tool_kg": u.tool_kg, "group": GROUPS[u.held_out],
             "recordings_sha256": u.manifest_sha256} for u in units]


def run_yield(settings: YieldSettings, log: Log) -> tuple[Path, Path]:
    """Run one robot model's yield experiment; write its JSON entry and re-render the page."""
    if unknown := [r for r in settings.recipes if r not in RECIPES]:
        raise YieldError(f"unknown recipe(s) {unknown}; known: {', '.join(RECIPES)}")
    if unknown := [g for g in settings.groups if g not in GROUPS]:
        raise YieldError(f"unknown group(s) {unknown}; known: {', '.join(GROUPS)}")
    if settings.baseline is None and not settings.baseline_seeds:
        raise YieldError(f"no baseline for {settings.robot!r}: pass --baseline, or --baseline-seed to train one "
                         "on the source fleet's 'train' split")
    started, commit = time.perf_counter(), git_commit()
    source_config = load_fleet_config(settings.source_fleet)
    source, pool_manifest = source_pool(settings.source_fleet, settings.work, settings.workers, log)
    fleet_seed = pool_manifest["fleet"]["fleet_seed"]
    units = simulate_units(settings.robot, fleet_seed, settings.tuning, settings.held_out, settings.work,
                           settings.workers, twin=source_config.twin, log=log,
                           minutes=(settings.upload_minutes, settings.revisit_minutes),
                           held_out_flags=tuple(GROUPS.index(g) == 1 for g in settings.groups))
    baselines = seeded_baselines(settings.source_fleet, settings.baseline_seeds, settings.work, settings.workers, log)
    main_baseline = settings.baseline or baselines.pop(settings.baseline_seeds[0])
    results: dict[str, list[UnitResult]] = {}
    recipes = {}
    for name in settings.recipes:
        runs = [(RECIPES[name], main_baseline)] + [
            (RECIPES[name].model_copy(update={"name": f"{name}-baseline-s{seed}",
                                              "summary": f"{RECIPES[name].summary}; baseline seed {seed}"}), folder)
            for seed, folder in baselines.items()]
        for recipe, baseline in runs:
            recipes[recipe.name] = recipe
            results[recipe.name] = run_recipe(units, recipe, baseline, source, settings.work, settings.gates,
                                              settings.workers, log, commit)
    gates = load_gates(settings.gates)
    entry = {"settings": settings.model_dump(mode="json"), "commit": commit,
             "generated_utc": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
             "wall_s": time.perf_counter() - started, "fleet_seed": fleet_seed,
             "twin_config_sha256": pool_manifest["twin_config_sha256"],
             "baseline": str(main_baseline), "baseline_sha256": baseline_sha256(main_baseline),
             "pool_sha256": _digest(pool_manifest["recordings"]), "pool_files": len(source),
             "pool_minutes": sum(r["duration_s"] for r in pool_manifest["recordings"]) / 60.0,
             "upload_minutes": settings.upload_minutes, "revisit_minutes": settings.revisit_minutes,
             "tools_kg": list(UNIT_TOOLS_KG),
             "gates": gates.model_dump(mode="json"), "units": _unit_rows(units),
             "recipes": {n: r.model_dump(mode="json") for n, r in recipes.items()},
             "baselines": {f"seed{s}": {"path": str(p), "sha256": baseline_sha256(p)} for s, p in baselines.items()},
             "results": {n: [r.model_dump(mode="json") for r in rs] for n, rs in results.items()}}
    return write_page(settings.out, settings.robot, entry)


def merge_entry(old: dict | None, new: dict) -> dict:
    """Return `new` with what an earlier run of the same robot holds and this one did not run.

    Runs (recipe × baseline) and units this run did not touch keep their earlier results; each run
    keeps the command lines that made its results (`runs_by`)."""
    if old is None or old.get("baseline_sha256") != new["baseline_sha256"] or old.get("pool_sha256") != new[
            "pool_sha256"]:
        return {**new, "runs_by": {name: [new["settings"]["command"]] for name in new["results"]}}
    results = {name: list(rows) for name, rows in old["results"].items()}
    for name, rows in new["results"].items():
        by_serial = {r["serial"]: r for r in results.get(name, [])} | {r["serial"]: r for r in rows}
        results[name] = sorted(by_serial.values(), key=lambda r: r["serial"])
    runs_by = old.get("runs_by", {name: [old["settings"]["command"]] for name in old["results"]})
    for name in new["results"]:
        runs_by[name] = list(dict.fromkeys([*runs_by.get(name, []), new["settings"]["command"]]))
    return {**new, "results": results, "recipes": {**old["recipes"], **new["recipes"]},
            "baselines": {**old.get("baselines", {}), **new.get("baselines", {})}, "runs_by": runs_by}


def write_page(out: Path, robot: str, entry: dict | None) -> tuple[Path, Path]:
    """Merge `entry` (None: none) into the page's JSON under `robot`; render the page from the JSON."""
    from pipelines.experiments.yield_render import render_yield

    data_path = out.with_suffix(".json")
    if entry is None and not data_path.is_file():
        raise YieldError(f"no results at {data_path}: run the experiment once without --render-only")
    data = json.loads(data_path.read_text(encoding="utf-8")) if data_path.is_file() else {"robots": {}}
    if entry is not None:
        data["robots"][robot] = merge_entry(data["robots"].get(robot), entry)
    write_json_atomic(data_path, data, indent=1)
    notes = out.with_name(out.stem + "_notes.md")
    findings = notes.read_text(encoding="utf-8") if notes.is_file() else ""
    write_text_atomic(out, render_yield(data, findings))
    return out, data_path
