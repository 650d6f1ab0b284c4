"""The service's job queue: durable, one claim per job across processes, restart-safe, idempotent."""

from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fleet.service.jobs import JobQueue, JobQueueError, job_id_for

REPO = Path(__file__).resolve().parents[2]


def sha(i: int) -> str:
    return hashlib.sha256(str(i).encode()).hexdigest()


@pytest.fixture
def queue(tmp_path: Path) -> JobQueue:
    q = JobQueue(tmp_path / "service" / "service.sqlite")
    yield q
    q.close()


def test_submit_is_idempotent_per_upload_hash(queue: JobQueue):
    a = queue.submit("SN-1", "/u/a.parquet", sha(1), params={"tool_kg": 2.0})
    again = queue.submit("SN-1", "/u/other-name.parquet", sha(1))
    b = queue.submit("SN-1", "/u/b.parquet", sha(2))
    assert a == again == job_id_for("SN-1", sha(1)) and b != a
    assert [j.job_id for j in queue.list()] == [a, b]
    job = queue.get(a)
    assert (job.state, job.attempts, job.params, str(job.upload_path)) == ("queued", 0, {"tool_kg": 2.0},
                                                                           "/u/a.parquet")


def test_a_job_walks_the_state_machine_and_every_step_is_recorded(queue: JobQueue):
    job_id = queue.submit("SN-1", "/u/a.parquet", sha(1))
    job = queue.claim("w1")
    assert job is not None and (job.job_id, job.state, job.worker, job.attempts) == (job_id, "running", "w1", 1)
    assert queue.claim("w2") is None
    queue.transition(job_id, "gated", worker="w1", accepted=True)
    done = queue.transition(job_id, "published", worker="w1", model="unit/SN-1:1")
    assert done.state == "published" and done.info == {"accepted": True, "model": "unit/SN-1:1"}
    assert done.lease_until is None
    events = queue.events(job_id)
    assert [(e.from_state, e.to_state) for e in events] == [(None, "queued"), ("queued", "running"),
                                                             ("running", "gated"), ("gated", "published")]
    assert all(a.at <= b.at for a, b in zip(events, events[1:], strict=False))


@pytest.mark.parametrize("path,bad", [((), "published"), (("running",), "published"), (("running",), "rejected"),
                                      (("running", "gated", "rejected"), "published"),
                                      (("running", "failed"), "running")])
def test_forbidden_moves_are_refused(queue: JobQueue, path, bad):
    job_id = queue.submit("SN-1", "/u/a.parquet", sha(1))
    for state in path:
        queue.claim("w") if state == "running" else queue.transition(job_id, state)
    with pytest.raises(JobQueueError, match="cannot go from"):
        queue.transition(job_id, bad)


def test_a_worker_that_lost_its_lease_cannot_move_the_job(tmp_path: Path):
    queue = JobQueue(tmp_path / "s.sqlite", lease_s=0.05)
    job_id = queue.submit("SN-1", "/u/a.parquet", sha(1))
    queue.claim("old")
    time.sleep(0.1)
    assert queue.recover() == [job_id]
    assert queue.claim("new").attempts == 2
    with pytest.raises(JobQueueError, match="lost it to new"):
        queue.transition(job_id, "gated", worker="old")
    with pytest.raises(JobQueueError, match="no longer holds"):
        queue.heartbeat(job_id, "old")
    queue.heartbeat(job_id, "new")
    assert queue.transition(job_id, "gated", worker="new").state == "gated"


def test_recover_leaves_live_workers_alone_and_fails_a_job_that_keeps_killing_workers(tmp_path: Path):
    queue = JobQueue(tmp_path / "s.sqlite", lease_s=30.0)
    job_id = queue.submit("SN-1", "/u/a.parquet", sha(1))
    queue.claim()  # this process: alive, lease valid
    assert queue.recover() == []
    for attempt in range(2, 4):
        assert queue.recover(now=time.time() + 60) == [job_id]
        assert queue.claim().attempts == attempt
    assert queue.recover(now=time.time() + 60, max_attempts=3) == []
    failed = queue.get(job_id)
    assert failed.state == "failed" and "died 3 times" in failed.info["error"]


_CLAIM_AND_DIE = """
import os, sys
from fleet.service.jobs import JobQueue
job = JobQueue(sys.argv[1], lease_s=3600).claim()
print(job.job_id, flush=True)
os.kill(os.getpid(), 9)
"""


