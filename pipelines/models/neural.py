"""Learned collision detectors (MNN, FC, 1D-CNN) behind the Detector interface.

A NeuralDetector holds a network, the input version and the min–max scaler fitted on its training
data. `score` runs at the recording's own rate: every sample k gets the window (k, k − 10 ms, …,
k − 40 ms), windows are scored in large batches under `torch.inference_mode` with BatchNorm in eval
(folded into the weights), p(collision) = softmax(logits)[:, 1], and samples without a full window
(the first 40 ms of each segment) score 0. Saved state: `model.pt` (state_dict), `scaler.json`.
"""

from __future__ import annotations

import inspect
import os
import tempfile
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from pipelines.data.recording import Recording
from pipelines.features import (
    DEFAULT_INPUT_VERSION,
    N_STEPS,
    STEP_S,
    FeatureError,
    MinMaxScaler,
    feature_names,
    input_features_block,
    n_features,
    valid_window_mask,
    window_spacing,
    window_span,
    windows_feature_major,
)
from pipelines.models.base import Detector, DetectorError, register_detector
from pipelines.models.nn import NETWORKS, build_network, count_parameters

WEIGHTS_FILE = "model.pt"
SCALER_FILE = "scaler.json"
#: Windows per forward pass when scoring (large enough to amortize dispatch, small enough for cache).
SCORE_CHUNK = 16384
#: Threads scoring chunks in parallel (each runs single-threaded torch ops: no OpenMP contention).
SCORE_WORKERS = 2


class NeuralDetector(Detector):
    """A network-based collision detector; subclasses fix the network kind ('mnn', 'fc', 'cnn1d')."""

    network_kind: ClassVar[str]

    def __init__(self, input_version: str = DEFAULT_INPUT_VERSION, seed: int = 0,
                 arch: dict[str, Any] | None = None) -> None:
        feature_names(input_version)  # validates the name
        self.input_version = input_version.lower()
        self.seed = int(seed)
        self.arch = resolved_arch(self.network_kind, arch)
        self.network = build_network(self.network_kind, n_features(self.input_version), seed=self.seed,
                                     **self.arch)
        self.scaler: MinMaxScaler | None = None
        self.training_config: dict[str, Any] = {}

    def fit(self, recordings: Sequence[Recording], **options: Any) -> dict[str, Any]:
        """Train the network on labelled recordings with pipelines.train (options: see TrainConfig)."""
        from pipelines.train.fit import fit_neural

        return fit_neural(self, recordings, **options)

    def _scaler(self) -> MinMaxScaler:
        if self.scaler is None:
            raise DetectorError(f"{self.type_name} detector is not fitted (no scaler); train it first")
        return self.scaler

    def score(self, recording: Recording) -> np.ndarray:
        """Return p(collision) per sample, float32 [n]; samples without a full window score 0.

        Chunks of SCORE_CHUNK windows are built joint/feature-major, the scaler and BatchNorm are
        folded into the first layer, and SCORE_WORKERS threads score chunks with single-threaded
        torch ops (torch's own thread count is restored after), so scores do not depend on threads.
        """
        scaler = self._scaler()
        spacing = window_spacing(recording.header.rate_hz)
        span, n = window_span(spacing), len(recording)
        out = np.zeros(n, dtype=np.float32)
        starts = range(span, n, SCORE_CHUNK)
        affine = _tiled_affine(scaler)
        was_training = self.network.training
        self.network.eval()
        threads = torch.get_num_threads()
        buffers = threading.local()  # per worker: reused block and window buffers (no page faults)
        try:
            torch.set_num_threads(1)
            with ThreadPoolExecutor(max(1, SCORE_WORKERS)) as pool:
                chunks = pool.map(lambda a: self._score_chunk(recording, a, min(a + SCORE_CHUNK, n), spacing,
                                                              affine, buffers), starts)
                for first, probability in zip(starts, chunks, strict=True):
                    out[first:first + len(probability)] = probability
        finally:
            torch.set_num_threads(threads)
            self.network.train(was_training)
        out[~valid_window_mask(recording.segment_start, spacing)] = 0.0
        return out

    def _score_chunk(self, recording: Recording, first: int, stop: int, spacing: int,
                     affine: tuple[torch.Tensor, torch.Tensor], buffers: threading.local) -> np.ndarray:
        width = n_features(self.input_version)
        if not hasattr(buffers, "block"):
            buffers.block = np.empty(6 * width * (SCORE_CHUNK + window_span(spacing)), dtype=np.float32)
            buffers.windows = np.empty(6 * N_STEPS * width * SCORE_CHUNK, dtype=np.float32)
        block = input_features_block(recording, self.input_version, first - window_span(spacing), stop,
                                     out=buffers.block)
        windows = torch.from_numpy(windows_feature_major(block, spacing, out=buffers.windows))
        with torch.inference_mode():
            logits = self.network.forward_feature_major(windows, affine)
            return torch.sigmoid(logits[:, 1] - logits[:, 0]).numpy()

    def predict_windows(self, windows: np.ndarray | torch.Tensor) -> np.ndarray:
        """Return p(collision) float32 [m] for scaled windows [m, 6, 5F] (BatchNorm in eval mode)."""
        x = torch.as_tensor(windows, dtype=torch.float32)
        was_training = self.network.training
        self.network.eval()
        try:
            with torch.inference_mode():
                logits = self.network(x)
                probability = torch.sigmoid(logits[:, 1] - logits[:, 0])  # = softmax(logits)[:, 1]
        finally:
            self.network.train(was_training)
        return probability.numpy()

    def config(self) -> dict[str, Any]:
        """Return the fully resolved configuration (network, inputs, window, parameter count, training)."""
        return {"network": self.network_kind, "input_version": self.input_version,
                "features": list(feature_names(self.input_version)), "arch": self.arch, "seed": self.seed,
                "window": {"steps": N_STEPS, "step_ms": STEP_S * 1e3, "layout": "[joints, steps x features]",
                           "step_order": "oldest first"},
                "n_parameters": count_parameters(self.network), "training": self.training_config}

    def save_state(self, directory: Path) -> None:
        """Write model.pt (state_dict) and scaler.json into `directory`, each atomically."""
        directory = Path(directory)
        _atomic_torch_save(self.network.state_dict(), directory / WEIGHTS_FILE)
        self._scaler().save(directory / SCALER_FILE)

    @classmethod
    def load_state(cls, directory: Path, config: dict[str, Any]) -> NeuralDetector:
        """Rebuild the detector from its config and the saved weights and scaler."""
        directory = Path(directory)
        if config.get("network") != cls.network_kind:
            raise DetectorError(f"{directory}: config describes a {config.get('network')!r} network, "
                                f"not {cls.network_kind!r}")
        detector = cls(config["input_version"], seed=config.get("seed", 0), arch=config.get("arch"))
        weights = directory / WEIGHTS_FILE
        if not weights.is_file():
            raise DetectorError(f"{directory}: no {WEIGHTS_FILE}")
        try:
            detector.network.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        except (RuntimeError, OSError, KeyError) as exc:
            raise DetectorError(f"{weights}: weights do not fit a {cls.network_kind} network "
                                f"({exc})") from None
        detector.scaler = _load_scaler(directory / SCALER_FILE)
        if detector.scaler.input_version != detector.input_version:
            raise DetectorError(f"{directory}: scaler is for {detector.scaler.input_version}, model for "
                                f"{detector.input_version}")
        detector.training_config = dict(config.get("training", {}))
        return detector


