"""EOL station automation: one unit from start to verdict, unattended.

    fleet station run --serial SN [--minutes 60] [--defect JOINT:FACTOR] [--endpoint E]

The station runs the free-motion program on the unit (the twin, or `--replay FILE`), uploads it through
the unit's agent, follows the fine-tune job's progress, waits for the unit to install and acknowledge the
published model, verifies it on the unit (the runtime detector on a few minutes of free motion: no alarm;
on the `station_probe` fixture: every impact detected) and writes `FLEET_HOME/units/{serial}/verdict.json`.
Exit code: 0 accepted, 1 rejected (by the intake, the gates or the verification), 2 error.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from fleet.agent.app import TwinUnit, UnitAgent, replay_robot
from fleet.station.follow import follow_job
from fleet.transport.messages import JobProgress
from fleet.transport.session import open_unit_session

EXIT = {"accepted": 0, "rejected": 1, "error": 2}
GRACE_MS = 50


@dataclass
class StationRun:
    """What one station run does: the unit, how long each program runs, where state lives."""

    unit: TwinUnit
    home: Path
    minutes: float = 60.0
    verify_minutes: float = 3.0
    probe_minutes: float = 1.0
    replay: Path | None = None
    endpoint: str | None = None
    zenoh_config: str | None = None
    station: str = "eol-1"
    job_timeout_s: float = 1800.0
    install_timeout_s: float = 120.0
    upload_timeout_s: float = 600.0
    on_progress: Callable[[JobProgress], None] | None = None
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def unit_dir(self) -> Path:
        """FLEET_HOME/units/{serial}: the station's results for this unit."""
        return self.home / "units" / self.unit.serial


class StationStop(Exception):
    """The run ends early with an outcome (rejected or error) and its reasons."""

    def __init__(self, outcome: str, *reasons: str) -> None:
        super().__init__("; ".join(reasons))
        self.outcome, self.reasons = outcome, list(reasons)


def _timed(run: StationRun, name: str, started: float) -> None:
    run.timings[name] = round(time.monotonic() - started, 3)


def run_station(run: StationRun) -> Any:
    """Drive one unit from free motion to verdict; write and return the UnitVerdict."""
    from pipelines.report.verdict import UnitVerdict, write_verdict

    started_at, t0 = datetime.now(UTC), time.monotonic()
    facts: dict[str, Any] = {}
    try:
        with open_unit_session(run.endpoint, run.zenoh_config) as session:
            agent = UnitAgent(session, run.unit.serial, run.unit_dir / "agent",
                              run.home / "registry" / "keys" / "trusted")
            try:
                _drive(run, agent, session, facts)
                outcome, reasons = "accepted", []
            except StationStop as stop:
                outcome, reasons = stop.outcome, stop.reasons
            finally:
                agent.close()
    except Exception as exc:  # anything unplanned is an error verdict, never a silent exit
        outcome, reasons = "error", [f"{type(exc).__name__}: {exc}"]
    run.timings["total"] = round(time.monotonic() - t0, 3)
    common = {"serial": run.unit.serial, "robot_model": run.unit.robot, "tool_kg": run.unit.tool_kg,
              "station": run.station, "started_at": started_at, "timings_s": run.timings}
    try:
        verdict = UnitVerdict(**common, finished_at=datetime.now(UTC), outcome=outcome, exit_code=EXIT[outcome],
                              reasons=reasons, **facts)
    except ValueError as exc:  # evidence that does not fit the verdict is an error, still written down
        verdict = UnitVerdict(**common, finished_at=datetime.now(UTC), outcome="error", exit_code=EXIT["error"],
                              reasons=[*reasons, f"verdict evidence refused: {exc}"])
    write_verdict(run.home, verdict)
    _write_report(run.home, verdict.serial)
    return verdict


