"""`fleet evaluate`: score recordings with a saved detector (or an AND ensemble) and print DD/DF/FPn."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console

from fleet.errors import finite, one_line, user_errors

if TYPE_CHECKING:
    from pipelines.data.recording import Recording


def evaluate_cmd(
    files: list[Path] = typer.Argument(..., help="recordings to score (.parquet)"),
    model: list[Path] = typer.Option(..., "--model", help="detector directory; repeat for a K-member AND ensemble"),
    threshold: float = typer.Option(0.99, "--threshold", callback=finite(0.0, 1.0, low_open=True),
                                    help="alarm when P(collision) exceeds this"),
    cf_ms: float = typer.Option(3.0, "--cf-ms", callback=finite(0.0),
                                help="continuous filter t_c in ms (0 or 1 = none)"),
    grace_ms: float = typer.Option(50.0, "--grace-ms", callback=finite(0.0),
                                   help="an alarm this long after a collision still detects it"),
    onset_tolerance_ms: float = typer.Option(0.0, "--onset-tolerance-ms", callback=finite(0.0),
                                             help="how early before the labelled onset an alarm still counts"),
    json_out: Path | None = typer.Option(None, "--json", help="write the full report as JSON here"),
) -> None:
    """Score recordings at their own rate and report events, DF, DD, FPn/h with 95 % bounds, per tool."""
    from pipelines.data.recording import RecordingError, read_recording
    from pipelines.evaluate import EvaluationInputError, render_report
    from pipelines.evaluate.scoring import evaluate_detectors
    from pipelines.models import DetectorError, load_detector

    with user_errors(DetectorError, RecordingError, EvaluationInputError):
        detectors = [load_detector(path) for path in model]
        recordings = [read_recording(path) for path in files]
        for path in model:
            warn_if_trained_elsewhere(path, files, recordings)
        report = evaluate_detectors(detectors, recordings, threshold=threshold, cf_ms=cf_ms, grace_ms=grace_ms,
                                    onset_tolerance_ms=onset_tolerance_ms)
    Console().print(render_report(report))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        tmp = json_out.with_name(f".{json_out.name}.tmp")
        tmp.write_text(json.dumps(report.model_dump(mode="json"), indent=2))
        tmp.replace(json_out)


def trained_on(model_dir: Path) -> list[dict]:
    """Return the training recordings a detector folder lists (serial, rate_hz, …), or [] if it lists none."""
    from pipelines.train.fit import TRAIN_CONFIG_FILE

    try:
        data = json.loads((model_dir / TRAIN_CONFIG_FILE).read_text()).get("data", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [d for d in data if isinstance(d, dict)] if isinstance(data, list) else []


def warn_if_trained_elsewhere(model_dir: Path, files: list[Path], recordings: list[Recording]) -> None:
    """Print one warning line per recording whose rate or robot model the detector never saw in training."""
    data = trained_on(model_dir)
    rates = {float(d["rate_hz"]) for d in data if "rate_hz" in d}
    robots = {str(d["robot_model"]) for d in data if "robot_model" in d}
    for path, recording in zip(files, recordings, strict=True):
        header = recording.header
        rate_off = bool(rates) and header.rate_hz not in rates
        robot_off = bool(robots) and header.robot_model not in robots
        if rate_off or robot_off:
            seen = ", ".join([*(f"{r:g} Hz" for r in sorted(rates)), *sorted(robots)])
            typer.secho("warning:", fg="yellow", bold=True, err=True, nl=False)
            typer.echo(" " + one_line(f"{model_dir} was trained on {seen} data, {path} is {header.rate_hz:g} Hz "
                                f"{header.robot_model} ({header.serial}); its DD/DF/FPn may not hold there"),
                       err=True)
