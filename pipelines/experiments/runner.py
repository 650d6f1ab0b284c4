"""Run experiments end to end: twin data → trained models (seeds) → test scores → tables beside the paper.

``run_experiments(['structure', 'existing'], settings)`` records (or reuses) the unit's Table I/II
data at ``settings.scale``, trains every model the chosen tables need once per seed (models shared
between tables are trained once), scores the test set, evaluates each table line per seed and
writes ``<out>/<experiment>.md`` (twin and paper side by side) and ``<out>/<experiment>.json``.
"""

from __future__ import annotations

import datetime as _dt
import subprocess
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipelines.atomic import write_text_atomic
from pipelines.experiments import amount, existing, fp_handling, inputs, structure, thresholds
from pipelines.experiments.datasets import TwinDataset, build_dataset
from pipelines.experiments.paper import table
from pipelines.experiments.render import render_markdown
from pipelines.experiments.results import ExperimentResult, Provenance
from pipelines.experiments.scoring import TestSet, evaluate_variant, member_sets, score_test_set
from pipelines.experiments.spec import CF_MS, GRACE_MS, THRESHOLD, ExperimentSpec, ModelSpec
from pipelines.experiments.training import train_models

__all__ = ["EXPERIMENTS", "ExperimentError", "RunSettings", "evaluate_experiment", "needed_models",
           "run_experiments", "write_outputs"]

EXPERIMENTS: dict[str, ExperimentSpec] = {m.SPEC.name: m.SPEC for m in (
    structure, inputs, amount, existing, fp_handling, thresholds)}
REPO_ROOT = Path(__file__).resolve().parents[2]


class ExperimentError(ValueError):
    """An experiment request that cannot run (unknown experiment name, bad seeds or epochs)."""


@dataclass(frozen=True)
class RunSettings:
    """How to run: data scale, seeds, epoch cap, twin unit, folders, pool size and the command line."""

    scale: float
    out_dir: Path
    work_dir: Path
    seeds: int = 3
    max_epochs: int | None = None
    robot: str = "ur5"
    serial: str = "EXP-U1"
    fleet_seed: int = 1
    jobs: int = 2
    twin: dict[str, Any] = field(default_factory=dict)
    command: str = ""

    def check(self) -> None:
        """Raise ExperimentError for seeds < 1, epochs < 1 or jobs < 1."""
        if self.seeds < 1:
            raise ExperimentError(f"--seeds must be >= 1, got {self.seeds}")
        if self.max_epochs is not None and self.max_epochs < 1:
            raise ExperimentError(f"--max-epochs must be >= 1, got {self.max_epochs}")
        if self.jobs < 1:
            raise ExperimentError(f"--jobs must be >= 1, got {self.jobs}")


def resolve(names: Sequence[str]) -> list[ExperimentSpec]:
    """Return the experiment specs for CLI names ('all' = every experiment, in table order)."""
    if "all" in names:
        return list(EXPERIMENTS.values())
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise ExperimentError(f"unknown experiment {unknown[0]!r}; known: {', '.join(EXPERIMENTS)}, all")
    return [EXPERIMENTS[n] for n in dict.fromkeys(names)]


def needed_models(specs: Sequence[ExperimentSpec], seeds: int) -> list[tuple[ModelSpec, int]]:
    """Return every (model configuration, seed) the experiments evaluate, each once, in table order."""
    keys: dict[tuple[ModelSpec, int], None] = {}
    for spec in specs:
        for variant in spec.variants:
            for combo in member_sets(variant, seeds):
                keys.update({(variant.model, s): None for s in combo})
    return list(keys)


def git_commit(root: Path = REPO_ROOT) -> str:
    """Return `git rev-parse --short HEAD`, marked '+uncommitted' when tracked files differ from HEAD.

    docs/ is left out of the comparison: the tables a run has already written there are its output,
    not code that made its numbers.
    """
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                              text=True, check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", ".", ":(exclude)docs"], cwd=root,
                               capture_output=True, timeout=10).returncode != 0
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return head + ("+uncommitted" if dirty else "")


def provenance(settings: RunSettings, dataset: TwinDataset, wall_s: float | None) -> Provenance:
    """Return the provenance block of a run: command, commit, scale, twin hash, seeds, data minutes."""
    return Provenance(
        command=settings.command, commit=git_commit(),
        generated_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        scale=dataset.scale, robot=dataset.robot, serial=dataset.serial, fleet_seed=dataset.fleet_seed,
        twin_config_sha256=dataset.twin_config_sha256, seeds=list(range(settings.seeds)),
        max_epochs=settings.max_epochs, threshold=THRESHOLD, grace_ms=GRACE_MS, cf_ms=CF_MS,
        train_minutes=dataset.minutes("train"), test_minutes=dataset.minutes("test"), wall_s=wall_s,
    )


def evaluate_experiment(spec: ExperimentSpec, test: TestSet, seeds: int,
                        prov: Provenance) -> ExperimentResult:
    """Evaluate every line of one experiment on the scored test set."""
    variants = [evaluate_variant(v, test, seeds) for v in spec.variants]
    return ExperimentResult(experiment=spec.name, paper_table=spec.paper_table, provenance=prov,
                            variants=variants)


def write_outputs(result: ExperimentResult, spec: ExperimentSpec, out_dir: Path) -> tuple[Path, Path]:
    """Write `<experiment>.md` (the table beside the paper's) and `<experiment>.json` atomically."""
    md = Path(out_dir) / f"{spec.name}.md"
    js = Path(out_dir) / f"{spec.name}.json"
    write_text_atomic(js, result.model_dump_json(indent=1) + "\n")
    write_text_atomic(md, render_markdown(result, spec, table(spec.paper_table)))
    return md, js


def run_experiments(names: Sequence[str], settings: RunSettings,
                    log: Callable[[str], None] = lambda _: None) -> list[Path]:
    """Run the named experiments (or 'all') end to end; return the Markdown files written."""
    settings.check()
    specs = resolve(names)
    started = time.perf_counter()
    log(f"twin data at scale {settings.scale:g}, unit {settings.serial} (cache: {settings.work_dir})")
    dataset = build_dataset(settings.work_dir, settings.serial, settings.fleet_seed, settings.scale,
                            settings.robot, settings.twin, jobs=settings.jobs)
    keys = needed_models(specs, settings.seeds)
    model_dirs = train_models(settings.work_dir, dataset, keys, settings.max_epochs, settings.jobs, log)
    log(f"scoring {len(dataset.test)} test recordings with {len(model_dirs)} models")
    test = score_test_set(dataset, model_dirs)
    written = []
    for spec in specs:
        prov = provenance(settings, dataset, time.perf_counter() - started)
        md, _ = write_outputs(evaluate_experiment(spec, test, settings.seeds, prov), spec, settings.out_dir)
        log(f"wrote {md}")
        written.append(md)
    return written
