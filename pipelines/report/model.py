"""The unit acceptance report as data: the JSON every `report.html` is rendered from (schema 1).

A `UnitReport` holds everything the page shows, top to bottom: the verdict in one sentence, the
unit and where its model came from, the gate table, the detection evidence (delays, per-tool
figures, probability traces, false-alarm timeline), the collision-ratio line search, unit health,
install status and the software environment. It is written beside the page as `report.json`;
`parse_report` refuses a report of another schema version with `ReportError`. The committed JSON
Schema is regenerated with `python -m pipelines.report.model`.
"""

from __future__ import annotations

import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pipelines.report.verdict import InstallRecord, UnitHealth, Verification

REPORT_SCHEMA_VERSION = 1
SCHEMA_PATH = Path(__file__).resolve().parent / "schemas" / f"unit-report.v{REPORT_SCHEMA_VERSION}.schema.json"


class ReportError(ValueError):
    """A unit report that cannot be built or read: missing inputs, an unknown schema version, bad fields."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Headline(_Model):
    """The verdict in one sentence, and for a rejection each failed gate with its margin in words."""

    outcome: Literal["accepted", "rejected", "error"]
    sentence: str
    failures: list[str] = Field(default_factory=list, description="one sentence per failed gate: which, by how much")
    health_flagged: bool = False


class UnitInfo(_Model):
    """Which unit, robot model, tool and station, and when the station ran (UTC)."""

    serial: str
    robot_model: str
    tool_kg: float
    station: str
    started_at: datetime
    finished_at: datetime
    exit_code: int
    reasons: list[str] = Field(default_factory=list)


class Provenance(_Model):
    """Where the model came from: version, parent baseline, data hashes, r_col and the gate file."""

    model_name: str | None = None
    model_version: str | None = None
    model_sha256: str | None = None
    parent: str | None = None
    signed_by: str | None = Field(None, description="the Ed25519 key id of the registry signature")
    published_at: datetime | None = None
    upload_sha256: str | None = None
    job_id: str | None = None
    dataset_sha256: dict[str, list[str]] = Field(default_factory=dict, description="by role, e.g. 'target/holdout'")
    collision_ratio: float | None = None
    collision_ratio_how: str | None = None
    threshold: float | None = None
    cf_ms: float | None = None
    grace_ms: float | None = None
    gates_name: str | None = None
    gates_schema_version: int | None = None
    gates_sha256: str | None = Field(None, description="sha256 of the resolved gate limits (canonical JSON)")
    gates_file: str | None = None


class GateRow(_Model):
    """One acceptance gate: measured value, 95 % bound, limit, pass/fail and the margin in words."""

    name: str
    title: str
    measured: float | None
    bound: float | None
    limit: float
    comparison: Literal["<=", ">="]
    unit: str = ""
    passed: bool
    margin: str = Field(description="how far from the limit, in words")


class ToolRow(_Model):
    """Detection figures for one tool mass: held-out collisions and the target's held-out free motion."""

    tool_kg: float
    events: int | None = None
    missed: int | None = None
    dd_mean_ms: float | None = None
    dd_p95_ms: float | None = None
    df_rate_upper95: float | None = None
    free_motion_hours: float | None = None
    false_positives: int | None = None
    fpn_per_hour: float | None = None
    fpn_per_hour_upper95: float | None = None


class Detection(_Model):
    """The held-out detection summary the gates judged, with the per-tool breakdown."""

    events: int
    detected: int
    missed: int
    dd_mean_ms: float | None
    dd_median_ms: float | None
    dd_p95_ms: float | None
    false_positives_cf: int
    free_motion_hours: float
    fpn_per_hour_cf: float | None
    fpn_per_hour_upper95_cf: float | None
    fpn_per_hour_raw: float | None
    per_tool: list[ToolRow] = Field(default_factory=list)