@register_detector("mnn")
class MNNDetector(NeuralDetector):
    """The paper's modularized neural network detector (DESIGN §3.3)."""

    network_kind = "mnn"


@register_detector("fc")
class FCDetector(NeuralDetector):
    """Fully connected baseline: 90 units in place of the six joint modules."""

    network_kind = "fc"


@register_detector("cnn1d")
class CNN1DDetector(NeuralDetector):
    """1D-CNN baseline (Park et al.): four kernel-3 convolutions along time, one linear layer."""

    network_kind = "cnn1d"


NEURAL_DETECTORS: dict[str, type[NeuralDetector]] = {"mnn": MNNDetector, "fc": FCDetector,
                                                     "cnn1d": CNN1DDetector}


def _load_scaler(path: Path) -> MinMaxScaler:
    """Read a detector's scaler.json; DetectorError naming the file if it is missing or malformed."""
    try:
        return MinMaxScaler.load(path)
    except FeatureError as exc:
        message = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
        raise DetectorError(f"{message}; save the detector again (fleet train --out)") from None
    except (AttributeError, TypeError, ValueError) as exc:
        raise DetectorError(f"{path}: not a min-max scaler of 6 joints x features ({exc}); save the detector "
                            f"again (fleet train --out)") from None


def _tiled_affine(scaler: MinMaxScaler) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the scaler as x · scale + shift per window column [6, steps × F] (float32)."""
    scale = 1.0 / scaler.half_range
    shift = -scaler.center * scale
    tile = (1, N_STEPS)
    return (torch.from_numpy(np.tile(scale, tile).astype(np.float32)),
            torch.from_numpy(np.tile(shift, tile).astype(np.float32)))


def resolved_arch(kind: str, arch: dict[str, Any] | None) -> dict[str, Any]:
    """Return the architecture options of network `kind` with every default filled in."""
    params = inspect.signature(NETWORKS[kind].__init__).parameters
    defaults = {k: p.default for k, p in params.items() if k not in ("self", "n_features", "generator")}
    unknown = set(arch or {}) - set(defaults)
    if unknown:
        raise DetectorError(f"unknown {kind} architecture option(s) {sorted(unknown)}; "
                            f"known: {sorted(defaults)}")
    return {**defaults, **(arch or {})}


def _atomic_torch_save(obj: Any, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(obj, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
