"""Build a unit's acceptance report from stored results: the station's verdict and the job folder it names.

Inputs: `UnitVerdict` (the station's `verdict.json`), the fine-tune job's `--out` folder
(`job.json`: resolved spec, gates, split hashes, the r_col tries; `report.json`: the held-out
detection reports; `verdict.json`: the gate checks), the registry lineage of the model (passed in
as data, `Lineage`) and the software environment (passed in: `pipelines` cannot ask `fleet`).
"""

from __future__ import annotations

import hashlib
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict

from pipelines.acceptance.gates import GateCheck, GateVerdict
from pipelines.evaluate import DetectionReport
from pipelines.report.evidence import collect_evidence
from pipelines.report.model import (
    Detection,
    Evidence,
    GateRow,
    Headline,
    Provenance,
    ReportError,
    ToolRow,
    TryRow,
    UnitInfo,
    UnitReport,
)
from pipelines.report.verdict import UnitVerdict

#: Each gate in words, with the unit of its figures.
GATE_TITLES: dict[str, tuple[str, str]] = {
    "evidence.collisions": ("number of held-out collisions", ""),
    "evidence.free_motion_minutes": ("held-out free motion (the upload's last minutes: the session tuned on)", " min"),
    "evidence.source_holdout_unseen": ("number of held-out collision recordings the baseline was trained on", ""),
    "detection.df_rate": ("missed-collision rate", ""),
    "detection.dd_mean_ms": ("mean detection delay", " ms"),
    "detection.dd_p95_ms": ("p95 detection delay", " ms"),
    "false_positives.fpn_per_hour_cf": ("false-alarm rate with the continuous filter", " /h"),
    "false_positives.fpn_per_hour_raw": ("false-alarm rate without the continuous filter", " /h"),
}


class Lineage(BaseModel):
    """What the registry knows about the unit's model: its manifest's identity and parent."""

    model_config = ConfigDict(extra="forbid")
    name: str
    version: int | str
    sha256: str
    parent: str | None = None
    signed_by: str | None = None
    published_at: datetime | None = None


class JobFiles(BaseModel):
    """The fine-tune job's stored results, read from its folder."""

    model_config = ConfigDict(arbitrary_types_allowed=True)
    folder: Path
    job: dict[str, Any]
    gate_verdict: GateVerdict
    source: DetectionReport
    target: DetectionReport
    target_raw: DetectionReport


def read_job(folder: Path) -> JobFiles:
    """Read `job.json`, `verdict.json` and `report.json` from a fine-tune job folder; ReportError if absent."""
    try:
        job = json.loads((folder / "job.json").read_text(encoding="utf-8"))
        verdict = GateVerdict.model_validate_json((folder / "verdict.json").read_text(encoding="utf-8"))
        report = json.loads((folder / "report.json").read_text(encoding="utf-8"))
        return JobFiles(folder=folder, job=job, gate_verdict=verdict,
                        source=DetectionReport.model_validate(report["holdout_source"]),
                        target=DetectionReport.model_validate(report["holdout_target"]),
                        target_raw=DetectionReport.model_validate(report["holdout_target_raw"]))
    except (OSError, ValueError, KeyError) as exc:
        raise ReportError(f"{folder}: not a complete fine-tune job folder: {exc}") from None


def _num(value: float | None, unit: str) -> str:
    return "n/a" if value is None else f"{value:.3g}{unit}"


def margin_words(check: GateCheck) -> str:
    """Say in words how far a gate's figure lies from its limit (the 95 % bound where the gate uses one)."""
    title, unit = GATE_TITLES.get(check.name, (check.name, ""))
    value = check.bound if check.bound is not None else check.measured
    which = "the 95 % upper bound of the " if check.bound is not None else "the "
    if value is None:
        return f"{which}{title} could not be measured (no data), so the gate fails"
    gap = abs(value - check.limit)
    if check.comparison == ">=":
        side = f"{_num(gap, unit)} short of" if not check.passed else f"{_num(gap, unit)} above"
        return f"{which}{title} is {_num(value, unit)}, {side} the minimum {_num(check.limit, unit)}"
    ratio = f" ({value / check.limit:.3g}× the limit)" if check.limit > 0 and not check.passed else ""
    side = f"{_num(gap, unit)} over" if not check.passed else f"{_num(gap, unit)} under"
    return f"{which}{title} is {_num(value, unit)}, {side} the limit {_num(check.limit, unit)}{ratio}"


