"""The fine-tune worker: one claimed job → `run_finetune_job` → gated → published | rejected | failed.

`run_job` runs one job in the calling process: it writes the job's `FinetuneJobSpec` into
`FLEET_HOME/service/jobs/{job_id}/` (the job's --out folder), runs the existing fine-tune job,
records the gate verdict, and publishes an accepted model through `fleet.publish.publish_unit_model`
as `unit/{serial}` with lineage to the baseline. With a `JobQueue` it moves the job through the
state machine itself (and only while its worker holds the lease); progress goes to a callable
(the service puts it on Zenoh). `fleet.service.pool.WorkerPool` runs it in a local process pool.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from fleet.service.config import JobParameters
from fleet.service.jobs import Job, JobQueue, JobQueueError, JobState
from registry.config import BlobsConfig

PROGRESS_SCHEMA_VERSION = 1


class ProgressEvent(BaseModel):
    """One step of a job, as the service publishes it on `jobs/{job_id}/progress` (JobProgress's fields)."""

    job_id: str
    state: JobState
    step: str
    fraction: float = Field(ge=0, le=1)
    message: str = ""


ProgressCallback = Callable[[ProgressEvent], None]


class PublishedModel(BaseModel):
    """The registry version an accepted job published."""

    name: str
    version: int
    sha256: str
    parent: str | None = Field(description="the baseline 'name:version' it was fine-tuned from")


class JobOutcome(BaseModel):
    """How one job ended: its final state, the gate verdict's reasons, the model if published."""

    job_id: str
    serial: str
    state: JobState
    accepted: bool | None = Field(description="the gate verdict; None when the job failed before it")
    summary: str
    reasons: list[str] = Field(default_factory=list, description="each failed gate's reason, or the error")
    job_dir: Path
    model: PublishedModel | None = None
    collision_ratio: float | None = None
    threshold: float | None = None


def job_dir(home: Path, job_id: str) -> Path:
    """Return FLEET_HOME/service/jobs/{job_id}: the fine-tune job's --out folder."""
    return home / "service" / "jobs" / job_id


def build_spec(job: Job, *, home: Path, baseline_dir: Path, source_collisions: list[Path], gates: Path | None,
               params: JobParameters, model_version: str = "candidate") -> Any:
    """Return the FinetuneJobSpec of one job: the upload as target, the service's baseline and source data."""
    from pipelines.jobs.finetune_job import FinetuneJobSpec

    optional = {k: v for k, v in (("lr", params.lr), ("batch_size", params.batch_size),
                                  ("max_epochs", params.max_epochs)) if v is not None}
    return FinetuneJobSpec(baseline=baseline_dir, target=[job.upload_path], source_collisions=list(source_collisions),
                           out=job_dir(home, job.job_id), gates=gates, collision_ratio=params.collision_ratio,
                           holdout_minutes=params.holdout_minutes, select_minutes=params.select_minutes,
                           calibrate_threshold=params.calibrate_threshold, source_free_ratio=params.source_free_ratio,
                           threads=params.threads, seed=params.seed, model_version=model_version, **optional)


class _Heartbeat:
    """Extends a job's lease every lease/3 s on a thread while the job runs; notes when the lease is lost."""

    def __init__(self, queue: JobQueue | None, job_id: str, worker: str | None) -> None:
        self.queue, self.job_id, self.worker = queue, job_id, worker
        self.lost: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> _Heartbeat:
        if self.queue is not None and self.worker is not None:
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)

    def _run(self) -> None:
        assert self.queue is not None and self.worker is not None
        beat = JobQueue(self.queue.db_path, lease_s=self.queue.lease_s)
        while not self._stop.wait(self.queue.lease_s / 3):
            try:
                beat.heartbeat(self.job_id, self.worker)
            except JobQueueError as exc:
                self.lost = str(exc)
                break
        beat.close()


def run_job(job: Job, *, home: Path, baseline_ref: str, source_collisions: list[Path], gates: Path | None,
            progress: ProgressCallback | None = None, baseline_dir: Path, params: JobParameters | None = None,
            queue: JobQueue | None = None, worker: str | None = None, actor: str = "fleet-service",
            alias: str = "candidate", uploads: BlobsConfig | None = None) -> JobOutcome:
    """Run one claimed job to its end state: fine-tune, gate, publish if accepted; return the outcome.

    With `queue` and `worker` the job is moved running → gated → published | rejected (or failed)
    in the queue, heartbeating its lease meanwhile; without, the caller records the outcome. With
    `uploads` (the service's `storage.uploads`) the upload is copied from that object store into the
    job folder first, by its sha256, so the job needs no access to the service's disk.
    """
    say = _Reporter(job.job_id, progress)
    out = job_dir(home, job.job_id)
    try:
        job = _with_staged_upload(job, out, home, uploads)
        spec = build_spec(job, home=home, baseline_dir=baseline_dir, source_collisions=source_collisions,
                          gates=gates, params=params or JobParameters())
        say("running", "finetune", 0.05, f"fine-tuning {job.serial} from {baseline_ref}")
        with _Heartbeat(queue, job.job_id, worker) as beat:
            result = _finetune(spec)
        if beat.lost is not None:
            raise JobQueueError(f"{beat.lost}; its result is not published")
        outcome = _gated(job, result, out)
        _move(queue, job.job_id, "gated", worker, accepted=result.accepted, summary=outcome.summary,
              reasons=outcome.reasons, job_dir=str(out))
        say("gated", "gates", 0.85, outcome.summary)
        if result.accepted:
            outcome = _publish(outcome, result, spec, home, baseline_ref, actor, alias)
    except JobQueueError:
        raise
    except Exception as exc:  # any error ends the job as failed, with its reason recorded
        outcome = JobOutcome(job_id=job.job_id, serial=job.serial, state="failed", accepted=None,
                             summary=f"failed: {exc}", reasons=[f"{type(exc).__name__}: {exc}"], job_dir=out)
    _finish(queue, worker, outcome)
    say(outcome.state, "done", 1.0, outcome.summary)
    return outcome


