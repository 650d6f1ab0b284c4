"""The worker pool: jobs run in child processes; a service killed mid-job re-runs that job once, to the end."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from fleet.service.config import JobParameters, ServiceConfig, load_service_config
from fleet.service.jobs import JobQueue
from fleet.service.pool import WorkerPool

REPO = Path(__file__).resolve().parents[2]
PARAMS = JobParameters(holdout_minutes=0.5, select_minutes=0.3, max_epochs=1, threads=1, batch_size=512,
                       collision_ratio=0.025)

_SERVE = """
import sys, time
from fleet.service.config import ServiceConfig
from fleet.service.pool import WorkerPool
pool = WorkerPool(ServiceConfig.model_validate_json(open(sys.argv[1]).read()))
print("recovered", pool.recover(), flush=True)
for outcome in pool.run_until_idle(timeout_s=float(sys.argv[2])):
    print("outcome", outcome.job_id, outcome.state, flush=True)
pool.close()
"""


def config(tiny_fleet, home: Path, gates: Path, workers: int = 1) -> ServiceConfig:
    return ServiceConfig(home=home, baseline_ref="mnn-ur5@production", baseline_dir=tiny_fleet.baseline_dir,
                         source_collisions=tiny_fleet.source_collisions, gates=gates, workers=workers, job=PARAMS,
                         lease_s=30.0)


def submit(cfg: ServiceConfig, upload: Path, serial: str = "UR5-T1") -> str:
    queue = JobQueue(cfg.db_path())
    job_id = queue.submit(serial, upload, hashlib.sha256(upload.read_bytes()).hexdigest())
    queue.close()
    return job_id


def children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
            except (OSError, IndexError, ValueError):
                continue
    return found


def serve(cfg_path: Path, timeout_s: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _SERVE, str(cfg_path), str(timeout_s)], stdout=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(REPO)})


def test_jobs_run_in_the_pool_and_progress_reaches_the_service(tiny_fleet, tmp_path: Path):
    cfg = config(tiny_fleet, tmp_path / "home", tiny_fleet.strict_gates)
    job_id = submit(cfg, tiny_fleet.upload)
    events = []
    pool = WorkerPool(cfg, progress=events.append)
    try:
        outcomes = pool.run_until_idle(timeout_s=240)
    finally:
        pool.close()
    assert [(o.job_id, o.state) for o in outcomes] == [(job_id, "rejected")]
    assert [e.step for e in events] == ["finetune", "gates", "done"] and {e.job_id for e in events} == {job_id}


def test_a_service_killed_mid_job_re_runs_the_job_once_to_completion(tiny_fleet, tmp_path: Path):
    cfg = config(tiny_fleet, tmp_path / "home", tiny_fleet.strict_gates)
    cfg_path = tmp_path / "service.json"
    cfg_path.write_text(cfg.model_dump_json())
    job_id = submit(cfg, tiny_fleet.upload)
    queue = JobQueue(cfg.db_path())
    first = serve(cfg_path, 240)
    deadline = time.monotonic() + 120
    while queue.get(job_id).state != "running" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert queue.get(job_id).state == "running"
    time.sleep(1.0)
    kids = children_of(first.pid)
    assert kids, "the job should be running in a child process"
    first.send_signal(signal.SIGKILL)
    first.wait(timeout=30)
    first.stdout.close()
    deadline = time.monotonic() + 20
    while any(Path(f"/proc/{k}").exists() and "Z" not in Path(f"/proc/{k}/stat").read_text().split()[2]
              for k in kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [k for k in kids if Path(f"/proc/{k}").exists()
                and "Z" not in Path(f"/proc/{k}/stat").read_text().split()[2]], "children outlived the service"
    assert queue.get(job_id).state == "running"  # what the killed service left behind
    second = serve(cfg_path, 240)
    out, _ = second.communicate(timeout=300)
    assert f"recovered ['{job_id}']" in out and f"outcome {job_id} rejected" in out
    states = [e.to_state for e in queue.events(job_id)]
    assert states == ["queued", "running", "queued", "running", "gated", "rejected"]
    assert queue.get(job_id).attempts == 2
    print(f"service killed mid-job: {states.count('running')} runs, 1 completion ({states[-1]})")


def test_the_example_service_config_loads(tmp_path: Path):
    cfg = load_service_config(REPO / "deploy" / "service.toml")
    assert cfg.baseline_ref == "mnn-ur5@production" and cfg.workers == 1
    assert cfg.gates == (REPO / "deploy" / "gates_demo.toml").resolve()
    assert cfg.source_collisions[0].is_absolute() and cfg.job.holdout_minutes == 15.0
    bad = tmp_path / "bad.toml"
    bad.write_text('schema_version = 2\nbaseline_ref = "x"\nbaseline_dir = "b"\nsource_collisions = ["s"]\n')
    import pytest

    from fleet.service.config import ServiceConfigError

    with pytest.raises(ServiceConfigError, match="unknown service config schema version 2"):
        load_service_config(bad)


def test_the_service_validates_uploads_with_the_gates_minimum(tiny_fleet, tmp_path: Path):
    cfg = config(tiny_fleet, tmp_path / "home", tiny_fleet.lenient_gates).model_copy(
        update={"known_serials": ["UR5-T1"], "job": PARAMS.model_copy(update={"min_train_minutes": 1.0})})
    assert cfg.min_upload_s() == 60 * (0.5 + 1.0)  # holdout 0.5 min (gates need 0.4) + 1 min to train on
    assert cfg.validate_upload(tiny_fleet.upload) == []
    longer = cfg.model_copy(update={"job": PARAMS.model_copy(update={"min_train_minutes": 5.0})})
    assert [r.code for r in longer.validate_upload(tiny_fleet.upload)] == ["too_short"]
    other = cfg.model_copy(update={"known_serials": ["UR5-T9"]})
    assert [r.code for r in other.validate_upload(tiny_fleet.upload)] == ["unknown_serial"]


def test_closing_the_pool_stops_its_running_job_and_gives_it_back_to_the_queue(tiny_fleet, tmp_path: Path):
    cfg = config(tiny_fleet, tmp_path / "home", tiny_fleet.strict_gates)
    job_id = submit(cfg, tiny_fleet.upload)
    pool = WorkerPool(cfg)
    pool.poll()
    assert pool.busy == 1 and pool.queue.get(job_id).state == "running"
    pool.close()
    queue = JobQueue(cfg.db_path())
    job = queue.get(job_id)
    assert job.state == "queued" and job.info["released"] == "the service stopped"
    assert queue.claim("next").job_id == job_id