def gate_rows(verdict: GateVerdict) -> list[GateRow]:
    """Return the gate table: one row per check with its margin in words."""
    return [GateRow(name=c.name, title=GATE_TITLES.get(c.name, (c.name, ""))[0], measured=c.measured, bound=c.bound,
                    limit=c.limit, comparison=c.comparison, unit=GATE_TITLES.get(c.name, ("", ""))[1].strip(),
                    passed=c.passed, margin=margin_words(c)) for c in verdict.checks]


def _flag_words(verdict: UnitVerdict) -> str:
    health = verdict.health
    if health is None or not health.flagged:
        return ""
    said = "; ".join(health.reasons) or ", ".join(f"joint {j.joint}" for j in health.joints if j.flagged)
    return f" Unit health is flagged for a person to check: {said}."


def headline(verdict: UnitVerdict, gates: GateVerdict | None, detection: Detection | None) -> Headline:
    """Return the verdict in one sentence and, for a rejection, each failed gate with its margin."""
    model = f" model {verdict.model.name}:{verdict.model.version}" if verdict.model else " model"
    failures = [f"gate {c.name} failed: {margin_words(c)}." for c in (gates.failures if gates else [])]
    if verdict.outcome == "accepted":
        evidence = (f" on {detection.events} held-out collisions and {detection.free_motion_hours * 60:.1f} min of "
                    f"held-out free motion" if detection else "")
        passed = f"all {len(gates.checks)} acceptance gates passed" if gates else "it was accepted"
        sentence = f"Unit {verdict.serial}'s{model} was accepted: {passed}{evidence}."
    elif verdict.outcome == "rejected":
        first = failures[0] if failures else "; ".join(verdict.reasons) or "no reason given"
        more = f" ({len(failures) - 1} more gate(s) failed, listed below)" if len(failures) > 1 else ""
        by = f" by {gates.gates}" if gates else ""
        sentence = f"Unit {verdict.serial} was rejected{by}: {first.rstrip('.')}{more}."
    else:
        sentence = (f"The station could not finish unit {verdict.serial} (exit code {verdict.exit_code}): "
                    f"{'; '.join(verdict.reasons) or 'no reason given'}.")
    flagged = bool(verdict.health and verdict.health.flagged)
    return Headline(outcome=verdict.outcome, sentence=sentence + _flag_words(verdict), failures=failures,
                    health_flagged=flagged)


def _tool_rows(source: DetectionReport, target: DetectionReport) -> list[ToolRow]:
    rows = []
    for kg in sorted(set(source.per_tool) | set(target.per_tool)):
        s, t = source.per_tool.get(kg), target.per_tool.get(kg)
        rows.append(ToolRow(
            tool_kg=kg, events=s.events if s else None, missed=s.missed if s else None,
            dd_mean_ms=s.detection_delay_ms.mean if s else None, dd_p95_ms=s.detection_delay_ms.p95 if s else None,
            df_rate_upper95=s.df_rate_upper95 if s else None,
            free_motion_hours=t.free_motion_hours if t else None, false_positives=t.false_positives if t else None,
            fpn_per_hour=t.fpn_per_hour if t else None, fpn_per_hour_upper95=t.fpn_per_hour_upper95 if t else None))
    return rows


def detection(files: JobFiles) -> Detection:
    """Return the held-out detection summary the gates judged, with the per-tool-mass breakdown."""
    s, t = files.source, files.target
    dd = s.detection_delay_ms
    return Detection(events=s.events, detected=s.detected, missed=s.missed, dd_mean_ms=dd.mean, dd_median_ms=dd.median,
                     dd_p95_ms=dd.p95, false_positives_cf=t.false_positives, free_motion_hours=t.free_motion_hours,
                     fpn_per_hour_cf=t.fpn_per_hour, fpn_per_hour_upper95_cf=t.fpn_per_hour_upper95,
                     fpn_per_hour_raw=files.target_raw.fpn_per_hour, per_tool=_tool_rows(s, t))


def line_search(job: dict[str, Any]) -> list[TryRow]:
    """Return each collision ratio the job tried, with its DD / DF on the source holdout and FPn on the slice."""
    return [TryRow(collision_ratio=t["collision_ratio"], dd_mean_ms=t["source_dd_mean_ms"],
                   df_rate=t["source_df_rate"], fpn_per_hour_cf=t["select_fpn_per_hour_cf"],
                   fpn_per_hour_upper95_cf=t["select_fpn_upper95_cf"], chosen=t["chosen"]) for t in job["tries"]]