def _drive(run: StationRun, agent: UnitAgent, session: Any, facts: dict[str, Any]) -> None:
    path = _record_upload(run)
    t = time.monotonic()
    result = agent.upload(path, session_id=f"eol-{int(time.time())}", robot_model=run.unit.robot,
                          timeout_s=run.upload_timeout_s)
    _timed(run, "upload", t)
    verdict = result.verdict
    facts["upload_sha256"] = verdict.upload_sha256 or None
    facts["health"] = verdict.health
    if not verdict.accepted:
        raise StationStop("rejected", f"upload rejected: {verdict.code}: {verdict.reason}")
    facts["job_id"] = verdict.job_id
    t = time.monotonic()
    final = follow_job(session, verdict.job_id or "", timeout_s=run.job_timeout_s, on_progress=run.on_progress)
    _timed(run, "job", t)
    facts["job_dir"] = run.home / "service" / "jobs" / (verdict.job_id or "")
    if final.state != "published" or final.model is None:
        outcome = "rejected" if final.state == "rejected" else "error"
        raise StationStop(outcome, *(final.reasons or [f"job {final.state}: {final.message}"]))
    facts["model"] = {k: final.model.get(k) for k in ("name", "version", "sha256", "parent")}
    t = time.monotonic()
    ack = agent.wait_for_install(int(final.model["version"]), run.install_timeout_s)
    _timed(run, "install", t)
    if not ack.installed:
        raise StationStop("error", f"unit refused the model: {ack.reason}")
    facts["install"] = {"version": ack.version, "sha256": ack.sha256, "acknowledged_at": datetime.now(UTC)}
    t = time.monotonic()
    facts["verification"] = verification = _verify(run, agent)
    _timed(run, "verify", t)
    if verification["false_alarms"] or verification["probe_detected"] < verification["probe_impacts"]:
        raise StationStop("rejected", f"verification on the unit: {verification['false_alarms']} false alarms in "
                          f"{verification['free_motion_s']:.0f} s of free motion, {verification['probe_detected']} "
                          f"of {verification['probe_impacts']} probe impacts detected")


def _record_upload(run: StationRun) -> Path:
    if run.replay is not None:
        return run.replay
    t = time.monotonic()
    path = run.unit.record("free_motion", run.minutes, run.unit_dir / "upload" / "free_motion.parquet")
    _timed(run, "free_motion", t)
    return path


def _verify(run: StationRun, agent: UnitAgent) -> dict[str, Any]:
    """Replay free motion and the probe fixture through the installed model on the unit's runtime."""
    from pipelines.data.recording import read_recording

    robot = replay_robot(run.replay) if run.replay is not None else run.unit.nominal_robot()
    detector = agent.detector(robot)
    folder = run.unit_dir / "verify"
    free = read_recording(run.unit.record("free_motion", run.verify_minutes, folder / "free.parquet",
                                          session="verify"))
    probe = read_recording(run.unit.record("station_probe", run.probe_minutes, folder / "probe.parquet",
                                           session="verify"))
    free_outcome = _events(detector.replay(free), free)
    detector.reset()
    probe_outcome = _events(detector.replay(probe), probe)
    return {"free_motion_s": free.duration_s, "false_alarms": free_outcome.false_positives,
            "probe_impacts": len(probe_outcome.first_alarm),
            "probe_detected": int((probe_outcome.first_alarm >= 0).sum())}


def _events(alarms: Any, recording: Any) -> Any:
    from pipelines.evaluate.events import segment_start_mask
    from pipelines.evaluate.metrics import event_outcome

    n = len(recording)
    grace = int(round(GRACE_MS * recording.header.rate_hz / 1000.0))
    return event_outcome(alarms.astype(bool), recording.collision.astype(bool), segment_start_mask(None, n),
                         grace_samples=grace, tolerance_samples=0)


def _write_report(home: Path, serial: str) -> None:
    """Write the unit's acceptance report and the index; a report that cannot be built is logged, never fatal
    (the verdict is the record; `fleet report --serial SN` rebuilds the report later)."""
    from fleet.station.reports import write_unit_reports

    try:
        html, index = write_unit_reports(home, serial)
    except Exception as exc:  # noqa: BLE001 - the verdict stands without its report
        logging.getLogger(__name__).warning("acceptance report of %s not written: %s", serial, exc)
        return
    logging.getLogger(__name__).info("acceptance report %s, index %s", html, index)
