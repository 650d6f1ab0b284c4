"""The evaluation result as a typed, versioned, JSON-serializable model, and its table view."""

from __future__ import annotations

from typing import Final, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError
from rich.table import Table

from pipelines.evaluate.errors import EvaluationInputError
from pipelines.typed_files import first_error

__all__ = ["REPORT_SCHEMA_VERSION", "DelayStats", "DetectionReport", "SampleMetrics", "render_report"]

REPORT_SCHEMA_VERSION: Final = 1


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SampleMetrics(_Frozen):
    """Per-sample confusion at one threshold (collision predicted when p > threshold, no CF)."""

    threshold: float
    tp: int = Field(ge=0)
    fp: int = Field(ge=0)
    fn: int = Field(ge=0)
    tn: int = Field(ge=0)
    precision: float | None
    recall: float | None
    f1: float | None


class DelayStats(_Frozen):
    """Detection delay (first alarm − labelled onset) over detected events, in ms; None if none."""

    mean: float | None
    median: float | None
    p95: float | None
    max: float | None


class DetectionReport(_Frozen):
    """DD / DF / FPn of one detector on one or more recordings (reference/003 §III, DESIGN §3.4).

    Counts: ``events`` collision events, ``detected`` + ``missed`` (DF) == ``events``;
    ``false_positives`` alarm runs starting outside every [onset − tolerance, end + grace)
    window, per ``free_motion_hours`` of samples outside those windows. ``*_upper95`` are
    one-sided 95 % upper bounds (Clopper–Pearson, exact Poisson). ``per_tool`` maps tool
    mass (kg) to the same report restricted to the recordings with that tool.
    """

    schema_version: Literal[1] = REPORT_SCHEMA_VERSION
    threshold: float
    cf_ms: float
    grace_ms: float
    onset_tolerance_ms: float
    dt_s: float
    ensemble_members: int = Field(ge=1)
    tool_kg: float | None = None
    recordings: int = Field(ge=1)
    samples: int = Field(ge=1)
    collision_samples: int = Field(ge=0)
    events: int = Field(ge=0)
    detected: int = Field(ge=0)
    missed: int = Field(ge=0)
    df_rate: float | None
    df_rate_upper95: float | None
    detection_delay_ms: DelayStats
    false_positives: int = Field(ge=0)
    free_motion_hours: float = Field(ge=0.0)
    fpn_per_hour: float | None
    fpn_per_hour_upper95: float | None
    per_sample: list[SampleMetrics]
    roc_auc: float | None
    pr_auc: float | None
    per_tool: dict[float, DetectionReport] = Field(default_factory=dict)

    @classmethod
    def from_json(cls, text: str | bytes) -> DetectionReport:
        """Parse a report written by ``model_dump_json``; refuse unknown schema versions clearly."""
        try:
            return cls.model_validate_json(text)
        except ValidationError as exc:
            where, msg = first_error(exc)
            raise EvaluationInputError(f"not a DetectionReport v{REPORT_SCHEMA_VERSION}: {where}: {msg}") from None


def _fmt(value: float | int | None, digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}g}" if abs(value) < 1e-3 and value != 0 else f"{value:.{digits}f}"


def _with_bound(value: float | None, bound: float | None, digits: int) -> str:
    return f"{_fmt(value, digits)} (≤ {_fmt(bound, digits)})"


def _rows(report: DetectionReport) -> list[tuple[str, str]]:
    dd = report.detection_delay_ms
    rows = [
        ("events", _fmt(report.events)),
        ("missed (DF)", f"{report.missed} / {report.events}"),
        ("DF rate (95 % upper)", _with_bound(report.df_rate, report.df_rate_upper95, 4)),
        ("DD mean / median / p95 (ms)", f"{_fmt(dd.mean, 1)} / {_fmt(dd.median, 1)} / {_fmt(dd.p95, 1)}"),
        ("false positives (FPn)", _fmt(report.false_positives)),
        ("free motion (h)", _fmt(report.free_motion_hours, 3)),
        ("FPn per hour (95 % upper)", _with_bound(report.fpn_per_hour, report.fpn_per_hour_upper95, 1)),
    ]
    for m in report.per_sample:
        rows.append((f"precision / recall / F1 @ {m.threshold:g}",
                     f"{_fmt(m.precision)} / {_fmt(m.recall)} / {_fmt(m.f1)}"))
    rows.append(("ROC-AUC / PR-AUC", f"{_fmt(report.roc_auc, 4)} / {_fmt(report.pr_auc, 4)}"))
    return rows


def render_report(report: DetectionReport) -> Table:
    """Return a rich table: one row per metric, a column for all recordings and one per tool mass."""
    title = (f"Collision detection: threshold {report.threshold:g}, CF {report.cf_ms:g} ms, "
             f"grace {report.grace_ms:g} ms, {report.ensemble_members} member(s)")
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("all", justify="right")
    tools = sorted(report.per_tool)
    for kg in tools:
        table.add_column(f"tool {kg:g} kg", justify="right")
    columns = [_rows(report)] + [_rows(report.per_tool[kg]) for kg in tools]
    for i, (name, _) in enumerate(columns[0]):
        table.add_row(name, *(col[i][1] for col in columns))
    return table
