"""Training entry points: `train_detector` (any registered detector type) and `fit_neural` (Lightning).

A run writes into its output folder: the detector (detector.json with the fully resolved config,
model.pt, scaler.json), train_config.json (training config, data hashes, versions), the best
checkpoint (checkpoints/best.ckpt, lowest val_loss) and the learning curves (logs/metrics.csv).
Randomness is explicit: network initialization and batch shuffling take torch.Generators seeded
from `seed`; deterministic algorithms are on for the run and restored afterwards, as are the torch
thread count and Lightning's log level.
"""

from __future__ import annotations

import contextlib
import logging
import platform
import sys
import tempfile
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import lightning
import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger

from pipelines.atomic import write_json_atomic
from pipelines.data.recording import Recording, content_hash, read_recording
from pipelines.models.base import Detector, detector_types
from pipelines.models.mob import MOBConfig, MOBFrictionDetector
from pipelines.models.networks import build_network
from pipelines.models.neural import NeuralDetector
from pipelines.train.config import TrainConfig, TrainConfigError, resolve_config
from pipelines.train.data import WindowDataModule
from pipelines.train.mob_fit import fit_mob
from pipelines.train.module import ClassifierModule

ARCH_KEYS = frozenset({"concat_layers", "hidden", "module_layers", "channels"})
TRAIN_CONFIG_FILE = "train_config.json"
CHECKPOINT_DIR = "checkpoints"
LOG_DIR = "logs"


@contextlib.contextmanager
def training_context(config: TrainConfig) -> Iterator[None]:
    """Apply the run's torch threads and deterministic flag and quiet Lightning; restore all after."""
    threads = torch.get_num_threads()
    deterministic = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    loggers = [logging.getLogger(n) for n in ("lightning.pytorch", "lightning.fabric")]
    levels = [lg.level for lg in loggers]
    try:
        if config.num_threads:
            torch.set_num_threads(config.num_threads)
        for lg in loggers:
            lg.setLevel(logging.WARNING)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", module=r"lightning\..*")
            yield
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic, warn_only=warn_only)
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _trainer(config: TrainConfig, root: Path, monitor: str, steps: int, validate: bool,
             callbacks: Sequence[pl.Callback] = ()) -> pl.Trainer:
    checkpoint = ModelCheckpoint(dirpath=root / CHECKPOINT_DIR, filename="best", monitor=monitor, mode="min",
                                 save_top_k=1, auto_insert_metric_name=False, enable_version_counter=False)
    return pl.Trainer(accelerator="cpu", devices=1, max_epochs=config.max_epochs, default_root_dir=root,
                      logger=CSVLogger(save_dir=root, name="", version=LOG_DIR), callbacks=[checkpoint, *callbacks],
                      enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
                      deterministic=config.deterministic, log_every_n_steps=max(1, min(50, steps)),
                      limit_val_batches=None if validate else 0)


