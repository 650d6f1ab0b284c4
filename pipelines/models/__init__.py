"""Collision detectors behind one interface (base.Detector), selectable by registered type name.

Importing this package registers every detector type: 'mnn', 'fc', 'cnn1d' (pipelines.models.neural)
and 'mob' (pipelines.models.mob, the model-based MOB + friction detector).
"""

from pipelines.models import base, mob, networks, neural
from pipelines.models.base import (
    DETECTOR_FILE,
    Detector,
    DetectorError,
    detector_types,
    load_detector,
    register_detector,
)
from pipelines.models.networks import CNN1D, FC, MNN, NaiveMNN, build_network, count_parameters
from pipelines.models.neural import (
    NEURAL_DETECTORS,
    CNN1DDetector,
    FCDetector,
    MNNDetector,
    NeuralDetector,
)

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
    "networks",
    "register_detector",
]
