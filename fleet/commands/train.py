"""`fleet train`: train a collision detector (mnn, fc, cnn1d or mob) on recordings into a folder."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from fleet.errors import fail, user_errors


def train_cmd(
    data: list[Path] = typer.Option(..., "--data", help="labelled recordings (.parquet), one or more"),
    more: list[Path] | None = typer.Argument(None, metavar="FILE...", help="further recordings",
                                             show_default=False),
    out: Path = typer.Option(..., "--out", help="folder for detector, config, checkpoint, curves"),
    detector: str = typer.Option("mnn", "--detector", help="detector type: mnn, fc, cnn1d or mob"),
    input_version: str = typer.Option("ver4", "--input", help="input version ver1..ver4 (learned detectors)"),
    max_epochs: int | None = typer.Option(None, "--max-epochs", min=1, help="epochs (default: the preset's)"),
    seed: int = typer.Option(0, "--seed", help="seed of initialization and shuffling"),
    preset: str = typer.Option("fast", "--preset", help="fast (batch 512, lr 1e-3 cosine) or paper"),
    batch_size: int | None = typer.Option(None, "--batch-size", min=2, help="override the preset's batch"),
    lr: float | None = typer.Option(None, "--lr", help="override the preset's learning rate"),
    threads: int = typer.Option(2, "--threads", min=1, help="torch CPU threads"),
) -> None:
    """Train a detector on labelled recordings and save it (load it with `fleet evaluate --model`)."""
    from pipelines.data.recording import RecordingError
    from pipelines.features import FeatureError
    from pipelines.models import DetectorError, NeuralDetector, detector_types
    from pipelines.train import TrainConfigError, train_detector

    known = detector_types()
    if detector not in known:
        raise fail(f"--detector: unknown detector {detector!r}; known: {', '.join(sorted(known))}")
    options: dict[str, object] = {}
    if issubclass(known[detector], NeuralDetector):
        options = {"preset": preset, "batch_size": batch_size, "lr": lr, "num_threads": threads}
    with user_errors(RecordingError, FeatureError, TrainConfigError, DetectorError):
        files = [*data, *(more or [])]
        model = train_detector(detector, input_version, files, out, max_epochs=max_epochs, seed=seed,
                               **{k: v for k, v in options.items() if v is not None})
    summary = model.config().get("training", {})
    line = f"trained {detector} → {out}"
    if summary:
        line += (f" ({summary['epochs_run']} epochs, {summary['train_windows']} training windows, "
                 f"best {summary['monitor']} {summary['best_score']:.4g})")
    Console().print(line, highlight=False, soft_wrap=True)
