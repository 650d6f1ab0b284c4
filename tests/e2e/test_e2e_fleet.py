"""The fleet end to end over real zenoh sessions on loopback: station → service → registry → unit, and its faults."""

from __future__ import annotations

import json
import time

import pytest
from e2e_helpers import FLEET_SEED, ServiceProcess, write_service_config

from fleet.agent.app import TwinUnit, UnitAgent
from fleet.agent.uploader import upload_file
from fleet.service.jobs import JobQueue
from fleet.station.follow import follow_job, query_job
from fleet.station.run import StationRun, run_station
from fleet.transport.session import open_unit_session

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(400)]


def test_an_upload_becomes_a_signed_model_the_unit_installs_acks_and_runs(tiny_fleet, fleet_home, endpoint):
    from registry.api import Registry

    service = ServiceProcess(fleet_home, endpoint, "--config", str(write_service_config(tiny_fleet, fleet_home)))
    service.start()
    try:
        run = StationRun(unit=TwinUnit("UR5-E2E-1", fleet_seed=FLEET_SEED), home=fleet_home, minutes=1.5,
                         verify_minutes=0.3, probe_minutes=0.3, endpoint=endpoint, job_timeout_s=300)
        verdict = run_station(run)
    finally:
        service.stop()
    print(f"\nverdict {verdict.outcome}: {verdict.reasons}; timings {verdict.timings_s}")
    assert verdict.outcome in ("accepted", "rejected") and verdict.model is not None, verdict.reasons
    assert (verdict.model.name, verdict.model.version, verdict.model.parent) == ("unit/UR5-E2E-1", 1, "mnn-ur5:1")
    assert verdict.install is not None and verdict.install.version == 1
    assert verdict.install.sha256 == verdict.model.sha256
    assert verdict.verification is not None and verdict.verification.free_motion_s > 0
    assert verdict.verification.probe_impacts >= 1
    with Registry.open_home(fleet_home, create=False) as reg:
        model = reg.resolve("unit/UR5-E2E-1@candidate")
        assert model.signature is not None and (model.parent.name, model.parent.version) == ("mnn-ur5", 1)
        assert any(d.sha256 == verdict.upload_sha256 for d in model.datasets)
    installed = json.loads((fleet_home / "units/UR5-E2E-1/agent/current.json").read_text())
    assert installed["current"] == 1
    assert json.loads((fleet_home / "units/UR5-E2E-1/verdict.json").read_text())["job_id"] == verdict.job_id


def test_service_killed_mid_job_reruns_the_job_to_completion_once(tiny_fleet, fleet_home, endpoint, tmp_path):
    config = write_service_config(tiny_fleet, fleet_home)
    service = ServiceProcess(fleet_home, endpoint, "--config", str(config)).start()
    unit = TwinUnit("UR5-E2E-2", fleet_seed=FLEET_SEED)
    upload = unit.record("free_motion", 1.5, tmp_path / "free.parquet")
    try:
        with open_unit_session(endpoint) as session:
            result = upload_file(session, upload, serial=unit.serial, session_id="s1", robot_model="ur5",
                                 timeout_s=120)
            job_id = result.verdict.job_id
            assert result.verdict.accepted and job_id, result.verdict
            _wait_for_state(session, job_id, "running")
            service.kill()
            service.start()
            final = follow_job(session, job_id, timeout_s=300)
    finally:
        service.stop()
    queue = JobQueue(fleet_home / "service" / "service.sqlite")
    states = [e.to_state for e in queue.events(job_id)]
    job = queue.get(job_id)
    queue.close()
    print(f"\njob {job_id}: {' -> '.join(states)}; attempts {job.attempts}")
    assert final.state in ("published", "rejected")
    assert states.count("running") == 2 and states[-1] == final.state and job.attempts == 2
    assert sum(s in ("published", "rejected") for s in states) == 1


