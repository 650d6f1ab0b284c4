"""`fleet experiment …`: regenerate one of the paper's comparison tables on a twin unit."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import typer
from rich.console import Console

from pipelines.data.recording import RecordingError
from pipelines.experiments.datasets import ExperimentDataError
from pipelines.experiments.runner import EXPERIMENTS, ExperimentError, RunSettings, run_experiments
from pipelines.experiments.training import ExperimentTrainingError
from pipelines.models.base import DetectorError
from pipelines.sim.config import SimConfigError

experiment_app = typer.Typer(
    help="Regenerate reference/003's single-robot tables on a twin unit, next to the paper's numbers.",
    no_args_is_help=True,
)

_DEFAULTS = {"robot": "ur5", "serial": "EXP-U1", "fleet_seed": 1}


def command_line(name: str, scale: float, out: Path, seeds: int, max_epochs: int | None, robot: str,
                 serial: str, fleet_seed: int) -> str:
    """Return the canonical command line that regenerates an experiment (recorded in its table)."""
    parts = [f"fleet experiment {name} --scale {scale:g} --out {out} --seeds {seeds}"]
    if max_epochs is not None:
        parts.append(f"--max-epochs {max_epochs}")
    for flag, value in (("robot", robot), ("serial", serial), ("fleet_seed", fleet_seed)):
        if value != _DEFAULTS[flag]:
            parts.append(f"--{flag.replace('_', '-')} {value}")
    return " ".join(parts)


def _run(name: str, scale: float, out: Path, seeds: int, max_epochs: int | None, work: Path, jobs: int,
         robot: str, serial: str, fleet_seed: int) -> None:
    console = Console()
    started = time.perf_counter()

    def log(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - started:7.1f} s[/] {message}", highlight=False)

    command = command_line(name, scale, out, seeds, max_epochs, robot, serial, fleet_seed)
    settings = RunSettings(scale=scale, out_dir=out, work_dir=work, seeds=seeds, max_epochs=max_epochs,
                           robot=robot, serial=serial, fleet_seed=fleet_seed, jobs=jobs, command=command)
    try:
        written = run_experiments([name], settings, log)
    except (ExperimentError, ExperimentDataError, ExperimentTrainingError, RecordingError, DetectorError,
            SimConfigError) as exc:
        Console(stderr=True).print(f"[bold red]error:[/] {exc}", highlight=False)
        raise typer.Exit(code=2) from None
    for path in written:
        console.print(f"wrote [bold]{path}[/]")


def _make_command(name: str, summary: str) -> Callable[..., None]:
    """Return the typer command of one experiment (typer reads its signature for the options)."""
    def command(
        scale: float = typer.Option(0.05, "--scale", help="share of the paper's data (1 = Tables I/II)"),
        out: Path = typer.Option(Path("docs/experiments"), "--out", help="folder for <experiment>.md/.json"),
        seeds: int = typer.Option(3, "--seeds", help="models per configuration (the paper averages 3)"),
        max_epochs: int | None = typer.Option(None, "--max-epochs", help="epoch cap (default: trainer's)"),
        work: Path = typer.Option(Path("runs/experiments"), "--work", help="cache of recordings and models"),
        jobs: int = typer.Option(2, "--jobs", help="processes for simulation and training"),
        robot: str = typer.Option(_DEFAULTS["robot"], "--robot", help="twin preset (ur5, m0609)"),
        serial: str = typer.Option(_DEFAULTS["serial"], "--serial", help="twin unit serial"),
        fleet_seed: int = typer.Option(_DEFAULTS["fleet_seed"], "--fleet-seed", help="twin fleet seed"),
    ) -> None:
        _run(name, scale, out, seeds, max_epochs, work, jobs, robot, serial, fleet_seed)

    command.__doc__ = summary
    return command


for _name, _spec in EXPERIMENTS.items():
    experiment_app.command(_name)(_make_command(_name, f"Table {_spec.paper_table}: {_spec.title}."))
experiment_app.command("all")(_make_command("all", "Every table above, sharing data and trained models."))
