"""The fleet service process: intake → job queue → worker pool → registry → model offer, over one zenoh session.

    fleet service run --config deploy/service.toml [--home DIR] [--endpoint tcp/127.0.0.1:7447]

An upload the intake accepts is checked for unit health (friction against the fleet), queued as a
fine-tune job (idempotent per upload sha256) and run by the local process pool; its progress goes out on
`jobs/{id}/progress` (and a queryable there answers the job's durable state), a published model is offered
to its unit, and the unit's ack is recorded. A restarted service re-queues the jobs its dead workers left.
Without `--config` (`python -m fleet.service.app --intake-only`) it runs intake and offers alone.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from fleet.service.intake import AcceptedUpload, Intake, Rejection, refuse
from fleet.service.offers import OfferDesk
from fleet.transport import keys
from fleet.transport.chunks import put_reliable
from fleet.transport.messages import IntakeVerdict, JobProgress, ModelAck, UploadManifest
from fleet.transport.session import exit_on_sigterm, open_service_session
from registry.home import resolve_home

log = logging.getLogger(__name__)
RECOVER_EVERY_S = 5.0
WAITING_EVERY_S = 1.0  # how often the queued jobs' places are checked and, when changed, told
TERMINAL = ("published", "rejected", "failed")
INSPECTABLE = ("collision_spike", "labels_in_free_motion")  # rejected uploads whose friction still tells


def service_root(home: Path) -> Path:
    """Return the service's state folder inside a fleet home (`HOME/service`)."""
    return Path(home) / "service"


class UploadChecks:
    """The intake's hooks for one service config: unit known, content valid, health, job queued."""

    def __init__(self, config: Any, home: Path) -> None:
        from fleet.service.storage import open_upload_store
        from pipelines.acceptance.gates import load_gates
        from pipelines.data.validation import min_free_motion_s

        self.config, self.home = config, home
        self.uploads = open_upload_store(config.storage.uploads, service_root(home))
        gates = load_gates(config.gates)
        self.min_s = min_free_motion_s(gates.evidence.min_free_motion_minutes, config.job.holdout_minutes,
                                       config.job.min_train_minutes)

    def check_unit(self, manifest: UploadManifest) -> Rejection | None:
        """Refuse an upload from a serial the fleet does not expect, or of another robot model, at once."""
        known = self.config.known_serials
        if known is not None and manifest.serial not in known:
            return refuse("unknown_serial", f"serial {manifest.serial} is not a unit this fleet expects")
        if manifest.robot_model != self.config.robot_model:
            return refuse("wrong_robot_model", f"upload is of a {manifest.robot_model}, this service fine-tunes "
                          f"{self.config.robot_model}")
        return None

    def validate(self, path: Path, manifest: UploadManifest) -> Rejection | None:
        """Content checks of the assembled recording (pipelines.data.validation); the first problem, or None."""
        from pipelines.data.validation import validate_upload

        problems = validate_upload(path, expected_robot_model=self.config.robot_model, min_free_motion_s=self.min_s,
                                   known_serials=self.config.known_serials, settings=self.config.validation)
        if not problems:
            return None
        more = f" (and {', '.join(p.code for p in problems[1:])})" if len(problems) > 1 else ""
        # motion the unit really made (spikes, labels) is still an inspection of its joints
        health = self.health(path, manifest.sha256) if problems[0].code in INSPECTABLE else None
        return refuse(problems[0].code, problems[0].reason + more, health)

    def health(self, path: Path, upload_sha256: str) -> dict[str, Any]:
        """Identify the unit's friction from its upload and compare it with the fleet's (recorded)."""
        from fleet.service.health_store import HealthStore, assess_and_record
        from pipelines.data.recording import read_recording

        store = HealthStore(self.config.db_path())
        try:
            return assess_and_record(store, read_recording(path), upload_sha256=upload_sha256).model_dump(mode="json")
        finally:
            store.close()

    def accept(self, upload: AcceptedUpload) -> dict[str, Any]:
        """Assess the unit's health against the fleet, put the recording into the object store (when the
        service has one), queue its fine-tune job; return the verdict's extras."""
        from fleet.service.jobs import JobQueue
        from fleet.service.storage import store_upload

        health = self.health(upload.path, upload.sha256)
        if self.uploads is not None:
            store_upload(self.uploads, upload.path, upload.sha256)
        jobs = JobQueue(self.config.db_path(), lease_s=self.config.lease_s)
        try:
            job_id = jobs.submit(upload.manifest.serial, upload.path, upload.sha256)
        finally:
            jobs.close()
        return {"job_id": job_id, "health": health}

    def record(self, manifest: UploadManifest | None, verdict: IntakeVerdict) -> None:
        """Record what the intake decided about an upload in the service database."""
        from fleet.service.jobs import JobQueue

        if manifest is None:
            return
        jobs = JobQueue(self.config.db_path(), lease_s=self.config.lease_s)
        try:
            path = service_root(self.home) / "uploads" / manifest.serial / manifest.session / manifest.file_name
            jobs.record_upload(manifest.serial, manifest.session, accepted=verdict.accepted, code=verdict.code,
                               reason=verdict.reason, upload_sha256=verdict.upload_sha256 or None,
                               path=path if verdict.accepted else None, job_id=verdict.job_id)
        finally:
            jobs.close()


