"""Many units at once over real zenoh sessions on 127.0.0.1: 20 uploads in parallel, a router restart mid-upload,
and queued jobs that tell their units where they wait."""

from __future__ import annotations

import hashlib
import queue
import threading
import time
from pathlib import Path

import pytest
from e2e_helpers import RouterProcess, ServiceProcess, free_endpoint, random_file

from fleet.agent.uploader import Backoff, Uploader, UploadResult
from fleet.service.intake import Intake
from fleet.transport import keys
from fleet.transport.chunks import plan_upload
from fleet.transport.messages import JobProgress, parse_message
from fleet.transport.session import open_session, open_unit_session

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]
CHUNK = 128 * 1024


def _upload_all(sessions: list, files: list[Path], tag: str, *, on_event=None, timeout_s: float = 120,
                **options) -> list[UploadResult]:
    """Upload `files` at once, one thread per unit (`UR5-{i:04d}`), each on its own session."""
    manifests = [plan_upload(f, serial=f"UR5-{i:04d}", session=tag, robot_model="ur5", chunk_size=CHUNK)
                 for i, f in enumerate(files)]
    results: list = [None] * len(files)
    errors: list[BaseException] = []

    def one(i: int) -> None:
        try:
            events = (lambda kind, info: on_event(i, kind, info)) if on_event else None
            results[i] = Uploader(sessions[i], files[i], manifests[i], on_event=events, **options).run(timeout_s)
        except BaseException as exc:  # reported below, with the unit
            errors.append(exc)

    threads = [threading.Thread(target=one, args=(i,), name=f"unit-{i}") for i in range(len(files))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout_s + 30)
    assert not errors, errors
    return results


def _assembled(root: Path, serial: str, session: str, name: str) -> Path:
    return root / "uploads" / serial / session / name


def test_twenty_units_upload_at_once_and_every_file_arrives_byte_identical(tmp_path: Path, endpoint: str) -> None:
    home = tmp_path / "home"
    service = ServiceProcess(home, endpoint).start()
    files = [random_file(tmp_path / f"unit{i}.parquet", 6 * CHUNK + 97 * i, seed=100 + i) for i in range(20)]
    sessions = [open_unit_session(endpoint) for _ in files]
    places: dict[int, list[int]] = {}

    def note_waiting(unit: int, kind: str, info: dict) -> None:
        if kind == "waiting":
            places.setdefault(unit, []).append(info["position"])

    try:
        started = time.monotonic()
        results = _upload_all(sessions, files, "eol", on_event=note_waiting)
        seconds = time.monotonic() - started
    finally:
        for session in sessions:
            session.close()
        service.stop()
    total = sum(f.stat().st_size for f in files)
    print(f"\n20 units at once: {total / 1e6:.1f} MB in {seconds:.1f} s, "
          f"{sum(r.chunks_resent for r in results)} chunks resent; {len(places)} units waited their turn "
          f"(places seen up to {max((max(p) for p in places.values()), default=0)})")
    assert [(r.verdict.accepted, r.verdict.code) for r in results] == [(True, "accepted")] * 20
    # at most 4 send at once (the intake's default): the others were told their place, and moved up
    assert len(places) >= 20 - 4 and all(p == sorted(p, reverse=True) for p in places.values())
    for i, src in enumerate(files):
        assert _assembled(home / "service", f"UR5-{i:04d}", "eol", src.name).read_bytes() == src.read_bytes()
    assert not list((home / "service" / "uploads").rglob("*.partial"))  # nothing half-written left


def test_router_restart_while_units_upload_the_uploads_finish_byte_identical(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    router = RouterProcess(endpoint).start()
    files = [random_file(tmp_path / f"unit{i}.parquet", 16 * CHUNK + 11 * i, seed=200 + i) for i in range(4)]
    restarted = threading.Event()

    def kill_router_once(unit: int, kind: str, info: dict) -> None:
        if unit == 0 and kind == "chunk" and info["sent"] == 5 and not restarted.is_set():
            restarted.set()
            router.kill()
            time.sleep(1.0)  # the units go on putting and asking into the void meanwhile
            router.start()

    service = open_session("client", connect=[endpoint])
    units = [open_session("client", connect=[endpoint]) for _ in files]
    try:
        with Intake(service, tmp_path / "service") as intake:
            results = _upload_all(units, files, "eol", on_event=kill_router_once, query_timeout_s=1.0,
                                  resend_after_s=1.0, backoff=Backoff(0.2, 1.0))
            counters = dict(intake.counters)
    finally:
        for session in [*units, service]:
            session.close()
        router.kill()
    print(f"\nrouter restarted mid-upload: chunks sent {[r.chunks_sent for r in results]}, resent "
          f"{[r.chunks_resent for r in results]}, status unanswered {[r.unanswered for r in results]}; "
          f"intake {counters}")
    assert restarted.is_set()
    assert [(r.verdict.accepted, r.verdict.code) for r in results] == [(True, "accepted")] * len(files)
    assert sum(r.unanswered for r in results) >= 1  # the units did see the router gone
    for i, src in enumerate(files):
        assert _assembled(tmp_path / "service", f"UR5-{i:04d}", "eol", src.name).read_bytes() == src.read_bytes()


def test_queued_jobs_tell_their_units_where_they_wait(tmp_path: Path, endpoint: str) -> None:
    from fleet.service.app import FleetService
    from fleet.service.config import ServiceConfig
    from fleet.service.jobs import JobQueue
    from fleet.station.follow import query_job
    from fleet.transport.session import open_service_session

    home = tmp_path / "home"
    config = ServiceConfig(home=home, baseline_ref="mnn-ur5@production", baseline_dir=tmp_path / "baseline",
                           source_collisions=[tmp_path / "src.parquet"], workers=1)
    jobs = JobQueue(config.db_path())
    ids = [jobs.submit(serial, f"/u/{serial}-{n}.parquet", hashlib.sha256(bytes([i])).hexdigest())
           for i, (serial, n) in enumerate([("UR5-A", 1), ("UR5-A", 2), ("UR5-B", 1)])]
    jobs.claim("elsewhere")  # a worker of another service runs A's first job
    seen: queue.Queue[JobProgress] = queue.Queue()
    with open_service_session(endpoint) as service_session, open_unit_session(endpoint) as unit:
        unit.declare_subscriber(f"{keys.PREFIX}/jobs/*/progress",
                                lambda s: seen.put(parse_message(JobProgress, s.payload.to_bytes())))
        service = FleetService(service_session, config, home)
        try:
            _until(lambda: unit.info.routers_zid() or unit.info.peers_zid())
            time.sleep(0.3)  # the subscriber reaches the service
            service._tell_waiting()
            first = [seen.get(timeout=10) for _ in range(2)]
            service._tell_waiting()  # nothing changed: nothing said again
            polled = query_job(unit, ids[1])
        finally:
            service.close()
    jobs.close()
    assert seen.empty()
    assert {(e.job_id, e.state, e.step, e.message) for e in first} == {
        (ids[2], "queued", "waiting", "waiting for a worker: 1 of 2 in the queue (1 of 1 workers busy)"),
        (ids[1], "queued", "waiting", "waiting for a worker: 2 of 2 in the queue (its unit's previous job runs "
                                      "first)")}
    assert polled is not None and (polled.state, polled.step) == ("queued", "waiting")
    assert polled.message.startswith("waiting for a worker: 2 of 2")


def _until(condition, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.05)