def test_a_killed_worker_is_noticed_by_its_pid_and_its_job_runs_again_once(tmp_path: Path):
    db = tmp_path / "s.sqlite"
    queue = JobQueue(db)
    job_id = queue.submit("SN-1", "/u/a.parquet", sha(1))
    proc = subprocess.run([sys.executable, "-c", _CLAIM_AND_DIE, str(db)], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    assert proc.returncode == -signal.SIGKILL and proc.stdout.split() == [job_id]
    assert queue.get(job_id).state == "running"  # its lease (1 h) has not expired: only the pid tells
    restarted = JobQueue(db)  # a restarted service opens the same database
    assert restarted.recover() == [job_id]
    assert restarted.recover() == []
    again = restarted.claim("w2")
    assert again.job_id == job_id and again.attempts == 2
    restarted.transition(job_id, "gated", worker="w2")
    restarted.transition(job_id, "published", worker="w2")
    assert restarted.claim("w3") is None
    states = [e.to_state for e in restarted.events(job_id)]
    assert states == ["queued", "running", "queued", "running", "gated", "published"]
    print(f"killed worker: job {job_id} re-ran {states.count('running') - 1} time(s) to {states[-1]}")


def _claim_all(db: str, name: str, start, out: mp.Queue) -> None:
    queue = JobQueue(db)
    queue.list()  # connected before the start line
    start.wait(timeout=60)
    got = []
    while (job := queue.claim(name)) is not None:
        got.append(job.job_id)
        time.sleep(0.002)  # a worker starts its job between claims
    out.put(got)


def test_two_processes_claiming_at_once_never_take_the_same_job(tmp_path: Path):
    db = tmp_path / "s.sqlite"
    queue = JobQueue(db)
    ids = {queue.submit(f"SN-{i}", f"/u/{i}.parquet", sha(i)) for i in range(40)}
    ctx = mp.get_context("spawn")
    out, start = ctx.Queue(), ctx.Barrier(2)
    procs = [ctx.Process(target=_claim_all, args=(str(db), f"w{k}", start, out)) for k in range(2)]
    for p in procs:
        p.start()
    results = [out.get(timeout=60) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    a, b = map(set, results)
    assert not a & b and a | b == ids and sum(map(len, results)) == 40
    assert a and b, "both claimers should have taken jobs while racing"
    assert {j.attempts for j in queue.list()} == {1}
    print(f"two claimers: {len(a)} + {len(b)} jobs, none twice")


def test_uploads_are_recorded_with_their_code(queue: JobQueue):
    queue.record_upload("SN-1", "s1", accepted=False, code="gap", reason="1 gap(s) in time", upload_sha256=sha(5))
    queue.record_upload("SN-1", "s2", accepted=True, code="ok", reason="valid", upload_sha256=sha(6), job_id="j")
    queue.record_upload("SN-2", "s1", accepted=False, code="checksum", reason="chunk 3")
    assert [(u.session, u.accepted, u.code) for u in queue.uploads("SN-1")] == [("s1", False, "gap"),
                                                                                ("s2", True, "ok")]
    assert len(queue.uploads()) == 3


def test_a_database_from_a_newer_build_is_refused(tmp_path: Path):
    db = tmp_path / "s.sqlite"
    conn = sqlite3.connect(db)
    conn.execute("PRAGMA user_version=99")
    conn.close()
    with pytest.raises(JobQueueError, match="newer than this build"):
        JobQueue(db).list()


def _finish(queue: JobQueue, job_id: str, worker: str) -> None:
    queue.transition(job_id, "gated", worker=worker, accepted=False)
    queue.transition(job_id, "rejected", worker=worker)


def test_a_unit_runs_one_job_at_a_time_and_units_take_turns(queue: JobQueue):
    # unit A uploads three sessions at once, then B and C one each: A must not hold the pool
    a = [queue.submit("SN-A", f"/u/a{i}.parquet", sha(10 + i)) for i in range(3)]
    b = queue.submit("SN-B", "/u/b.parquet", sha(20))
    c = queue.submit("SN-C", "/u/c.parquet", sha(30))
    first, second = queue.claim("w1"), queue.claim("w2")
    assert (first.job_id, second.job_id) == (a[0], b)  # A's second job waits for its first
    assert [(p.job_id, p.position, p.unit_busy) for p in queue.waiting()] == [(c, 1, False), (a[1], 2, True),
                                                                             (a[2], 3, True)]
    _finish(queue, a[0], "w1")
    order = [queue.claim("w1").job_id]
    _finish(queue, b, "w2")
    _finish(queue, order[0], "w1")
    while (job := queue.claim("w1")) is not None:
        order.append(job.job_id)
        _finish(queue, job.job_id, "w1")
    assert order == [c, a[1], a[2]]  # C (never served) before A's second; then A alone
    assert queue.waiting() == [] and queue.running_count() == 0


def test_the_unit_served_longest_ago_goes_first(queue: JobQueue):
    a1 = queue.submit("SN-A", "/u/a1.parquet", sha(1))
    b1 = queue.submit("SN-B", "/u/b1.parquet", sha(2))
    served = []
    for _ in range(2):
        job = queue.claim("w")
        served.append(job.job_id)
        _finish(queue, job.job_id, "w")
    a2 = queue.submit("SN-A", "/u/a2.parquet", sha(3))
    b2 = queue.submit("SN-B", "/u/b2.parquet", sha(4))
    places = queue.waiting()
    assert served == [a1, b1]
    assert [(p.job_id, p.position, p.waiting) for p in places] == [(a2, 1, 2), (b2, 2, 2)]  # A was served first
    assert queue.claim("w").job_id == a2