class FleetService:
    """One running fleet service on a zenoh session: intake, pool, publication, offers, progress."""

    def __init__(self, session: zenoh.Session, config: Any, home: Path) -> None:
        from fleet.service.jobs import JobQueue
        from fleet.service.pool import make_executor

        self.session, self.config, self.home = session, config, home
        checks = UploadChecks(config, home)
        self.pool = make_executor(config, progress=self._progress_event)
        self._told: dict[str, str] = {}  # job id -> the waiting message last put
        self._queue = lambda: JobQueue(config.db_path(), lease_s=config.lease_s)  # one per thread: sqlite
        self.desk = OfferDesk(session, on_ack=self._on_ack)
        self.intake = Intake(session, service_root(home), check_unit=checks.check_unit, validate=checks.validate,
                             on_accepted=checks.accept, on_verdict=checks.record,
                             max_sending=config.max_sending_uploads)
        self._progress_q = session.declare_queryable(f"{keys.PREFIX}/jobs/*/progress", self._on_progress_query)
        self._token = session.liveliness().declare_token(keys.alive_service(config.name))

    def run(self, stop: threading.Event) -> None:
        """Serve until `stop` is set: recover dead workers' jobs, poll the pool, offer published models."""
        self.intake.start()
        requeued = self.pool.recover()
        log.info("fleet service %s ready (re-queued %d jobs)", self.config.name, len(requeued))
        print(f"fleet service {self.config.name} ready", flush=True)
        self._reoffer_published()
        last_recover = last_waiting = time.monotonic()
        try:
            while not stop.wait(0.2):
                for outcome in self.pool.poll():
                    self._finished(outcome)
                if time.monotonic() - last_waiting > WAITING_EVERY_S:
                    self._tell_waiting()
                    last_waiting = time.monotonic()
                if time.monotonic() - last_recover > RECOVER_EVERY_S:
                    self.pool.renew_leases()
                    self.pool.recover()
                    last_recover = time.monotonic()
        finally:
            self.close()

    def close(self) -> None:
        """Stop the pool (running jobs are re-queued at the next start), intake and offers."""
        self.pool.close()
        self.intake.close()
        self.desk.close()
        self._progress_q.undeclare()
        self._token.undeclare()

    def _finished(self, outcome: Any) -> None:
        log.info("job %s of %s: %s (%s)", outcome.job_id, outcome.serial, outcome.state, outcome.summary)
        put_reliable(self.session, keys.job_progress(outcome.job_id), self._progress_of(outcome.job_id))
        if outcome.state == "published" and outcome.model is not None:
            self._offer(outcome.serial, f"{outcome.model.name}:{outcome.model.version}")

    def _offer(self, serial: str, ref: str) -> None:
        from registry.api import Registry
        from registry.home import registry_root

        with Registry(registry_root(self.home)) as registry:
            manifest = registry.resolve(ref)
            artifact = registry.read_artifact(ref)
        offer = self.desk.offer(serial, artifact, manifest.model_dump_json())
        log.info("offered %s:%d to %s", offer.name, offer.version, serial)

    def _reoffer_published(self) -> None:
        latest: dict[str, Any] = {}
        jobs = self._queue()
        try:
            published = jobs.list("published")
        finally:
            jobs.close()
        for job in published:
            model = job.info.get("model")
            if model and (job.serial not in latest or job.updated_at > latest[job.serial][0]):
                latest[job.serial] = (job.updated_at, f"{model['name']}:{model['version']}")
        for serial, (_, ref) in latest.items():
            self._offer(serial, ref)

    def _tell_waiting(self) -> None:
        """Put a `queued`/`waiting` progress event for each queued job whose place in the queue changed: a
        unit whose job waits for a worker sees where it stands, not silence."""
        jobs = self._queue()
        try:
            places, running = jobs.waiting(), jobs.running_count()
        finally:
            jobs.close()
        told = {}
        for place in places:
            message = waiting_message(place, running, self.config.workers)
            told[place.job_id] = message
            if self._told.get(place.job_id) != message:
                put_reliable(self.session, keys.job_progress(place.job_id),
                             JobProgress(job_id=place.job_id, state="queued", step="waiting", fraction=0.0,
                                         message=message))
        self._told = told

    def _progress_event(self, event: Any) -> None:
        put_reliable(self.session, keys.job_progress(event.job_id),
                     JobProgress(job_id=event.job_id, state=event.state, step=event.step,
                                 fraction=event.fraction, message=event.message))

    def _progress_of(self, job_id: str) -> JobProgress:
        jobs = self._queue()
        try:
            job = jobs.get(job_id)
        finally:
            jobs.close()
        info = job.info
        done = job.state in TERMINAL
        message = str(info.get("summary") or info.get("error") or "")
        if job.state == "queued":
            return JobProgress(job_id=job_id, state="queued", step="waiting", fraction=0.0,
                               message=self._told.get(job_id, "waiting for a worker"))
        return JobProgress(job_id=job_id, state=job.state, step="done" if done else job.state,
                           fraction=1.0 if done else 0.0, message=message,
                           reasons=[str(r) for r in info.get("reasons") or []], model=info.get("model"))

    def _on_progress_query(self, query: zenoh.Query) -> None:
        try:
            job_id = str(query.key_expr).split("/")[3]
            query.reply(query.key_expr, self._progress_of(job_id).to_bytes())
        except Exception as exc:  # an unknown job id: say so rather than stay silent
            query.reply_err(f"{type(exc).__name__}: {exc}".encode())

    def _on_ack(self, ack: ModelAck) -> None:
        log.info("unit %s acknowledged %s:%d installed=%s (%s)", ack.serial, "model", ack.version, ack.installed,
                 ack.reason)


