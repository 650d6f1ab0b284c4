"""The Ray executor against a local Ray instance: the same job gives the same verdict and model as the local pool.

A local Ray instance starts in about 10-20 s on a shared 2-core machine, so the equivalence test runs by
default; the crash test, which runs the job twice, is marked slow. Both skip when Ray is not installed
(pip install 'cobot-fleet[plant]').
"""

from __future__ import annotations

import hashlib
import os
import signal
import time
from pathlib import Path

import pytest

from fleet.service.config import JobParameters, ServiceConfig
from fleet.service.jobs import JobQueue
from fleet.service.pool import WorkerPool, make_executor

ray = pytest.importorskip("ray", reason="the Ray executor needs Ray: pip install 'cobot-fleet[plant]'")
pytestmark = [pytest.mark.timeout(600)]
PARAMS = JobParameters(holdout_minutes=0.5, select_minutes=0.3, max_epochs=1, threads=1, batch_size=512,
                       collision_ratio=0.025)


def config(tiny_fleet, home: Path, executor: str) -> ServiceConfig:
    return ServiceConfig(home=home, baseline_ref="mnn-ur5@production", baseline_dir=tiny_fleet.baseline_dir,
                         source_collisions=tiny_fleet.source_collisions, gates=tiny_fleet.lenient_gates,
                         workers=1, job=PARAMS, lease_s=30.0, executor=executor)


def submit(cfg: ServiceConfig, upload: Path) -> str:
    queue = JobQueue(cfg.db_path())
    job_id = queue.submit("UR5-T1", upload, hashlib.sha256(upload.read_bytes()).hexdigest())
    queue.close()
    return job_id


def run_all(executor, timeout_s: float = 400) -> list:
    try:
        return executor.run_until_idle(timeout_s=timeout_s)
    finally:
        executor.close()


@pytest.fixture
def second_home(tiny_fleet, fleet_home: Path, tmp_path: Path) -> Path:
    """A second FLEET_HOME with the same registry (signing key and baseline) as `fleet_home`."""
    import shutil

    other = tmp_path / "home-ray"
    shutil.copytree(fleet_home, other)
    return other


def test_a_ray_job_gives_the_local_pools_verdict_and_model(tiny_fleet, fleet_home: Path, second_home: Path):
    local_cfg, ray_cfg = config(tiny_fleet, fleet_home, "local"), config(tiny_fleet, second_home, "ray")
    local_id, ray_id = submit(local_cfg, tiny_fleet.upload), submit(ray_cfg, tiny_fleet.upload)
    local = run_all(WorkerPool(local_cfg))
    started = time.monotonic()
    events: list = []
    executor = make_executor(ray_cfg, progress=events.append)
    assert type(executor).__name__ == "RayPool"
    remote = run_all(executor)
    seconds = time.monotonic() - started
    shas = [o.model.sha256 if o.model else None for o in (local[0], remote[0])]
    print(f"\nlocal: {local[0].state} {shas[0]}; ray: {remote[0].state} {shas[1]} ({seconds:.0f} s with start-up)")
    assert [(o.job_id, o.state, o.accepted) for o in remote] == [(ray_id, "published", True)]
    assert [(o.job_id, o.state, o.accepted) for o in local] == [(local_id, "published", True)]
    assert remote[0].model.sha256 == local[0].model.sha256  # bit for bit the same ONNX model
    assert (remote[0].collision_ratio, remote[0].threshold) == (local[0].collision_ratio, local[0].threshold)
    assert [e.step for e in events] == ["finetune", "gates", "done"]
    queue = JobQueue(ray_cfg.db_path())
    assert [e.to_state for e in queue.events(ray_id)] == ["queued", "running", "gated", "published"]
    assert queue.get(ray_id).info["model"]["sha256"] == local[0].model.sha256


def _ray_task_pids() -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        try:
            if entry.name.isdigit() and b"run_in_ray" in (entry / "cmdline").read_bytes():
                pids.append(int(entry.name))
        except OSError:
            continue
    return pids


@pytest.mark.slow
def test_a_ray_worker_killed_mid_job_re_runs_the_job_once_to_completion(tiny_fleet, fleet_home: Path):
    cfg = config(tiny_fleet, fleet_home, "ray")
    job_id = submit(cfg, tiny_fleet.upload)
    executor = make_executor(cfg)
    try:
        executor.poll()
        deadline = time.monotonic() + 120
        while not (pids := _ray_task_pids()) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert pids, "the job should be running in a Ray worker"
        os.kill(pids[0], signal.SIGKILL)
        outcomes = executor.run_until_idle(timeout_s=400)
    finally:
        executor.close()
    queue = JobQueue(cfg.db_path())
    states = [e.to_state for e in queue.events(job_id)]
    released = queue.get(job_id).info["released"]
    print(f"\nray worker killed mid-job: {states}; released because {released}")
    assert [(o.job_id, o.state) for o in outcomes] == [(job_id, "published")]
    assert states == ["queued", "running", "queued", "running", "gated", "published"]
    assert queue.get(job_id).attempts == 2 and "Worker" in released
