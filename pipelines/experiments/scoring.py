"""Score the test set with every trained model (cached per model and file) and evaluate table lines.

Scores are the detectors' own 1 kHz collision probabilities (``Detector.score``), saved as float32
``.npy`` beside each model so that an AND ensemble, a CF variant or a rerun does not score again.
A line is evaluated with ``pipelines.evaluate.evaluate_many``: once over every test recording
(events → DF and DD, per-sample precision / recall / F1, AUCs) and once over the free-motion
recordings alone (FPn per hour), as the paper's collision and free-motion tests.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np

from pipelines.atomic import atomic_write
from pipelines.data.recording import read_recording
from pipelines.evaluate import DetectionReport, RecordingScores, evaluate_many
from pipelines.experiments.datasets import DatasetFile, ExperimentDataError, TwinDataset
from pipelines.experiments.results import Metrics, VariantResult, metrics_from_reports
from pipelines.experiments.spec import GRACE_MS, THRESHOLD, ModelSpec, Variant
from pipelines.models import Detector, load_detector  # the package registers every detector type

__all__ = ["TestSet", "evaluate_variant", "member_sets", "score_test_set"]

FREE_SCENARIO = "free_motion"
ModelKey = tuple[ModelSpec, int]


@dataclass(frozen=True)
class TestSet:
    """The test recordings' labels, segment starts and tools, and where each model's scores are."""

    files: tuple[DatasetFile, ...]
    labels: tuple[np.ndarray, ...]
    segments: tuple[np.ndarray, ...]
    score_paths: dict[ModelKey, tuple[Path, ...]]

    def scores(self, key: ModelKey) -> list[np.ndarray]:
        """Return one model's probability per test file (memory-mapped float32 [n])."""
        return [np.load(p, mmap_mode="r") for p in self.score_paths[key]]


def save_npy_atomic(path: Path, array: np.ndarray) -> None:
    """Cache scores as float32 .npy, atomically."""
    atomic_write(path, lambda fh: np.save(fh, np.asarray(array, dtype=np.float32)))


def score_path(model_dir: Path, file: DatasetFile) -> Path:
    """Return where a model's scores of one test file are cached."""
    return Path(model_dir) / "scores" / f"{file.path.stem}.npy"


def score_test_set(dataset: TwinDataset, model_dirs: dict[ModelKey, Path]) -> TestSet:
    """Score every test recording with every model that has no cached scores for it yet."""
    labels, segments = [], []
    loaded: dict[ModelKey, Detector] = {}
    for file in dataset.test:
        recording = read_recording(file.path)
        labels.append(np.asarray(recording.collision, dtype=bool))
        segments.append(np.asarray(recording.segment_start, dtype=bool))
        for key, directory in model_dirs.items():
            path = score_path(directory, file)
            if path.is_file():
                continue
            if key not in loaded:
                loaded[key] = load_detector(directory)
            save_npy_atomic(path, loaded[key].score(recording))
    paths = {key: tuple(score_path(d, f) for f in dataset.test) for key, d in model_dirs.items()}
    return TestSet(dataset.test, tuple(labels), tuple(segments), paths)


def member_sets(variant: Variant, seeds: int) -> list[tuple[int, ...]]:
    """Return the seeds combined per evaluated instance: one per seed, or every K-subset for an ensemble."""
    if variant.model.deterministic:
        return [(0,)]
    if variant.ensemble <= 1:
        return [(s,) for s in range(seeds)]
    return list(combinations(range(max(seeds, variant.ensemble)), variant.ensemble))


def _parts(test: TestSet, members: Sequence[ModelKey], only_free: bool) -> list[RecordingScores]:
    per_member = [test.scores(key) for key in members]
    parts = []
    for i, file in enumerate(test.files):
        if only_free and file.scenario != FREE_SCENARIO:
            continue
        probability = per_member[0][i] if len(members) == 1 else np.stack([m[i] for m in per_member])
        parts.append(RecordingScores(probability, test.labels[i], file.tool_kg, test.segments[i]))
    return parts


def _evaluate(parts: list[RecordingScores], cf_ms: float) -> DetectionReport | None:
    if not parts:
        return None
    return evaluate_many(parts, threshold=THRESHOLD, cf_ms=cf_ms, grace_ms=GRACE_MS)


def _metrics(test: TestSet, members: Sequence[ModelKey],
             cf_ms: float) -> tuple[Metrics, dict[float, Metrics]]:
    everything = _evaluate(_parts(test, members, only_free=False), cf_ms)
    free = _evaluate(_parts(test, members, only_free=True), cf_ms)
    if everything is None:
        raise ExperimentDataError("the dataset has no test recordings to evaluate on")
    total = metrics_from_reports(everything, free)
    per_tool = {kg: metrics_from_reports(report, free.per_tool.get(kg) if free else None)
                for kg, report in everything.per_tool.items()}
    return total, per_tool


def evaluate_variant(variant: Variant, test: TestSet, seeds: int) -> VariantResult:
    """Evaluate one table line for every seed (or seed subset of an ensemble) on the test set."""
    totals: list[Metrics] = []
    per_tool: dict[float, list[Metrics]] = {}
    names = []
    for combo in member_sets(variant, seeds):
        total, tools = _metrics(test, [(variant.model, s) for s in combo], variant.cf_ms)
        totals.append(total)
        for kg, m in tools.items():
            per_tool.setdefault(kg, []).append(m)
        names.append(variant.model.name + (" fit" if variant.model.deterministic
                                           else " s" + "+s".join(str(s) for s in combo)))
    return VariantResult(label=variant.label, setting=variant.setting, cf_ms=variant.cf_ms, members=names,
                         total=totals, per_tool=per_tool)
