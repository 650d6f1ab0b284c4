"""`fleet evaluate`: score recordings with a saved detector (or an AND ensemble) and print DD/DF/FPn."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console

from pipelines.data.recording import RecordingError, read_recording
from pipelines.evaluate import EvaluationInputError, render_report
from pipelines.evaluate.scoring import evaluate_detectors
from pipelines.models import DetectorError, load_detector


def evaluate_cmd(
    files: list[Path] = typer.Argument(..., help="recordings to score (.parquet)"),
    model: list[Path] = typer.Option(..., "--model", help="detector directory; repeat for a K-member AND ensemble"),
    threshold: float = typer.Option(0.99, "--threshold", help="alarm when P(collision) exceeds this"),
    cf_ms: float = typer.Option(3.0, "--cf-ms", help="continuous filter t_c in ms (1 = none)"),
    grace_ms: float = typer.Option(50.0, "--grace-ms", help="an alarm this long after a collision still detects it"),
    onset_tolerance_ms: float = typer.Option(0.0, "--onset-tolerance-ms",
                                             help="how early before the labelled onset an alarm still counts"),
    json_out: Path | None = typer.Option(None, "--json", help="write the full report as JSON here"),
) -> None:
    """Score recordings at their own rate and report events, DF, DD, FPn/h with 95 % bounds, per tool."""
    err = Console(stderr=True)
    try:
        detectors = [load_detector(path) for path in model]
        recordings = [read_recording(path) for path in files]
        report = evaluate_detectors(detectors, recordings, threshold=threshold, cf_ms=cf_ms, grace_ms=grace_ms,
                                    onset_tolerance_ms=onset_tolerance_ms)
    except (DetectorError, RecordingError, EvaluationInputError) as exc:
        err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        raise typer.Exit(code=2) from None
    Console().print(render_report(report))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        tmp = json_out.with_name(f".{json_out.name}.tmp")
        tmp.write_text(json.dumps(report.model_dump(mode="json"), indent=2))
        tmp.replace(json_out)
