"""`fleet experiment real`: detectors trained and judged on the real M0609 logs (docs/real.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console

from fleet.errors import user_errors

if TYPE_CHECKING:
    from pipelines.experiments.sim_to_real_results import SimToRealResult


def real_cmd(
    seeds: int = typer.Option(3, "--seeds", min=1, help="seeds 1..N of every learned recipe"),
    out: Path = typer.Option(Path("docs/real.md"), "--out", help="the page; its JSON is written beside it"),
    recipes: str = typer.Option("all", "--recipes", help="comma-separated recipe names, or 'all'"),
    ensembles: str = typer.Option("shipped,full-data", "--ensembles",
                                  help="recipes whose two-seed AND ensembles are added"),
    shared: Path | None = typer.Option(None, "--shared", help="shared folder (default $FLEET_SHARED or ../shared)"),
    work: Path = typer.Option(Path("runs/real"), "--work", help="cache of imported logs, models and scores"),
    notes: Path | None = typer.Option(None, "--notes", help="markdown inserted under Findings"),
    threads: int = typer.Option(1, "--threads", min=1, help="torch threads per training"),
    max_epochs: int | None = typer.Option(None, "--max-epochs", min=1, help="epoch cap of every learned recipe"),
    transfer: Path | None = typer.Option(None, "--transfer", help="sim-to-real result whose rows the page copies "
                                         "(default: real_transfer.json beside --out, when it is there)"),
) -> None:
    """Train and evaluate detectors on the real M0609 split (train: tool logs 1-6 + free; validation: 7-9)."""
    from pipelines.atomic import write_json_atomic, write_text_atomic
    from pipelines.data.recording import RecordingError
    from pipelines.experiments.real import RECIPES
    from pipelines.experiments.real_logs import RealLogsMissing
    from pipelines.experiments.real_render import render_real
    from pipelines.experiments.real_run import run_real
    from pipelines.models.base import DetectorError
    from pipelines.sim.runner import shared_folder
    from pipelines.train import TrainConfigError

    names = list(RECIPES) if recipes == "all" else [n.strip() for n in recipes.split(",") if n.strip()]
    command = f"fleet experiment real --seeds {seeds} --out {out}" + ("" if recipes == "all" else
                                                                       f" --recipes {recipes}")
    command += "" if max_epochs is None else f" --max-epochs {max_epochs}"
    command += "" if notes is None else f" --notes {notes}"
    command += "" if transfer is None else f" --transfer {transfer}"
    console = Console()
    with user_errors(RealLogsMissing, RecordingError, DetectorError, TrainConfigError, ValueError):
        transferred = _transfer_result(transfer, out)  # read first: a bad file fails before any training
        result = run_real(shared or shared_folder(), work, names, list(range(1, seeds + 1)), command,
                          ensembles=[n.strip() for n in ensembles.split(",")], threads=threads,
                          max_epochs=max_epochs,
                          log=lambda m: console.print(m, highlight=False))
        findings = notes.read_text().splitlines() if notes is not None else []
    write_json_atomic(out.with_suffix(".json"), result.model_dump(mode="json"))
    write_text_atomic(out, render_real(result, findings, transferred))
    console.print(f"wrote [bold]{out}[/] and {out.with_suffix('.json')}")


def _transfer_result(transfer: Path | None, out: Path) -> SimToRealResult | None:
    """The sim-to-real result to copy rows from: `transfer`, else real_transfer.json beside `out` if present."""
    from pipelines.experiments.sim_to_real_results import SimToRealResult

    path = transfer if transfer is not None else out.parent / "real_transfer.json"
    if transfer is None and not path.is_file():
        return None
    try:
        return SimToRealResult.model_validate_json(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"--transfer: no such file {path}") from None
    except ValueError as exc:
        raise ValueError(f"{path}: not a sim-to-real result this build reads ({str(exc).splitlines()[0]})") from None
