"""The service's job executors: claim queued jobs and run each (`run_job`); the local pool is the default.

A `concurrent.futures.ProcessPoolExecutor` (spawn) runs at most `config.workers` jobs at once. The
pool's process claims each job under its own worker id, and the child heartbeats and moves it under
that id; children die with the pool's process (each watches its parent pid), so a service killed
mid-job leaves no orphan writing into the job folder, and the restarted service's `recover()`
re-queues the job. A child that crashes gives its job back to the queue. Progress events from the
children reach the `progress` callable in the pool's process (`poll()` drains them). `JobExecutor`
is what the pool shares with the Ray executor (`fleet.service.ray_pool`); `make_executor` picks one
by the config's `executor`.
"""

from __future__ import annotations

import os
import queue as queue_mod
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from typing import Any

from fleet.service.config import ServiceConfig
from fleet.service.jobs import Job, JobQueue, JobQueueError, worker_id
from fleet.service.worker import JobOutcome, ProgressCallback, ProgressEvent, run_job

_child_progress: Any = None


def _die_with_parent(parent_pid: int, period_s: float = 0.25) -> None:
    """Exit this process within `period_s` of its parent's death (a daemon thread watches the parent pid:
    an orphan is re-parented, so its parent pid changes); exit now if the parent is already gone."""
    if os.getppid() != parent_pid:
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(period_s)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _init_child(progress_queue: Any, parent_pid: int) -> None:
    global _child_progress
    _die_with_parent(parent_pid)
    _child_progress = progress_queue


def run_configured(job: Job, config: ServiceConfig, *, progress: ProgressCallback | None,
                   queue: JobQueue | None = None, worker: str | None = None) -> JobOutcome:
    """Run one claimed job with everything the service config says (every executor runs jobs through this)."""
    return run_job(job, home=config.resolved_home(), baseline_ref=config.baseline_ref,
                   source_collisions=config.source_collisions, gates=config.gates, progress=progress,
                   baseline_dir=config.baseline_dir, params=config.job, queue=queue, worker=worker,
                   actor=config.name, alias=config.publish_alias, uploads=config.storage.uploads)


def _run_in_child(job_json: str, config_json: str, worker: str) -> JobOutcome:
    """Run one job in a pool process (its progress goes back through the pool's queue)."""
    config = ServiceConfig.model_validate_json(config_json)
    job = Job.model_validate_json(job_json)
    jobs = JobQueue(config.db_path(), lease_s=config.lease_s)

    def progress(event: ProgressEvent) -> None:
        if _child_progress is not None:
            _child_progress.put(event.model_dump_json())

    try:
        return run_configured(job, config, progress=progress, queue=jobs, worker=worker)
    finally:
        jobs.close()


