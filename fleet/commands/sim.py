"""`fleet sim`: the digital twin from the command line (one unit's session, or a whole fleet)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from fleet.errors import finite, non_empty, user_errors

if TYPE_CHECKING:
    from pipelines.sim.config import TwinConfig

sim_app = typer.Typer(help="Digital twin: simulate a unit's session or a whole fleet.", no_args_is_help=True)


def _errors() -> tuple[type[Exception], ...]:
    """The exceptions a user's input (config, URDF, output path) can cause in the twin."""
    from pipelines.data.recording import RecordingError
    from pipelines.dynamics.robot import RobotModelError
    from pipelines.sim.config import SimConfigError

    return SimConfigError, RecordingError, RobotModelError


def _progress(console: Console) -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TaskProgressColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    )


def _twin(robot: str, urdf: Path | None, config: Path | None) -> TwinConfig:
    from pipelines.sim.config import SimConfigError, twin_config

    twin = twin_config(robot, urdf)
    if config is None:
        return twin
    try:
        overrides = tomllib.loads(config.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SimConfigError(f"{config}: cannot read twin overrides ({exc})") from exc
    return twin.with_overrides(overrides.get("twin", overrides))


@sim_app.command("unit")
def unit_cmd(
    serial: str = typer.Option(
        ..., "--serial", callback=non_empty, help="unit serial number (with the seed it defines the unit)"
    ),
    out: Path = typer.Option(..., "--out", help="recording to write (.parquet)"),
    robot: str = typer.Option("ur5", "--robot", help="robot model preset: ur5 or m0609"),
    scenario: str = typer.Option(
        "free_motion", "--scenario", help="scenario name (see `fleet sim scenarios`)"
    ),
    tool_kg: float = typer.Option(
        0.0, "--tool-kg", callback=finite(0.0), help="tool mass at the flange, kg (declared to the model)"
    ),
    minutes: float = typer.Option(1.0, "--minutes", callback=finite(0.0, low_open=True),
                                  help="session length, minutes of 1 kHz data"),
    seed: int = typer.Option(0, "--seed", help="fleet seed: the same serial and seed give the same unit"),
    session: str = typer.Option("0", "--session", callback=non_empty,
                                help="session name: another name, other moves and noise"),
    urdf: Path | None = typer.Option(None, "--urdf", help="URDF of the arm (default: the preset's model)"),
    config: Path | None = typer.Option(None, "--config", help="TOML with twin config overrides"),
) -> None:
    """Simulate one session of one unit and write its recording (source='sim', truth_* columns)."""
    import numpy as np

    from pipelines.data.recording import write_recording
    from pipelines.sim.runner import Session, simulate

    console = Console()
    with user_errors(*_errors()):
        twin = _twin(robot, urdf, config)
        spec = Session(serial, seed, scenario, tool_kg, minutes * 60.0, session=session)
        with _progress(console) as progress:
            task = progress.add_task(f"{serial} {scenario} {tool_kg:g} kg", total=1.0)

            def tick(phase: str, fraction: float) -> None:
                progress.update(
                    task,
                    completed=fraction if phase == "physics" else 1.0,
                    description=f"{serial} {scenario} {tool_kg:g} kg: {phase}",
                )

            recording = simulate(twin, spec, progress=tick)
            write_recording(recording, out)
    events = int(np.count_nonzero(np.diff(recording.collision.astype(np.int8)) == 1))
    console.print(
        f"wrote [bold]{out}[/]: {len(recording)} samples at {recording.header.rate_hz:g} Hz, "
        f"{events} collision events, {100 * recording.collision.mean():.1f} % labelled",
        soft_wrap=True,
    )


@sim_app.command("fleet")
def fleet_cmd(
    config: Path = typer.Option(..., "--config", help="fleet TOML (see deploy/fleet_small.toml)"),
    out: Path = typer.Option(..., "--out", help="output folder for recordings and manifest.json"),
    workers: int = typer.Option(1, "--workers", min=1, help="simulation processes to run at once"),
) -> None:
    """Simulate every unit and session of a fleet config; write recordings and a manifest."""
    from pipelines.sim.fleet import load_fleet_config, plan_fleet, run_fleet

    console = Console()
    with user_errors(*_errors()):
        fleet = load_fleet_config(config)
        jobs = plan_fleet(fleet)
        total_s = sum(j.session.duration_s for j in jobs)
        with _progress(console) as progress:
            task = progress.add_task(f"{len(jobs)} recordings, {total_s / 60:.1f} min", total=total_s)
            manifest = run_fleet(
                fleet, out, workers=workers, on_done=lambda e: progress.advance(task, e["duration_s"])
            )
    _print_fleet(Console(width=max(console.width, 120)), fleet.fleet_seed, manifest)


def _print_fleet(console: Console, seed: int, manifest: Path) -> None:
    from pipelines.sim.fleet import read_manifest

    entries = read_manifest(manifest)["recordings"]
    table = Table(title=f"fleet seed {seed}: {len(entries)} recordings")
    for column in ("serial", "role", "split", "scenario", "tools kg", "minutes", "events", "labels %"):
        table.add_column(column)
    groups: dict[tuple[str, ...], list[dict]] = {}
    for e in entries:
        groups.setdefault((e["serial"], e["role"], e["split"], e["scenario"]), []).append(e)
    for key, items in groups.items():
        minutes = sum(i["duration_s"] for i in items) / 60
        labels = sum(i["label_fraction"] * i["samples"] for i in items) / sum(i["samples"] for i in items)
        tools = " ".join(sorted({f"{i['tool_kg']:g}" for i in items}, key=float))
        table.add_row(
            *key,
            tools,
            f"{minutes:.1f}",
            str(sum(i["collision_events"] for i in items)),
            f"{100 * labels:.1f}",
        )
    console.print(table)
    console.print(f"manifest: [bold]{manifest}[/]", soft_wrap=True)


@sim_app.command("scenarios")
def scenarios_cmd() -> None:
    """List the registered scenarios and their tags."""
    from pipelines.sim.scenarios import SCENARIOS

    console = Console()
    for name in SCENARIOS.names():
        spec = SCENARIOS.get(name)
        console.print(
            f"{name:20s} [{', '.join(sorted(spec.tags))}] {(spec.plan.__doc__ or '').strip()}",
            soft_wrap=True,
            highlight=False,
            markup=False,
        )