def _with_staged_upload(job: Job, out: Path, home: Path, uploads: BlobsConfig | None) -> Job:
    """The job reading its own copy of the upload from the object store (unchanged without one)."""
    from fleet.service.storage import open_upload_store, stage_upload, staged_path

    store = open_upload_store(uploads, home / "service")
    if store is None:
        return job
    staged = stage_upload(store, job.upload_sha256, staged_path(out, job.upload_path.name))
    return job.model_copy(update={"upload_path": staged})


class _Reporter:
    def __init__(self, job_id: str, progress: ProgressCallback | None) -> None:
        self.job_id, self.progress = job_id, progress

    def __call__(self, state: JobState, step: str, fraction: float, message: str) -> None:
        if self.progress is not None:
            self.progress(ProgressEvent(job_id=self.job_id, state=state, step=step, fraction=fraction,
                                        message=message))


def _finetune(spec: Any) -> Any:
    from pipelines.jobs.finetune_job import run_finetune_job

    return run_finetune_job(spec)


def _gated(job: Job, result: Any, out: Path) -> JobOutcome:
    verdict = result.verdict
    return JobOutcome(job_id=job.job_id, serial=job.serial, state="published" if result.accepted else "rejected",
                      accepted=result.accepted, summary=verdict.summary(),
                      reasons=[c.reason or c.name for c in verdict.failures], job_dir=out,
                      collision_ratio=result.collision_ratio, threshold=result.threshold)


def _publish(outcome: JobOutcome, result: Any, spec: Any, home: Path, baseline_ref: str, actor: str,
             alias: str) -> JobOutcome:
    from fleet.publish import publish_unit_model
    from registry.api import Registry
    from registry.home import registry_root

    with Registry(registry_root(home)) as registry:
        parent = registry.resolve(baseline_ref)
        manifest = published_for_upload(registry, outcome.serial, spec.target[0])
        if manifest is None:
            manifest = publish_unit_model(registry, result, spec, baseline_ref=baseline_ref, actor=actor,
                                          alias=alias, reason=f"job {outcome.job_id}: passed gates ({outcome.summary})")
    model = PublishedModel(name=manifest.name, version=manifest.version, sha256=manifest.artifact.sha256,
                           parent=f"{parent.name}:{parent.version}")
    return outcome.model_copy(update={"model": model})


def published_for_upload(registry: Any, serial: str, upload: Path) -> Any:
    """Return the unit model already published from this upload file (by its sha256), None when there is none.

    A job re-run after its worker died between publishing and recording it finds its model here
    instead of publishing a second version.
    """
    from pipelines.jobs.finetune_job import file_sha256

    name = f"unit/{serial}"
    versions = [m for m in registry.list_models(prefix=name) if m.name == name]
    if not versions:
        return None
    sha = file_sha256(upload)
    for summary in sorted(versions, key=lambda m: -m.version):
        manifest = registry.resolve(f"{name}:{summary.version}")
        if any(d.role == "upload" and d.sha256 == sha for d in manifest.datasets):
            return manifest
    return None


def record_outcome(queue: JobQueue, worker: str, outcome: JobOutcome) -> None:
    """Record the end of a job that ran without the queue (a Ray task on another machine): gated when its
    gates ran, then its end state; raise JobQueueError when `worker` no longer holds the job."""
    if outcome.accepted is not None:
        _move(queue, outcome.job_id, "gated", worker, accepted=outcome.accepted, summary=outcome.summary,
              reasons=outcome.reasons, job_dir=str(outcome.job_dir))
    _finish(queue, worker, outcome)


def _move(queue: JobQueue | None, job_id: str, state: JobState, worker: str | None, **info: Any) -> None:
    if queue is not None:
        queue.transition(job_id, state, worker=worker, **info)


def _finish(queue: JobQueue | None, worker: str | None, outcome: JobOutcome) -> None:
    """Record the end state: published or rejected from gated, failed from wherever the job stood."""
    if queue is None:
        return
    info = {"summary": outcome.summary, "reasons": outcome.reasons,
            "model": None if outcome.model is None else outcome.model.model_dump()}
    _move(queue, outcome.job_id, outcome.state, worker, **info)