def collision_ratio_how(job: dict[str, Any]) -> str:
    """Say how r_col was chosen: fixed by the job spec, or by the line search (start, range, tries)."""
    spec, tries = job["spec"], job["tries"]
    if spec["collision_ratio"] != "auto":
        return f"fixed at {float(spec['collision_ratio']):.4g} by the job spec"
    ls, ref = spec["line_search"], job.get("reference", {})
    target = ref.get("target_dd_mean_ms")
    aim = f" for a mean DD of at most {target:.3g} ms" if target is not None else ""
    return (f"line search from {ls['start']:.4g} within [{ls['min_ratio']:.4g}, {ls['max_ratio']:.4g}]{aim}: "
            f"{len(tries)} tried, the most sensitive one whose false-alarm bound passed was chosen")


def _gates_sha256(gates: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(gates, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _datasets(job: dict[str, Any]) -> dict[str, list[str]]:
    found = {f"{who}/{role}": hashes for who, roles in job["hashes"].items() for role, hashes in roles.items()
             if hashes}
    if job.get("target_files"):  # the upload's files as the unit sent them (file sha256, not content)
        found["upload/files"] = [f["sha256"] for f in job["target_files"]]
    return found


def provenance(verdict: UnitVerdict, files: JobFiles | None, lineage: Lineage | None) -> Provenance:
    """Return the model's identity and lineage, the data hashes, r_col and the gate file."""
    model = verdict.model
    prov = Provenance(model_name=model.name if model else None, model_version=str(model.version) if model else None,
                      model_sha256=model.sha256 if model else None, parent=model.parent if model else None,
                      upload_sha256=verdict.upload_sha256, job_id=verdict.job_id)
    if lineage is not None:
        prov = prov.model_copy(update={"model_name": lineage.name, "model_version": str(lineage.version),
                                       "model_sha256": lineage.sha256, "parent": lineage.parent or prov.parent,
                                       "signed_by": lineage.signed_by, "published_at": lineage.published_at})
    if files is None:
        return prov
    job, gates = files.job, files.job["gates"]
    return prov.model_copy(update={
        "dataset_sha256": _datasets(job), "collision_ratio": job["collision_ratio"],
        "collision_ratio_how": collision_ratio_how(job), "threshold": job["threshold"], "cf_ms": gates["cf_ms"],
        "grace_ms": gates["grace_ms"], "gates_name": files.gate_verdict.gates,
        "gates_schema_version": files.gate_verdict.gate_schema_version, "gates_sha256": _gates_sha256(gates),
        "gates_file": job["spec"].get("gates") or "packaged default"})


def _unit(verdict: UnitVerdict) -> UnitInfo:
    return UnitInfo(serial=verdict.serial, robot_model=verdict.robot_model, tool_kg=verdict.tool_kg,
                    station=verdict.station, started_at=verdict.started_at, finished_at=verdict.finished_at,
                    exit_code=verdict.exit_code, reasons=verdict.reasons)


def build_report(verdict: UnitVerdict, *, lineage: Lineage | None = None, environment: dict[str, str] | None = None,
                 rescore: bool = True, now: datetime | None = None) -> UnitReport:
    """Collect one unit's report from its verdict and the job folder it names (re-scoring the holdouts)."""
    files = read_job(verdict.job_dir) if verdict.job_dir is not None else None
    det = detection(files) if files else None
    evidence = None
    if files is not None and det is not None:
        counts = {"events": det.events, "missed": det.missed, "false_positives": det.false_positives_cf}
        evidence = collect_evidence(files.folder, files.job, counts) if rescore else Evidence(
            available=False, note="per-sample evidence not re-scored (rescore off)")
    return UnitReport(
        generated_at=now or datetime.now(UTC), unit=_unit(verdict),
        headline=headline(verdict, files.gate_verdict if files else None, det),
        provenance=provenance(verdict, files, lineage), gates=gate_rows(files.gate_verdict) if files else [],
        detection=det, evidence=evidence, line_search=line_search(files.job) if files else [],
        health=verdict.health, install=verdict.install, verification=verdict.verification,
        environment=dict(environment or {}))