def test_tampered_or_unsigned_offers_are_refused_and_the_previous_model_stays(tiny_fleet, fleet_home, endpoint,
                                                                              service_session):
    from fleet.service.offers import OfferDesk
    from registry.api import Registry

    serial = "UR5-E2E-3"
    with Registry.open_home(fleet_home) as reg:
        artifact = tiny_fleet.baseline_onnx.read_bytes()
        good = reg.publish(artifact, name=f"unit/{serial}", kind="unit", serial=serial, actor="test")
    desk = OfferDesk(service_session)
    with open_unit_session(endpoint) as session:
        agent = UnitAgent(session, serial, fleet_home / "agent", fleet_home / "registry" / "keys" / "trusted")
        _offer_until_acked(desk, agent, serial, artifact, good.model_dump_json())
        assert agent.listener.acks[-1].installed and agent.installer.current().version == 1
        n_good = len(agent.listener.acks)
        data = json.loads(good.model_dump_json())
        tampered = bytearray(artifact)
        tampered[-10] ^= 0xFF
        unsigned = json.dumps({**data, "signature": None, "version": 2})
        forged = json.dumps({**data, "version": 2})  # signed for version 1, claims version 2
        for payload, manifest in ((bytes(tampered), good.model_dump_json()), (artifact, unsigned),
                                  (artifact, forged)):
            before = len(agent.listener.acks)
            desk.offer(serial, payload, manifest)
            _until(lambda before=before: len(agent.listener.acks) > before)
        # the first offer may have been put again before its ack came back: only refusals count here
        refusals = [a.reason.split(":")[0] for a in agent.listener.acks[n_good:] if not a.installed]
        agent.close()
    desk.close()
    print(f"\nrefused offers: {refusals}")
    assert refusals == ["checksum", "unsigned", "signature"]
    assert all(a.version == 1 for a in agent.listener.acks if a.installed)
    assert agent.installer.current().version == 1


def _wait_for_state(session, job_id: str, state: str, timeout_s: float = 120) -> None:
    deadline = time.monotonic() + timeout_s
    while (job := query_job(session, job_id)) is None or job.state != state:
        assert time.monotonic() < deadline, f"job {job_id} never reached {state}"
        time.sleep(0.1)


def _offer_until_acked(desk, agent, serial: str, artifact: bytes, manifest_json: str) -> None:
    # the unit's link may still be forming: offer again only when no ack came back within 5 s
    for _ in range(6):
        desk.offer(serial, artifact, manifest_json)
        deadline = time.monotonic() + 5
        while not agent.listener.acks and time.monotonic() < deadline:
            time.sleep(0.1)
        if agent.listener.acks:
            return
    raise AssertionError("the unit never acknowledged the first offer")


def _until(condition, timeout_s: float = 30) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.2)


def test_fleet_agent_run_replays_a_recording_uploads_installs_and_detects(tiny_fleet, fleet_home, endpoint,
                                                                           tmp_path):
    import os
    import subprocess
    import sys

    from e2e_helpers import REPO

    recording = TwinUnit("UR5-E2E-4", fleet_seed=FLEET_SEED).record("free_motion", 1.5, tmp_path / "log.parquet")
    service = ServiceProcess(fleet_home, endpoint, "--config", str(write_service_config(tiny_fleet, fleet_home)))
    service.start()
    try:
        done = subprocess.run([sys.executable, "-m", "fleet.cli", "agent", "run", "--serial", "UR5-E2E-4",
                               "--state", str(tmp_path / "agent"), "--replay", str(recording),
                               "--home", str(fleet_home), "--endpoint", endpoint, "--job-timeout", "300"],
                              cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO), "COLUMNS": "200"},
                              capture_output=True, text=True, timeout=360)
    finally:
        service.stop()
    print(done.stdout[-1500:])
    assert done.returncode == 0, done.stdout + done.stderr
    assert "upload: accepted" in done.stdout and "install: installed (version 1)" in done.stdout
    assert "runtime detector over log.parquet:" in done.stdout
    assert json.loads((tmp_path / "agent" / "current.json").read_text())["current"] == 1
