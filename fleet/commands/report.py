"""`fleet report`: rebuild a unit's acceptance report from stored results, and the line's index page.

    fleet report --serial SN [--out DIR]    HOME/units/SN/verdict.json + its job folder -> report.html + report.json
    fleet report index                      HOME/units/index.html, every unit newest first

Exit codes: 0 written, 2 error (no verdict, an unreadable job folder, an unknown schema version).
The station calls `write_unit_reports(home, serial)` when it has written a unit's verdict.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console

from registry.home import registry_root, resolve_home

if TYPE_CHECKING:
    from pipelines.report.build import Lineage

report_app = typer.Typer(help="Per-unit acceptance reports (HTML + JSON) and the index of the line.",
                         invoke_without_command=True, no_args_is_help=False)


def lineage(home: Path, model_name: str, version: int | str) -> Lineage | None:
    """Return the registry's lineage of `model_name:version` under HOME/registry, or None where it has none."""
    from pipelines.report.build import Lineage
    from registry.api import Registry
    from registry.db import DB_FILE
    from registry.errors import RegistryError

    if not (registry_root(home) / DB_FILE).is_file():  # never create a registry just to read one
        return None
    try:
        with Registry(registry_root(home)) as reg:
            m = reg.resolve(f"{model_name}:{version}")
    except (RegistryError, ValueError, OSError):
        return None
    return Lineage(name=m.name, version=m.version, sha256=m.artifact.sha256,
                   parent=f"{m.parent.name}:{m.parent.version}" if m.parent else None,
                   signed_by=m.signature.key_id if m.signature else None, published_at=m.created_at)


def write_unit_reports(home: Path, serial: str, out: Path | None = None) -> tuple[Path, Path]:
    """Build SN's report from HOME/units/SN/verdict.json and its job folder; write it and the index page.

    Returns (report.html, index.html). Raises VerdictError / ReportError with a reason on bad inputs.
    """
    from fleet.version_info import version_info
    from pipelines.report.build import build_report
    from pipelines.report.render import write_index, write_unit_report
    from pipelines.report.verdict import VERDICT_FILE, read_verdict, unit_dir

    folder = unit_dir(home, serial)
    verdict = read_verdict(folder / VERDICT_FILE)
    model = verdict.model
    found = lineage(home, model.name, model.version) if model is not None else None
    report = build_report(verdict, lineage=found, environment=version_info())
    html, _ = write_unit_report(report, out or folder / "report")
    index, _, _ = write_index(home / "units")
    return html, index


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
def index_cmd(ctx: typer.Context) -> None:
    """Write HOME/units/index.html: every unit with its verdict, newest first, rejected/flagged filters."""
    from pipelines.report.render import write_index

    home: Path = ctx.obj
    path, entries, problems = write_index(home / "units")
    err = Console(stderr=True)
    for problem in problems:
        err.print(f"skipped: {problem}", highlight=False, soft_wrap=True)
    typer.echo(f"index: {path} ({len(entries)} unit(s))")
