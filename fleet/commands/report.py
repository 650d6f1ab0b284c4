"""`fleet report`: rebuild a unit's acceptance report from stored results, and the line's index page.

    fleet report --serial SN [--out DIR]    HOME/units/SN/verdict.json + its job folder -> report.html + report.json
    fleet report index                      HOME/units/index.html, every unit newest first

Exit codes: 0 written, 2 error (no verdict, an unreadable job folder, an unknown schema version).
The station writes both when it has written a unit's verdict (`fleet.station.reports`).
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from fleet.station.reports import write_unit_reports
from registry.home import resolve_home

report_app = typer.Typer(help="Per-unit acceptance reports (HTML + JSON) and the index of the line.",
                         invoke_without_command=True, no_args_is_help=False)


@report_app.callback()
def report_cmd(
    ctx: typer.Context,
    serial: str | None = typer.Option(None, "--serial", help="unit serial: rebuild HOME/units/SN/report/"),
    out: Path | None = typer.Option(None, "--out", help="write report.html + report.json here instead"),
    home: Path | None = typer.Option(None, "--home", help="fleet state directory (default: FLEET_HOME)"),
) -> None:
    """Rebuild one unit's acceptance report (`--serial SN`), or run `fleet report index`."""
    if ctx.invoked_subcommand is not None:
        ctx.obj = resolve_home(home)
        return
    if serial is None:
        raise typer.BadParameter("give --serial SN, or run `fleet report index`", param_hint="--serial")
    from pipelines.report.model import ReportError
    from pipelines.report.verdict import VerdictError

    try:
        html, index = write_unit_reports(resolve_home(home), serial, out)
    except (VerdictError, ReportError) as exc:
        Console(stderr=True).print(f"error: {exc}", highlight=False, soft_wrap=True)
        raise typer.Exit(2) from None
    typer.echo(f"report: {html}\nindex:  {index}")


@report_app.command("index")
def index_cmd(
    ctx: typer.Context,
    home: Path | None = typer.Option(None, "--home", help="fleet state directory (default: FLEET_HOME)"),
) -> None:
    """Write HOME/units/index.html: every unit with its verdict, newest first, rejected/flagged filters."""
    from pipelines.report.render import write_index

    root: Path = resolve_home(home) if home is not None else ctx.obj
    path, entries, problems = write_index(root / "units")
    err = Console(stderr=True)
    for problem in problems:
        err.print(f"skipped: {problem}", highlight=False, soft_wrap=True)
    typer.echo(f"index: {path} ({len(entries)} unit(s))")