class Trace(_Model):
    """The collision probability around one held-out collision (1 sample = 1 / rate s)."""

    recording: str
    onset_s: float = Field(description="onset time in the held-out recording, s")
    detected: bool
    delay_ms: float | None
    rate_hz: float
    start_offset_ms: float = Field(description="time of the first sample relative to the onset, ms")
    probability: list[float]
    label: list[int]
    alarm: list[int]


class FalseAlarms(_Model):
    """False alarms (with CF) over the target's held-out free motion, and the probability's per-second peak."""

    duration_s: float
    alarm_at_s: list[float]
    peak_probability_per_s: list[float]
    segment_starts_s: list[float] = Field(default_factory=list)


class Evidence(_Model):
    """Per-sample evidence, re-scored from the held-out recordings with the job's own model."""

    scorer: Literal["onnx", "torch"] | None = None
    available: bool
    note: str = ""
    consistent: bool | None = Field(None, description="the re-scored counts equal the ones the gates judged")
    delays_ms: list[float] = Field(default_factory=list, description="detection delay of each detected collision")
    traces: list[Trace] = Field(default_factory=list)
    false_alarms: FalseAlarms | None = None


class TryRow(_Model):
    """One r_col tried by the job, judged on the source holdout (DD, DF) and the selection slice (FPn)."""

    collision_ratio: float
    dd_mean_ms: float | None
    df_rate: float | None
    fpn_per_hour_cf: float | None
    fpn_per_hour_upper95_cf: float | None
    chosen: bool


class UnitReport(_Model):
    """The acceptance report of one unit (schema 1): what `report.html` shows, as data."""

    schema_version: Literal[1] = REPORT_SCHEMA_VERSION
    generated_at: datetime
    headline: Headline
    unit: UnitInfo
    provenance: Provenance
    gates: list[GateRow] = Field(default_factory=list)
    detection: Detection | None = None
    evidence: Evidence | None = None
    line_search: list[TryRow] = Field(default_factory=list)
    health: UnitHealth | None = None
    install: InstallRecord | None = None
    verification: Verification | None = None
    environment: dict[str, str] = Field(default_factory=dict)


def parse_report(data: Any, source: str = "report") -> UnitReport:
    """Return the UnitReport in JSON data; refuse another schema version or bad fields with ReportError."""
    if not isinstance(data, dict):
        raise ReportError(f"{source}: a unit report is a JSON object, got {type(data).__name__}")
    version = data.get("schema_version")
    if version != REPORT_SCHEMA_VERSION:
        raise ReportError(f"{source}: unit report schema_version {version!r} is not supported "
                          f"(this version reads {REPORT_SCHEMA_VERSION}); rebuild it with `fleet report`")
    try:
        return UnitReport.model_validate(data)
    except ValidationError as exc:
        raise ReportError(f"{source}: not a valid unit report: {exc}") from None


def read_report(path: Path) -> UnitReport:
    """Read and validate a `report.json`."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ReportError(f"{path}: cannot read the unit report: {exc}") from None
    return parse_report(data, str(path))


def report_schema() -> dict[str, Any]:
    """Return the JSON Schema of UnitReport (schema 1)."""
    schema = UnitReport.model_json_schema()
    schema["$id"] = f"https://cobot-fleet.example/schemas/unit-report.v{REPORT_SCHEMA_VERSION}.schema.json"
    return schema


def schema_text() -> str:
    """Return the JSON Schema as the text committed under `pipelines/report/schemas/`."""
    return json.dumps(report_schema(), indent=2, sort_keys=True) + "\n"


def main(argv: list[str]) -> int:
    """Write the JSON Schema file (`--check`: only say whether the committed one is current; 1 if not)."""
    if "--check" in argv:
        current = SCHEMA_PATH.is_file() and SCHEMA_PATH.read_text(encoding="utf-8") == schema_text()
        print(f"{SCHEMA_PATH}: {'current' if current else 'STALE, regenerate with python -m pipelines.report.model'}")
        return 0 if current else 1
    from pipelines.atomic import write_text_atomic

    write_text_atomic(SCHEMA_PATH, schema_text())
    print(f"wrote {SCHEMA_PATH}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
