"""The evaluation contract every collision detector is judged by (DESIGN §3.4).

Works on arrays: a per-sample collision probability and the collision label on a 1 kHz
timeline in, DD / DF / FPn with confidence bounds, per-sample quality and a per-tool breakdown
out, as a JSON-serializable ``DetectionReport``.
"""

from pipelines.evaluate.bounds import clopper_pearson_upper, poisson_rate_upper
from pipelines.evaluate.errors import EvaluationInputError
from pipelines.evaluate.events import Runs, collision_events, runs_of, segment_start_mask
from pipelines.evaluate.metrics import (
    EventOutcome,
    RecordingScores,
    evaluate_detection,
    evaluate_many,
    event_outcome,
)
from pipelines.evaluate.ranking import Confusion, confusion_at, ranking_aucs
from pipelines.evaluate.report import (
    REPORT_SCHEMA_VERSION,
    DelayStats,
    DetectionReport,
    SampleMetrics,
    render_report,
)
from pipelines.evaluate.streaming import (
    alarms_from_probability,
    continuous_filter,
    ensemble_alarms,
    ensemble_probability,
)

__all__ = [
    "REPORT_SCHEMA_VERSION",
    "Confusion",
    "DelayStats",
    "DetectionReport",
    "EvaluationInputError",
    "EventOutcome",
    "RecordingScores",
    "Runs",
    "SampleMetrics",
    "alarms_from_probability",
    "clopper_pearson_upper",
    "collision_events",
    "confusion_at",
    "continuous_filter",
    "ensemble_alarms",
    "ensemble_probability",
    "evaluate_detection",
    "evaluate_many",
    "event_outcome",
    "poisson_rate_upper",
    "ranking_aucs",
    "render_report",
    "runs_of",
    "segment_start_mask",
]
