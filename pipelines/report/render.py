"""Render unit reports and the line's index page to self-contained HTML (Jinja2, autoescaped, inline SVG).

`write_unit_report` writes `report.json` (the data) and `report.html` (the page made from it) into
a unit's report folder, each atomically; `write_index` lists every unit under `HOME/units/` in
`HOME/units/index.html`, newest first, with filters for rejected and health-flagged units. The
pages load nothing from the network (a Content-Security-Policy forbids it) and print on A4.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

import jinja2
from markupsafe import Markup
from pydantic import BaseModel

from pipelines.atomic import write_text_atomic
from pipelines.report import plots
from pipelines.report.model import ReportError, UnitReport, read_report
from pipelines.report.verdict import VERDICT_FILE, VerdictError, read_verdict

TEMPLATES = Path(__file__).resolve().parent / "templates"
REPORT_HTML, REPORT_JSON, INDEX_HTML = "report.html", "report.json", "index.html"


def _num(value: float | int | None, digits: int = 0) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool) or isinstance(value, int) or digits == 0:
        return str(value)
    return f"{value:.{digits}g}"


def _when(value: datetime) -> str:
    return value.astimezone(UTC).strftime("%Y-%m-%d %H:%M:%S")


def _minutes(hours: float | None) -> str:
    return "—" if hours is None else f"{hours * 60:.3g}"


def environment() -> jinja2.Environment:
    """Return the Jinja2 environment of the report templates (autoescape on, undefined names are errors)."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(TEMPLATES), autoescape=True,
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters.update(num=_num, when=_when, minutes=_minutes)
    return env


def _css() -> Markup:
    return Markup((TEMPLATES / "report.css").read_text(encoding="utf-8"))


def figures(report: UnitReport) -> dict[str, Markup]:
    """Return the report's figures as inline SVG, by name (absent where the data is)."""
    out: dict[str, Markup] = {}
    gates = {g.name: g.limit for g in report.gates}
    ev, threshold = report.evidence, report.provenance.threshold or 0.99
    if ev is not None and ev.available:
        out["delays"] = Markup(plots.delay_histogram(ev.delays_ms, gates.get("detection.dd_mean_ms"),
                                                     gates.get("detection.dd_p95_ms")))
        if ev.traces:
            out["traces"] = Markup(plots.probability_traces(ev.traces, threshold))
        if ev.false_alarms is not None:
            out["timeline"] = Markup(plots.false_alarm_timeline(ev.false_alarms, threshold))
    if len(report.line_search) > 1:
        out["line_search"] = Markup(plots.line_search_plot(report.line_search,
                                                           gates.get("false_positives.fpn_per_hour_cf")))
    if report.health is not None and report.health.joints:
        out["health"] = Markup(plots.health_plot(report.health))
    return out


def render_unit(report: UnitReport) -> str:
    """Return the unit's acceptance report as one self-contained HTML page."""
    return environment().get_template("unit.html.j2").render(r=report, css=_css(), figures=figures(report))


def write_unit_report(report: UnitReport, out_dir: Path) -> tuple[Path, Path]:
    """Write `report.json` and `report.html` into `out_dir` (each atomically); return their paths."""
    out_dir = Path(out_dir)
    page = render_unit(report)
    json_path = write_text_atomic(out_dir / REPORT_JSON, report.model_dump_json(indent=2) + "\n")
    html_path = write_text_atomic(out_dir / REPORT_HTML, page)
    return html_path, json_path


class IndexEntry(BaseModel):
    """One unit's row on the index page."""

    serial: str
    robot_model: str
    tool_kg: float
    station: str
    finished_at: datetime
    outcome: Literal["accepted", "rejected", "error"]
    flagged: bool
    model: str | None
    sentence: str
    href: str | None


def _entry(unit: Path) -> IndexEntry | None:
    """Return a unit folder's index row: from its report when there is one, else from its verdict."""
    report_path = unit / "report" / REPORT_JSON
    if report_path.is_file():
        r = read_report(report_path)
        p = r.provenance
        return IndexEntry(serial=r.unit.serial, robot_model=r.unit.robot_model, tool_kg=r.unit.tool_kg,
                          station=r.unit.station, finished_at=r.unit.finished_at, outcome=r.headline.outcome,
                          flagged=r.headline.health_flagged, sentence=r.headline.sentence,
                          model=f"{p.model_name}:{p.model_version}" if p.model_name else None,
                          href=f"{unit.name}/report/{REPORT_HTML}" if (unit / "report" / REPORT_HTML).is_file()
                          else None)
    if not (unit / VERDICT_FILE).is_file():
        return None
    v = read_verdict(unit / VERDICT_FILE)
    return IndexEntry(serial=v.serial, robot_model=v.robot_model, tool_kg=v.tool_kg, station=v.station,
                      finished_at=v.finished_at, outcome=v.outcome, flagged=bool(v.health and v.health.flagged),
                      model=f"{v.model.name}:{v.model.version}" if v.model else None,
                      sentence="; ".join(v.reasons) or f"{v.outcome} (no report built yet)", href=None)


def index_entries(units_root: Path) -> tuple[list[IndexEntry], list[str]]:
    """Return every unit's index row, newest first, and one problem line per unit folder that cannot be read."""
    entries, problems = [], []
    for unit in sorted(p for p in Path(units_root).glob("*") if p.is_dir()):
        try:
            entry = _entry(unit)
        except (ReportError, VerdictError) as exc:
            problems.append(str(exc))
            continue
        if entry is not None:
            entries.append(entry)
    entries.sort(key=lambda e: (e.finished_at, e.serial), reverse=True)
    return entries, problems


def render_index(entries: list[IndexEntry], generated_at: datetime | None = None) -> str:
    """Return the index page listing `entries` (already in order), with the rejected / flagged filters."""
    counts = {k: sum(e.outcome == k for e in entries) for k in ("accepted", "rejected", "error")}
    counts["flagged"] = sum(e.flagged for e in entries)
    return environment().get_template("index.html.j2").render(
        entries=entries, counts=counts, css=_css(), generated_at=generated_at or datetime.now(UTC))


def write_index(units_root: Path) -> tuple[Path, list[IndexEntry], list[str]]:
    """Write `units_root/index.html` atomically; return its path, the rows and the unreadable units."""
    entries, problems = index_entries(units_root)
    path = write_text_atomic(Path(units_root) / INDEX_HTML, render_index(entries))
    return path, entries, problems

