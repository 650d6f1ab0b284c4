"""`fleet experiment yield`: the first-pass yield of new twin units at the default gates."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import typer
from rich.console import Console

from fleet.errors import user_errors

DEFAULT_BASELINES = {"ur5": Path("deploy/baselines/mnn-ur5-twin")}
DEFAULT_SOURCE_FLEETS = {"ur5": Path("pipelines/sim/fleets/transfer.toml"),
                         "m0609": Path("pipelines/sim/fleets/yield_m0609.toml")}


def yield_command_line(robot: str, baseline: Path | None, source_fleet: Path, tuning: int, held_out: int,
                       recipes: list[str], groups: list[str], out: Path, baseline_seeds: Sequence[int] = ()) -> str:
    """Return the canonical command line of one run (recorded in the page)."""
    words = ["fleet experiment yield", f"--robot {robot}"]
    words += [f"--baseline {baseline}"] if baseline not in (None, DEFAULT_BASELINES.get(robot)) else []
    words += [f"--source-fleet {source_fleet}"] if source_fleet != DEFAULT_SOURCE_FLEETS.get(robot) else []
    words += [f"--tuning {tuning}", f"--held-out {held_out}", *(f"--recipe {r}" for r in recipes)]
    words += [f"--group {g}" for g in groups] if set(groups) != {"tuning", "held-out"} else []
    words += [f"--baseline-seed {s}" for s in baseline_seeds]
    return " ".join(words + [f"--out {out}"])


def yield_cmd(
    robot: str = typer.Option("ur5", "--robot", help="twin robot preset of the new units"),
    baseline: Path | None = typer.Option(None, "--baseline", help="baseline detector folder (default: the "
                                         "committed one of the robot; without one, the first --baseline-seed)"),
    source_fleet: Path | None = typer.Option(None, "--source-fleet", help="fleet TOML of the baseline's source "
                                             "units; its 'pool' split gives the jobs' source collisions"),
    tuning: int = typer.Option(20, "--tuning", min=0, help="units looked at while changing the recipe"),
    held_out: int = typer.Option(20, "--held-out", min=0, help="units only reported, never tuned on"),
    recipe: list[str] = typer.Option(["search-up-20", "top-down-40"], "--recipe", help="recipes to run (repeat)"),
    group: list[str] = typer.Option(["tuning", "held-out"], "--group", help="unit groups to run (repeat)"),
    baseline_seed: list[int] = typer.Option([], "--baseline-seed", help="also train a baseline with this seed on "
                                            "the source fleet's 'train' split and run the recipes on it (repeat)"),
    gates: Path | None = typer.Option(None, "--gates", help="gate file (default: the packaged gates)"),
    work: Path = typer.Option(Path("runs/yield"), "--work", help="cache of units, pool and jobs (per robot)"),
    out: Path = typer.Option(Path("docs/experiments/yield.md"), "--out", help="the page; its JSON goes beside it"),
    workers: int = typer.Option(2, "--workers", min=1, help="jobs (and simulations) at once, 1 thread each"),
    render_only: bool = typer.Option(False, "--render-only", help="only re-render the page from its JSON"),
) -> None:
    """Run N new twin units through the shipped fine-tune job: per-unit verdicts and the yield with its interval."""
    from pipelines.data.recording import RecordingError
    from pipelines.experiments.yield_experiment import YieldError, YieldSettings, run_yield, write_page
    from pipelines.jobs.finetune_job import FinetuneJobError
    from pipelines.models.base import DetectorError
    from pipelines.sim.config import SimConfigError

    console, started = Console(), time.perf_counter()

    def log(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - started:7.1f} s[/] {message}", highlight=False)

    with user_errors(YieldError, FinetuneJobError, RecordingError, DetectorError, SimConfigError):
        if render_only:
            md, js = write_page(out, robot, None)
        else:
            baseline = baseline or DEFAULT_BASELINES.get(robot)
            source_fleet = source_fleet or DEFAULT_SOURCE_FLEETS.get(robot)
            if source_fleet is None:
                raise YieldError(f"no committed source fleet for {robot!r}: pass --source-fleet")
            settings = YieldSettings(robot=robot, baseline=baseline, source_fleet=source_fleet, tuning=tuning,
                                     held_out=held_out, recipes=tuple(recipe), groups=tuple(group),
                                     baseline_seeds=tuple(baseline_seed),
                                     work=work / robot, out=out, gates=gates, workers=workers,
                                     command=yield_command_line(robot, baseline, source_fleet, tuning, held_out,
                                                                recipe, group, out, baseline_seed))
            md, js = run_yield(settings, log)
    console.print(f"wrote [bold]{md}[/] and [bold]{js}[/]")
