"""Collision detectors behind one interface (base.Detector), selectable by registered type name.

Importing this package registers every detector type: 'mnn', 'fc', 'cnn1d' (pipelines.models.neural)
and 'mob' (pipelines.models.mob, the model-based MOB + friction detector).
"""

from pipelines.models import base, neural, nn
from pipelines.models.base import (
    DETECTOR_FILE,
    Detector,
    DetectorError,
    detector_types,
    load_detector,
    register_detector,
)
from pipelines.models.neural import (
    NEURAL_DETECTORS,
    CNN1DDetector,
    FCDetector,
    MNNDetector,
    NeuralDetector,
)
from pipelines.models.nn import CNN1D, FC, MNN, NaiveMNN, build_network, count_parameters

try:  # the model-based detector lives in its own module
    from pipelines.models import mob
except ModuleNotFoundError as exc:  # pragma: no cover - only while mob.py is absent
    if exc.name != "pipelines.models.mob":
        raise
    mob = None  # type: ignore[assignment]

__all__ = [
    "CNN1D",
    "DETECTOR_FILE",
    "FC",
    "MNN",
    "NEURAL_DETECTORS",
    "CNN1DDetector",
    "Detector",
    "DetectorError",
    "FCDetector",
    "MNNDetector",
    "NaiveMNN",
    "NeuralDetector",
    "base",
    "build_network",
    "count_parameters",
    "detector_types",
    "load_detector",
    "mob",
    "neural",
    "nn",
    "register_detector",
]