class JobExecutor:
    """What every executor of the service's jobs shares: claims in fair order up to `config.workers` at once,
    lease renewal for the jobs it runs, crash → back to the queue, progress to `progress`.

    A subclass starts one claimed job (`_submit`, returning a handle) and says whether a handle is done
    (`_done`) and what it gave (`_result`, raising when the run crashed).
    """

    def __init__(self, config: ServiceConfig, *, progress: ProgressCallback | None = None) -> None:
        self.config = config
        self.queue = JobQueue(config.db_path(), lease_s=config.lease_s)
        self.worker = worker_id()
        self.progress = progress
        self._inflight: dict[str, Any] = {}

    def _submit(self, job: Job) -> Any:
        raise NotImplementedError

    def _done(self, handle: Any) -> bool:
        raise NotImplementedError

    def _result(self, handle: Any) -> JobOutcome:
        raise NotImplementedError

    def _drain(self) -> None:
        """Forward the progress events that came in since the last call."""

    def recover(self) -> list[str]:
        """Re-queue the jobs a dead worker left (call at service start); return their ids."""
        return self.queue.recover(max_attempts=self.config.max_attempts)

    def poll(self) -> list[JobOutcome]:
        """Forward progress, collect finished jobs, claim new ones up to the limit; return the finished."""
        self._drain()
        finished = [self._collect(job_id, h) for job_id, h in list(self._inflight.items()) if self._done(h)]
        for outcome in finished:
            if outcome is not None:
                self._inflight.pop(outcome.job_id, None)
        while len(self._inflight) < self.config.workers and (job := self.queue.claim(self.worker)) is not None:
            self._inflight[job.job_id] = self._submit(job)
        return [o for o in finished if o is not None and o.state != "queued"]

    def _collect(self, job_id: str, handle: Any) -> JobOutcome | None:
        try:
            return self._result(handle)
        except BrokenProcessPool as exc:
            return self._crashed(job_id, f"its worker process died ({exc})")
        except Exception as exc:  # a lost lease, a dead Ray worker, a database error: the queue decides
            return self._crashed(job_id, f"{type(exc).__name__}: {exc}")

    def _crashed(self, job_id: str, reason: str) -> JobOutcome:
        self._inflight.pop(job_id, None)
        job = self.queue.get(job_id)
        state = job.state
        if job.worker == self.worker and state in ("running", "gated"):
            state = self.queue.release(job_id, self.worker, reason, max_attempts=self.config.max_attempts)
        return JobOutcome(job_id=job_id, serial=job.serial, state=state, accepted=None, summary=reason,
                          reasons=[reason], job_dir=self.config.service_dir() / "jobs" / job_id)

    def renew_leases(self) -> None:
        """Extend the lease of every job this executor runs (a worker still starting up, importing torch on
        a loaded machine, has not begun its own heartbeat yet; a Ray task has none of its own)."""
        for job_id, handle in list(self._inflight.items()):
            if not self._done(handle):
                try:
                    self.queue.heartbeat(job_id, self.worker)
                except JobQueueError:
                    pass  # no longer ours: the run's result will say so

    @property
    def busy(self) -> int:
        """How many jobs are running now."""
        return len(self._inflight)

    def run_until_idle(self, timeout_s: float, interval_s: float = 0.2) -> list[JobOutcome]:
        """Poll until no job is queued or running (or `timeout_s` passes); return every finished outcome."""
        deadline, outcomes = time.monotonic() + timeout_s, []
        last_renew = time.monotonic()
        while time.monotonic() < deadline:
            outcomes += self.poll()
            if not self._inflight and not self.queue.list("queued"):
                break
            if time.monotonic() - last_renew > self.config.lease_s / 3:
                self.renew_leases()
                last_renew = time.monotonic()
            time.sleep(interval_s)
        self._drain()
        return outcomes

    def _give_back_inflight(self, reason: str) -> None:
        for job_id in list(self._inflight):
            job = self.queue.get(job_id)
            if job.worker == self.worker and job.state in ("running", "gated"):
                self.queue.release(job_id, self.worker, reason, max_attempts=job.attempts + 1)
        self._inflight.clear()

    def close(self) -> None:
        """Stop: running jobs go back to the queue."""
        self._give_back_inflight("the service stopped")
        self.queue.close()


class WorkerPool(JobExecutor):
    """Runs the service's queued jobs, `config.workers` at a time, in local child processes."""

    def __init__(self, config: ServiceConfig, *, progress: ProgressCallback | None = None) -> None:
        super().__init__(config, progress=progress)
        self._ctx = get_context("spawn")
        self._events = self._ctx.Queue()
        self._executor = self._new_executor()

    def _new_executor(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.config.workers, mp_context=self._ctx,
                                   initializer=_init_child, initargs=(self._events, os.getpid()))

    def _submit(self, job: Job) -> Future[JobOutcome]:
        return self._executor.submit(_run_in_child, job.model_dump_json(), self.config.model_dump_json(),
                                     self.worker)

    def _done(self, handle: Future[JobOutcome]) -> bool:
        return handle.done()

    def _result(self, handle: Future[JobOutcome]) -> JobOutcome:
        return handle.result()

    def _crashed(self, job_id: str, reason: str) -> JobOutcome:
        if getattr(self._executor, "_broken", False):
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = self._new_executor()
        return super()._crashed(job_id, reason)

    def _drain(self) -> None:
        while True:
            try:
                raw = self._events.get_nowait()
            except queue_mod.Empty:
                return
            if self.progress is not None:
                self.progress(ProgressEvent.model_validate_json(raw))

    def close(self) -> None:
        """Stop the pool: running children are stopped and their jobs go back to the queue."""
        processes = list(getattr(self._executor, "_processes", {}).values())
        self._executor.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()
        for process in processes:
            process.join(timeout=10)
        super().close()


def make_executor(config: ServiceConfig, *, progress: ProgressCallback | None = None) -> JobExecutor:
    """Return the executor `config.executor` names: the local process pool, or Ray tasks (`ray_address`)."""
    if config.executor == "ray":
        from fleet.service.ray_pool import RayPool

        return RayPool(config, progress=progress)
    return WorkerPool(config, progress=progress)
