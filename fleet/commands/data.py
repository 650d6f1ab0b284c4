"""Top-level data verbs: `fleet import` (a real log into a recording) and `fleet inspect` (what is in it)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from fleet.errors import non_empty, user_errors

if TYPE_CHECKING:
    from pipelines.data.recording import Recording
    from pipelines.data.summary import RecordingSummary

_STAGES = {"reading": "reading the log", "observer": "computing τ_MOB (momentum observer)",
           "writing": "writing the recording"}


def import_cmd(
    source: Path = typer.Argument(..., help="log file to import (.csv or .parquet)"),
    out: Path = typer.Argument(..., help="recording to write (.parquet)"),
    map_file: Path = typer.Option(..., "--map", help="TOML column map (see deploy/import_maps/)"),
    urdf: Path = typer.Option(..., "--urdf", help="nominal robot model used by the momentum observer"),
    serial: str | None = typer.Option(None, "--serial", callback=non_empty, help="override the map's unit serial"),
    scenario: str | None = typer.Option(None, "--scenario", callback=non_empty, help="override the scenario name"),
) -> None:
    """Import a real controller log into a recording, computing τ_MOB with the given URDF."""
    from pipelines.data.importer import LogImportError, import_file
    from pipelines.data.recording import RecordingError
    from pipelines.data.summary import summarize
    from pipelines.dynamics.robot import RobotModelError

    console = Console()
    with user_errors(LogImportError, RecordingError, RobotModelError), \
            Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                     console=console, transient=True) as progress:
        task = progress.add_task("starting", total=None)

        def stage(name: str) -> None:
            progress.update(task, description=_STAGES.get(name, name))

        recording = import_file(source, map_file, urdf, out, serial=serial, scenario=scenario, progress=stage)
    console.print(f"wrote [bold]{out}[/] ({len(recording)} samples at {recording.header.rate_hz:g} Hz)",
                  soft_wrap=True)
    _print_summary(console, recording, summarize(recording))


def inspect_cmd(
    file: Path = typer.Argument(..., help="recording file (.parquet)"),
    as_json: bool = typer.Option(False, "--json", help="print header and summary as JSON"),
) -> None:
    """Print a recording's header and summary statistics (tracking errors, events, τ_MOB spread)."""
    from pipelines.data.recording import RecordingError, read_recording
    from pipelines.data.summary import summarize

    with user_errors(RecordingError):
        recording = read_recording(file)
    summary = summarize(recording)
    if as_json:
        payload = {"header": recording.header.model_dump(mode="json"),
                   "summary": summary.model_dump(mode="json")}
        typer.echo(json.dumps(payload, indent=2))
        return
    _print_summary(Console(), recording, summary)


def _fmt(value: float | None, digits: int = 2) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _header_table(recording: Recording, summary: RecordingSummary) -> Table:
    table = Table(title="recording", show_header=False, title_justify="left")
    header = recording.header
    rows = [("serial", header.serial), ("robot model", header.robot_model), ("source", header.source),
            ("scenario", header.scenario),
            ("tool", f"{header.tool_mass_kg:g} kg at {list(header.tool_com_m)} m"),
            ("rate", f"{header.rate_hz:g} Hz"), ("observer gain", f"{list(header.observer_gain)} 1/s"),
            ("urdf sha256", header.urdf_sha256[:16] + "…"), ("samples", str(summary.samples)),
            ("duration", f"{summary.duration_s:.1f} s (time span {summary.time_span_s:.1f} s)"),
            ("segments", str(summary.segments)),
            ("collision events", str(summary.events)), ("label fraction", f"{summary.label_fraction:.2%}"),
            ("free motion", f"{summary.free_motion_s:.1f} s")]
    rows += [(f"extra.{k}", str(v)) for k, v in sorted(header.extra.items())]
    for key, value in rows:
        table.add_row(key, value)
    return table


def _joint_table(summary: RecordingSummary) -> Table:
    table = Table(title="per joint", title_justify="left")
    for name in ("joint", "|q_d−q| mrad", "|q̇_d−q̇| mrad/s", "τ_MOB std free Nm", "τ_MOB p95 collision Nm"):
        table.add_column(name, justify="right")
    for j in summary.joints:
        table.add_row(str(j.joint), _fmt(j.tracking_error_mrad), _fmt(j.velocity_error_mrad_s),
                      _fmt(j.tau_mob_std_free_nm), _fmt(j.tau_mob_p95_collision_nm))
    return table


def _print_summary(console: Console, recording: Recording, summary: RecordingSummary) -> None:
    console.print(_header_table(recording, summary))
    console.print(_joint_table(summary))