def waiting_message(place: Any, running: int, workers: int) -> str:
    """Say where a queued job stands, for its unit: its place in the queue and why it waits."""
    why = "its unit's previous job runs first" if place.unit_busy else f"{running} of {workers} workers busy"
    return f"waiting for a worker: {place.position} of {place.waiting} in the queue ({why})"


def serve(config_path: Path | None, *, home: Path | None = None, endpoint: str | None = None,
          stop: threading.Event | None = None, intake_only: bool = False) -> None:
    """Run the fleet service until `stop` is set or the process is told to stop (SIGTERM, Ctrl-C)."""
    stop = stop or threading.Event()
    if intake_only or config_path is None:
        return _serve_intake(resolve_home(home), endpoint=endpoint, stop=stop)
    from fleet.service.config import load_service_config

    config = load_service_config(config_path)
    if home is not None:
        config = config.model_copy(update={"home": Path(home).absolute()})
    zenoh_config = str(config.zenoh_config) if config.zenoh_config else None
    with open_service_session(endpoint, zenoh_config) as session:
        FleetService(session, config, config.resolved_home()).run(stop)


def _serve_intake(home: Path, *, endpoint: str | None, stop: threading.Event, name: str = "fleet") -> None:
    with open_service_session(endpoint) as session:
        token = session.liveliness().declare_token(keys.alive_service(name))
        desk = OfferDesk(session)
        with Intake(session, service_root(home)):
            print(f"fleet service {name} ready (intake only)", flush=True)
            while not stop.wait(0.5):
                pass
        desk.close()
        token.undeclare()


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point (`python -m fleet.service.app`); `fleet service run` calls `serve`."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--config", type=Path, default=None)
    parser.add_argument("--home", type=Path, default=None)
    parser.add_argument("--endpoint", default=None)
    parser.add_argument("--intake-only", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    exit_on_sigterm()
    try:
        serve(args.config, home=args.home, endpoint=args.endpoint, intake_only=args.intake_only)
    except (KeyboardInterrupt, SystemExit):
        pass


if __name__ == "__main__":
    main()