def fit_neural(detector: NeuralDetector, recordings: Sequence[Recording], out_dir: str | Path | None = None,
               preset: str = "fast", warm_start: bool = False, **options: Any) -> dict[str, Any]:
    """Train `detector`'s network on labelled recordings with Lightning; return the run summary.

    A fresh network is initialized from `seed` (default: the detector's) unless `warm_start`, which
    keeps the current weights and scaler (fine-tuning). Options are TrainConfig fields.
    """
    options.setdefault("seed", detector.seed)
    config = resolve_config(preset, **options)
    with training_context(config):
        if not warm_start or detector.scaler is None:
            detector.seed = config.seed
            detector.network = build_network(detector.network_kind, detector.network.n_features,
                                             seed=config.seed, **detector.arch)
        data = WindowDataModule(recordings, detector.input_version, config,
                                scaler=detector.scaler if warm_start else None)
        steps = max(1, len(data.train_set) // config.batch_size)
        module = ClassifierModule(detector.network, config, steps_per_epoch=steps)
        with contextlib.ExitStack() as stack:
            root = Path(out_dir) if out_dir is not None else Path(stack.enter_context(
                tempfile.TemporaryDirectory()))
            monitor = "val_loss" if data.has_validation else "train_loss"
            trainer = _trainer(config, root, monitor, steps, data.has_validation)
            trainer.fit(module, datamodule=data)
            best = trainer.checkpoint_callback.best_model_path  # type: ignore[union-attr]
            best_score = trainer.checkpoint_callback.best_model_score  # type: ignore[union-attr]
            _load_best(detector, best)
    detector.scaler = data.scaler
    summary = {"config": config.model_dump(mode="json"), "warm_start": warm_start, "monitor": monitor,
               "best_score": None if best_score is None else float(best_score),
               "best_checkpoint": f"{CHECKPOINT_DIR}/{Path(best).name}" if out_dir and best else None,
               "epochs_run": trainer.current_epoch, "steps_per_epoch": steps,
               "train_windows": len(data.train_set), "val_windows": len(data.val_set),
               "train_collision_ratio": data.train_set.collision_ratio,
               "curves": f"{LOG_DIR}/metrics.csv" if out_dir is not None else None}
    detector.training_config = summary
    return summary


def _load_best(detector: NeuralDetector, path: str) -> None:
    if not path:
        return
    state = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
    prefix = "network."
    detector.network.load_state_dict({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})


def _as_recordings(recordings: Sequence[Recording | str | Path]) -> list[Recording]:
    return [r if isinstance(r, Recording) else read_recording(r) for r in recordings]


def _split_options(detector: str, hparams: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    arch = {k: v for k, v in hparams.items() if k in ARCH_KEYS}
    train = {k: v for k, v in hparams.items() if k not in ARCH_KEYS}
    unknown = set(train) - set(TrainConfig.model_fields) - {"preset", "warm_start"}
    if unknown:
        raise TrainConfigError(f"unknown option(s) {sorted(unknown)} for {detector}; architecture options: "
                               f"{sorted(ARCH_KEYS)}, training options: {sorted(TrainConfig.model_fields)}")
    return arch, train


def _build(detector: str, input_version: str, seed: int, hparams: dict[str, Any]) -> tuple[Detector, dict]:
    types = detector_types()
    if detector not in types:
        raise TrainConfigError(f"unknown detector {detector!r}; known: {sorted(types)}")
    cls = types[detector]
    if issubclass(cls, NeuralDetector):
        arch, train = _split_options(detector, hparams)
        return cls(input_version, seed=seed, arch=arch), {"seed": seed, **train}
    if detector == "mob":
        return cls(MOBConfig(**hparams)), {}  # type: ignore[call-arg]
    return cls(**hparams), {}


def train_detector(detector: str = "mnn", input_version: str = "ver4",
                   recordings: Sequence[Recording | str | Path] = (), out_dir: str | Path | None = None,
                   max_epochs: int | None = None, seed: int = 0, **hparams: Any) -> Detector:
    """Train a detector of a registered type on labelled recordings (objects or files) and save it.

    Neural types ('mnn', 'fc', 'cnn1d') train with Lightning; `hparams` are architecture options
    (concat_layers, hidden, …) and TrainConfig fields (preset, batch_size, lr, …). Other types
    ('mob') are fitted by their own `fit`; for 'mob' the hparams are MOBConfig fields and the input
    version does not apply, and the saved config also says what the fitted thresholds detect on
    the training recordings (`training_detection`). Returns the trained detector, saved in
    `out_dir` when given.
    """
    recs = _as_recordings(recordings)
    model, options = _build(detector, input_version, seed, hparams)
    fitted: dict[str, Any] = {}
    if isinstance(model, NeuralDetector):
        fit_neural(model, recs, out_dir=out_dir, max_epochs=max_epochs, **options)
    elif isinstance(model, MOBFrictionDetector):
        training = fit_mob(model, recs)["training"]
        fitted = {} if training is None else {"training_detection": training}
    else:
        raise TrainConfigError(f"no training procedure for detector type {detector!r}")
    if out_dir is not None:
        out = Path(out_dir)
        model.save(out)
        write_json_atomic(out / TRAIN_CONFIG_FILE, {**_resolved(model, detector, input_version, recs), **fitted})
    return model


def training_software() -> dict[str, str]:
    """Return the versions of what trains and exports a model: python, numpy, torch, lightning, onnx, onnxruntime."""
    import numpy
    import onnx
    import onnxruntime

    return {"python": sys.version.split()[0], "numpy": numpy.__version__, "torch": torch.__version__,
            "lightning": lightning.__version__, "onnx": onnx.__version__, "onnxruntime": onnxruntime.__version__,
            "platform": platform.platform()}


def _resolved(model: Detector, detector: str, input_version: str,
              recs: Sequence[Recording]) -> dict[str, Any]:
    data = [{"serial": r.header.serial, "scenario": r.header.scenario, "tool_mass_kg": r.header.tool_mass_kg,
             "rate_hz": r.header.rate_hz, "samples": len(r), "content_sha256": content_hash(r)} for r in recs]
    versions = training_software()
    neural = isinstance(model, NeuralDetector)
    return {"detector": detector, "input_version": input_version if neural else None,
            "config": model.config(), "data": data, "versions": versions}
