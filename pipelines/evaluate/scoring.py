"""Score recordings with detectors and evaluate them under the contract (the `fleet evaluate` path).

A detector turns each recording into P(collision) at the recording's own rate; several detectors
form a K-member AND ensemble. Recordings are grouped by tool mass for the per-tool breakdown.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipelines.data.recording import Recording
from pipelines.evaluate.errors import EvaluationInputError
from pipelines.evaluate.metrics import RecordingScores, evaluate_many
from pipelines.evaluate.report import DetectionReport
from pipelines.models.base import Detector


def score_recordings(detectors: Sequence[Detector], recordings: Sequence[Recording]) -> list[RecordingScores]:
    """Return one RecordingScores per recording: [K, n] member probabilities, label, tool, segments."""
    if not detectors:
        raise EvaluationInputError("at least one detector is needed")
    parts = []
    for rec in recordings:
        members = np.stack([np.asarray(d.score(rec), dtype=np.float32) for d in detectors])
        parts.append(RecordingScores(members if len(detectors) > 1 else members[0], rec.collision,
                                     rec.header.tool_mass_kg, rec.segment_start))
    return parts


def common_period_s(recordings: Sequence[Recording]) -> float:
    """Return the sample period shared by all recordings in s; refuse a mix of rates."""
    rates = {rec.header.rate_hz for rec in recordings}
    if len(rates) != 1:
        raise EvaluationInputError(f"recordings have different rates {sorted(rates)} Hz; evaluate them apart")
    return 1.0 / rates.pop()


def evaluate_detectors(detectors: Sequence[Detector], recordings: Sequence[Recording], *, threshold: float = 0.99,
                       cf_ms: float = 3, grace_ms: float = 50, onset_tolerance_ms: float = 0) -> DetectionReport:
    """Score `recordings` with the (ensemble of) detectors and return DD/DF/FPn with a per-tool breakdown."""
    if not recordings:
        raise EvaluationInputError("no recordings to evaluate")
    dt_s = common_period_s(recordings)
    cf_ms = max(cf_ms, dt_s * 1e3)  # a CF shorter than one sample is no filter
    return evaluate_many(score_recordings(detectors, recordings), threshold=threshold, cf_ms=cf_ms,
                         grace_ms=grace_ms, onset_tolerance_ms=onset_tolerance_ms, dt_s=dt_s)
