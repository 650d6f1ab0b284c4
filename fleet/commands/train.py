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
    val_fraction: float = typer.Option(0.0, "--val-fraction", min=0.0, max=0.99,
                                              help="last share of each recording held out for the best "
                                              "checkpoint (0: train on all, as the paper; docs/real.md)"),
    onset_ignore_ms: float | None = typer.Option(None, "--onset-ignore-ms", min=0.0,
                                                 help="leave out training windows this long after a labelled "
                                                 "onset (hand-switch labels rise before the torque)"),
    scaler_quantile: float | None = typer.Option(None, "--scaler-quantile", min=0.0, max=0.49,
                                                 help="scale inputs on these quantiles, not min/max"),
    mob_policy: str = typer.Option("budget", "--mob-policy",
                                   help="mob thresholds: budget (k·σ for ≤ --mob-fp-budget FPn/h on the "
                                   "training free motion), ksigma (best training event F1) or paper"),
    mob_fp_budget: float = typer.Option(30.0, "--mob-fp-budget", min=0.1, help="false alarms per free hour"),
    export: bool = typer.Option(False, "--export", help="also write OUT/model.onnx (signed-artifact format)"),
    publish: str | None = typer.Option(None, "--publish", metavar="NAME",
                                       help="export and publish as the next version of baseline NAME"),
    alias: str | None = typer.Option(None, "--alias", help="alias to set on the published baseline"),
    actor: str | None = typer.Option(None, "--actor", help="who publishes, for the audit log"),
    home: Path | None = typer.Option(None, "--home", envvar="FLEET_HOME", help="fleet state directory (registry)"),
    threshold: float = typer.Option(0.99, "--threshold", help="alarm threshold written into the ONNX"),
) -> None:
    """Train a detector on labelled recordings and save it (load it with `fleet evaluate --model`).

    --export also writes its ONNX artifact; --publish NAME puts it in the registry as a baseline.
    """
    from pipelines.data.recording import RecordingError
    from pipelines.features import FeatureError
    from pipelines.models import DetectorError, NeuralDetector, detector_types
    from pipelines.train import TrainConfigError, train_detector

    known = detector_types()
    if detector not in known:
        raise fail(f"--detector: unknown detector {detector!r}; known: {', '.join(sorted(known))}")
    options: dict[str, object] = {}
    if issubclass(known[detector], NeuralDetector):
        options = {"preset": preset, "batch_size": batch_size, "lr": lr, "num_threads": threads,
                   "val_fraction": val_fraction, "onset_ignore_ms": onset_ignore_ms,
                   "scaler_quantile": scaler_quantile}
    elif detector == "mob":
        if mob_policy not in ("budget", "ksigma", "paper"):
            raise fail(f"--mob-policy: unknown policy {mob_policy!r}; use budget, ksigma or paper")
        options = {"policy": mob_policy, "fp_budget_per_h": mob_fp_budget}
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
    _report_mob_training(out)
    if export or publish:
        _export_and_publish(model, files, out, publish, alias=alias, actor=actor, home=home, threshold=threshold)


#: Below this share of training collisions detected, `fleet train --detector mob` warns that the fit is no use.
MOB_USEFUL_RECALL = 0.5


def _report_mob_training(out: Path) -> None:
    """For a MOB fit: print what its thresholds detect on the training recordings; warn when it is little."""
    import json

    from pipelines.train import TRAIN_CONFIG_FILE

    seen = json.loads((out / TRAIN_CONFIG_FILE).read_text(encoding="utf-8")).get("training_detection")
    if not seen or not seen["events"]:
        return
    console = Console()
    console.print(f"on its training recordings the fitted thresholds detect {seen['detected']} of {seen['events']} "
                  f"collisions at {seen['fpn_per_hour']:.0f} FPn/h", highlight=False, soft_wrap=True)
    if seen["detected"] < MOB_USEFUL_RECALL * seen["events"]:
        console.print("[yellow]warning:[/] the MOB detector misses most of the collisions it was fitted on: its "
                      "dynamics model leaves too large a residual on this robot for thresholds that keep the false-"
                      "alarm budget. Use a learned detector (--detector mnn), or a better identified model "
                      "(payload, friction).", highlight=False, soft_wrap=True)


def _export_and_publish(model: object, files: list[Path], out: Path, name: str | None, *, alias: str | None,
                        actor: str | None, home: Path | None, threshold: float) -> None:
    """Write OUT/model.onnx (parity-checked) and, with a NAME, publish it through the checked path."""
    import json

    from fleet.publish import publish_baseline
    from pipelines.data.recording import read_recording
    from pipelines.export import OnnxArtifactError, export_detector
    from pipelines.models import NeuralDetector
    from registry import Registry, RegistryError, default_actor

    if not isinstance(model, NeuralDetector):
        raise fail(f"--export: only learned detectors export to ONNX, not {type(model).__name__}")
    hashes = [d["content_sha256"] for d in json.loads((out / "train_config.json").read_text())["data"]]
    try:
        path = export_detector(model, out / "model.onnx", [read_recording(p) for p in files[:2]],
                               model_version=name or "baseline", threshold=threshold, cf_ms=3.0,
                               training_data_sha256=hashes)
        if name is not None:
            with Registry.open_home(home, create=False) as reg:
                manifest = publish_baseline(reg, path, out, name=name, actor=actor or default_actor(),
                                            training_data_sha256=hashes, model_version=name,
                                            threshold=threshold, alias=alias)
    except (OnnxArtifactError, RegistryError) as exc:
        raise fail(str(exc)) from None
    done = f"exported {path}" + (f"; published {manifest.ref}" if name is not None else "")
    Console().print(done, markup=False, highlight=False, soft_wrap=True)
