"""Fine-tune jobs as Ray tasks (`executor = "ray"` in the service config): more than one machine's CPUs.

The service's process still owns the job queue: it claims each job in fair order under its own worker id,
renews the job's lease while the task runs, and records the task's outcome (gated, then published,
rejected or failed). The task runs `run_job` without the queue (a Ray worker on another machine has no
business in the service's SQLite file), with torch's thread count set inside the task from `job.threads`
(a Ray worker starts with OMP_NUM_THREADS=1), so it trains bit for bit as the local pool does. A task
whose worker dies raises on `ray.get`; its job goes back to the queue as a crashed local child's does
(Ray's own retries are off: the queue counts attempts). Progress events travel back through a
`ray.util.queue.Queue` actor. Every Ray worker must see the same FLEET_HOME (uploads, job folders,
registry) at the same path, e.g. a shared mount (deploy/ray/README.md).

    pip install 'cobot-fleet[plant]'     # ray
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from fleet.service.config import ServiceConfig
from fleet.service.jobs import Job, JobQueueError
from fleet.service.pool import JobExecutor, run_configured
from fleet.service.worker import JobOutcome, ProgressCallback, ProgressEvent, record_outcome

log = logging.getLogger(__name__)
PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder that holds fleet/, pipelines/, registry/


class RayUnavailableError(RuntimeError):
    """The config selects the Ray executor but Ray is not installed."""


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailableError("executor = 'ray' needs Ray: pip install 'cobot-fleet[plant]'") from exc
    return ray


def connect_ray(address: str | None, *, num_cpus: int) -> bool:
    """Join the Ray cluster at `address`, or start a local Ray instance with `num_cpus` CPUs when None.

    Returns True when this call started or joined Ray (and so should shut it down), False when this
    process was connected already. A local instance's workers import this source tree (PYTHONPATH).
    """
    ray = _import_ray()
    if ray.is_initialized():
        return False
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    if address:
        ray.init(address=address, **options)
    else:
        ray.init(num_cpus=num_cpus, runtime_env={"env_vars": {"PYTHONPATH": str(PACKAGE_ROOT)}}, **options)
    return True


def run_in_ray(job_json: str, config_json: str, progress_queue: Any) -> str:
    """Run one claimed job in a Ray worker (`run_job` without the queue); return its JobOutcome as JSON."""
    import torch

    config = ServiceConfig.model_validate_json(config_json)
    torch.set_num_threads(config.job.threads)
    job = Job.model_validate_json(job_json)

    def progress(event: ProgressEvent) -> None:
        progress_queue.put(event.model_dump_json())

    return run_configured(job, config, progress=progress).model_dump_json()


class RayPool(JobExecutor):
    """Runs the service's queued jobs, `config.workers` at a time, as Ray tasks of `job.threads` CPUs each."""

    def __init__(self, config: ServiceConfig, *, progress: ProgressCallback | None = None) -> None:
        super().__init__(config, progress=progress)
        self._ray = _import_ray()
        self._owns_ray = connect_ray(config.ray_address, num_cpus=config.workers * config.job.threads)
        from ray.util.queue import Queue

        self._events = Queue(actor_options={"num_cpus": 0})
        self._task = self._ray.remote(run_in_ray).options(num_cpus=config.job.threads, max_retries=0)

    def _submit(self, job: Job) -> Any:
        return self._task.remote(job.model_dump_json(), self.config.model_dump_json(), self._events)

    def _done(self, handle: Any) -> bool:
        ready, _ = self._ray.wait([handle], timeout=0)
        return bool(ready)

    def _result(self, handle: Any) -> JobOutcome:
        outcome = JobOutcome.model_validate_json(self._ray.get(handle))
        self._drain()  # the task's last events before its outcome is recorded
        record_outcome(self.queue, self.worker, outcome)
        return outcome

    def _drain(self) -> None:
        try:
            size = self._events.qsize()
            raws = self._events.get_nowait_batch(size) if size else []
        except Exception:  # the progress actor is gone: outcomes still arrive through ray.get
            log.exception("ray executor: progress queue unreadable")
            return
        for raw in raws:
            if self.progress is not None:
                self.progress(ProgressEvent.model_validate_json(raw))

    def close(self) -> None:
        """Cancel the running tasks (their jobs go back to the queue), stop the progress actor, leave Ray."""
        for handle in self._inflight.values():
            try:
                self._ray.cancel(handle, force=True)
            except Exception:  # finished meanwhile: nothing to cancel
                pass
        try:
            super().close()
        except JobQueueError:
            log.exception("ray executor: giving running jobs back failed")
        self._events.shutdown()
        if self._owns_ray:
            self._ray.shutdown()
