"""The one interface every collision detector implements, and the registry of detector types.

A detector is fitted on recordings, scores a recording at its own rate (1 kHz) into a collision
probability per sample, and saves itself into a directory (with its fully resolved config) from
which `load_detector` restores it. The evaluation contract (pipelines.evaluate) only ever sees the
probabilities.
"""

from __future__ import annotations

import json
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from pipelines.data.recording import Recording

DETECTOR_FILE = "detector.json"
_REGISTRY: dict[str, type[Detector]] = {}


class DetectorError(ValueError):
    """A detector directory that is missing, of an unknown type, or inconsistent with its input."""


class Detector(ABC):
    """A collision detector: fit on recordings, score a recording into p(collision) per sample."""

    #: Registered type name, e.g. 'mnn', 'fc', 'cnn1d', 'mob'.
    type_name: ClassVar[str]

    @abstractmethod
    def fit(self, recordings: Sequence[Recording], **options: Any) -> dict[str, Any]:
        """Fit on labelled recordings; return a summary (e.g. curves, thresholds) for the run log."""

    @abstractmethod
    def score(self, recording: Recording) -> np.ndarray:
        """Return the collision probability per sample of `recording`, float32 [n] in [0, 1].

        Samples without a full input window (the first 40 ms of each segment) score 0.
        """

    @abstractmethod
    def config(self) -> dict[str, Any]:
        """Return the fully resolved, JSON-serializable configuration of this detector."""

    @abstractmethod
    def save_state(self, directory: Path) -> None:
        """Write the learned state (weights, scaler, thresholds) into `directory`."""

    @classmethod
    @abstractmethod
    def load_state(cls, directory: Path, config: dict[str, Any]) -> Detector:
        """Rebuild a detector from `config` and the state saved in `directory`."""

    def save(self, directory: str | Path) -> Path:
        """Save config (detector.json, with type) and state into `directory`."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.save_state(directory)
        payload = {"type": self.type_name, "config": self.config()}
        tmp = directory / f".{DETECTOR_FILE}.tmp"
        tmp.write_text(json.dumps(payload, indent=2, sort_keys=True))
        tmp.replace(directory / DETECTOR_FILE)
        return directory


def register_detector(name: str) -> Callable[[type[Detector]], type[Detector]]:
    """Class decorator: make a detector type selectable by name (`--detector NAME`)."""

    def add(cls: type[Detector]) -> type[Detector]:
        cls.type_name = name
        _REGISTRY[name] = cls
        return cls

    return add


def detector_types() -> dict[str, type[Detector]]:
    """Return the registered detector types by name."""
    return dict(_REGISTRY)


def load_detector(directory: str | Path) -> Detector:
    """Load a saved detector of any registered type from its directory."""
    directory = Path(directory)
    meta = directory / DETECTOR_FILE
    if not meta.is_file():
        raise DetectorError(f"{directory}: not a detector directory (no {DETECTOR_FILE})")
    try:
        payload = json.loads(meta.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DetectorError(f"{meta}: not a readable detector file ({exc}); save the detector again "
                            f"(fleet train --out)") from None
    if not isinstance(payload, dict) or not isinstance(payload.get("config"), dict):
        raise DetectorError(f"{meta}: incomplete, needs a 'type' and a 'config' object; save the detector "
                            f"again (fleet train --out)")
    kind = payload.get("type")
    if kind not in _REGISTRY:
        raise DetectorError(f"{meta}: unknown detector type {kind!r}; known: {sorted(_REGISTRY)}")
    try:
        return _REGISTRY[kind].load_state(directory, payload["config"])
    except KeyError as exc:
        raise DetectorError(f"{meta}: the {kind} config lacks {exc}; save the detector again "
                            f"(fleet train --out)") from None
