"""Upload intake over real zenoh sessions on loopback: byte-identical files, resume, corrupt and duplicate chunks."""

from __future__ import annotations

import hashlib
import json
import queue
import time
from pathlib import Path

import numpy as np
import pytest
from e2e_helpers import ServiceProcess, random_file

from fleet.agent.uploader import Backoff, Uploader, upload_file
from fleet.service.intake import Intake, refuse
from fleet.transport import keys
from fleet.transport.chunks import plan_upload, put_reliable, read_chunk
from fleet.transport.messages import IntakeVerdict, parse_message
from fleet.transport.session import open_unit_session

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]
CHUNK = 256 * 1024


def _assembled(home: Path, serial: str, session: str, name: str) -> Path:
    return home / "service" / "uploads" / serial / session / name


def test_upload_arrives_byte_identical_and_accepted(intake: Intake, unit_session, tmp_path: Path) -> None:
    src = random_file(tmp_path / "free.parquet", 3 * CHUNK + 1234, seed=1)
    result = upload_file(unit_session, src, serial="UR5-0001", session_id="s1", robot_model="ur5",
                         chunk_size=CHUNK, timeout_s=60)
    assert (result.verdict.accepted, result.verdict.code) == (True, "accepted")
    assert result.chunks_sent == 4 and result.chunks_resent == 0
    assert _assembled(tmp_path / "home", "UR5-0001", "s1", "free.parquet").read_bytes() == src.read_bytes()
    assert not (tmp_path / "home/service/uploads/UR5-0001/s1/.free.parquet.partial").exists()


def test_service_killed_mid_upload_resumes_byte_identical(tmp_path: Path, endpoint: str) -> None:
    home = tmp_path / "home"
    service = ServiceProcess(home, endpoint).start()
    src = random_file(tmp_path / "free.parquet", 24 * CHUNK, seed=2)
    manifest = plan_upload(src, serial="UR5-0002", session="s1", robot_model="ur5", chunk_size=CHUNK)
    partial = home / "service/uploads/UR5-0002/s1/.free.parquet.partial"
    held_at_kill: list[int] = []

    def on_event(kind: str, info: dict) -> None:
        if kind == "chunk" and info["sent"] == 8 and not held_at_kill:
            time.sleep(0.3)  # let the service write what it has received
            service.kill()
            held_at_kill.append(_chunks_on_disk(partial, manifest))
            service.restart_later(1.0)

    try:
        with open_unit_session(endpoint) as session:
            result = Uploader(session, src, manifest, query_timeout_s=1.0, backoff=Backoff(0.2, 1.0),
                              on_event=on_event).run(timeout_s=90)
    finally:
        service.stop()
    print(f"\nservice killed after {held_at_kill[0]} of {manifest.n_chunks} chunks were on disk; "
          f"chunks sent {result.chunks_sent}, resent {result.chunks_resent}, "
          f"status queries unanswered {result.unanswered}")
    assert result.verdict.accepted, result.verdict
    assert held_at_kill[0] >= 1 and result.unanswered >= 1
    assert result.chunks_resent <= manifest.n_chunks - held_at_kill[0]  # what it held was not sent again
    assert _assembled(home, "UR5-0002", "s1", "free.parquet").read_bytes() == src.read_bytes()


def test_corrupt_chunk_is_refused_and_sent_again(intake: Intake, unit_session, tmp_path: Path) -> None:
    src = random_file(tmp_path / "free.parquet", 5 * CHUNK, seed=3)
    sends: list[int] = []

    def flip_a_byte_once(session, key: str, index: int, data: bytes) -> None:
        sends.append(index)
        if index == 2 and sends.count(2) == 1:
            data = bytes([data[0] ^ 0xFF]) + data[1:]
        put_reliable(session, key, data)

    result = upload_file(unit_session, src, serial="UR5-0003", session_id="s1", robot_model="ur5",
                         chunk_size=CHUNK, timeout_s=60, send_chunk=flip_a_byte_once)
    print(f"\ncorrupt chunk 2 sent {sends.count(2)} times; intake refused {intake.counters['corrupt']}")
    assert result.verdict.accepted
    assert sends.count(2) == 2 and intake.counters["corrupt"] == 1 and result.chunks_resent == 1
    assert _assembled(tmp_path / "home", "UR5-0003", "s1", "free.parquet").read_bytes() == src.read_bytes()


def test_duplicated_and_reordered_chunks_make_one_identical_file(intake: Intake, unit_session,
                                                                 tmp_path: Path) -> None:
    src = random_file(tmp_path / "free.parquet", 8 * CHUNK - 17, seed=4)
    m = plan_upload(src, serial="UR5-0004", session="s1", robot_model="ur5", chunk_size=CHUNK)
    order = np.random.default_rng(4).permutation(np.concatenate([np.arange(8), [0, 3, 3, 7]]))
    _wait_known(unit_session, m)
    for index in order:
        put_reliable(unit_session, keys.upload_chunk(m.serial, m.session, int(index)), read_chunk(src, m, int(index)))
    _wait_until(lambda: intake.counters["chunks"] + intake.counters["duplicates"] == len(order))
    result = Uploader(unit_session, src, m).run(timeout_s=30)
    print(f"\n{len(order)} chunks put in order {order.tolist()}: {intake.counters['duplicates']} duplicates ignored")
    assert result.verdict.accepted and result.chunks_sent == 0
    assert intake.counters["duplicates"] == 4
    assert _assembled(tmp_path / "home", "UR5-0004", "s1", "free.parquet").read_bytes() == src.read_bytes()


def test_unit_disconnects_and_reconnects_then_resumes(intake: Intake, endpoint: str, tmp_path: Path) -> None:
    src = random_file(tmp_path / "free.parquet", 12 * CHUNK, seed=5)
    m = plan_upload(src, serial="UR5-0005", session="s1", robot_model="ur5", chunk_size=CHUNK)

    def drop_link_after_five(session, key: str, index: int, data: bytes) -> None:
        if index == 5:
            session.close()
            raise ConnectionError("link dropped")
        put_reliable(session, key, data)

    with pytest.raises(ConnectionError), open_unit_session(endpoint) as first:
        Uploader(first, src, m, send_chunk=drop_link_after_five).run(timeout_s=30)
    _wait_until(lambda: intake.counters["chunks"] == 5)
    with open_unit_session(endpoint) as second:
        result = Uploader(second, src, m).run(timeout_s=30)
    print(f"\nreconnected: {result.chunks_sent} of {m.n_chunks} chunks sent after the link dropped")
    assert result.verdict.accepted and result.chunks_sent == m.n_chunks - 5
    assert _assembled(tmp_path / "home", "UR5-0005", "s1", "free.parquet").read_bytes() == src.read_bytes()


def test_unknown_schema_version_is_refused_with_a_reason(intake: Intake, unit_session, tmp_path: Path) -> None:
    src = random_file(tmp_path / "free.parquet", CHUNK, seed=6)
    m = plan_upload(src, serial="UR5-0006", session="s1", robot_model="ur5", chunk_size=CHUNK)
    verdicts = _verdict_queue(unit_session, m.serial, m.session)
    future = json.loads(m.model_dump_json()) | {"schema_version": 2}
    _put_until_answered(unit_session, keys.upload_manifest(m.serial, m.session), json.dumps(future).encode(),
                        verdicts)
    verdict = verdicts.get(timeout=10)
    assert (verdict.accepted, verdict.code) == (False, "unknown_version")
    assert "schema_version 2 is not supported" in verdict.reason
    assert intake.store.get(m.serial, m.session) is None


def test_check_unit_hook_rejects_before_any_chunk(service_session, unit_session, tmp_path: Path) -> None:
    src = random_file(tmp_path / "free.parquet", 4 * CHUNK, seed=7)

    def hook(m):
        return None if m.serial.startswith("UR5-") else refuse("unknown_serial", f"{m.serial} not known")

    with Intake(service_session, tmp_path / "svc", check_unit=hook):
        result = upload_file(unit_session, src, serial="XX-9", session_id="s1", robot_model="ur5",
                             chunk_size=CHUNK, timeout_s=30)
    assert (result.verdict.accepted, result.verdict.code, result.chunks_sent) == (False, "unknown_serial", 0)


# --- helpers -------------------------------------------------------------------------------------
def _chunks_on_disk(partial: Path, m) -> int:
    data = partial.read_bytes() if partial.exists() else b""
    return sum(hashlib.sha256(data[i * m.chunk_size:(i + 1) * m.chunk_size]).hexdigest() == h
               for i, h in enumerate(m.chunk_sha256))


def _wait_until(condition, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


def _wait_known(session, m) -> None:
    def known() -> bool:
        put_reliable(session, keys.upload_manifest(m.serial, m.session), m)
        replies = [r for r in session.get(keys.upload_status(m.serial, m.session), timeout=1.0) if r.ok]
        return bool(replies) and json.loads(replies[0].ok.payload.to_bytes())["known"]
    _wait_until(known)


def _verdict_queue(session, serial: str, upload: str) -> queue.Queue:
    verdicts: queue.Queue = queue.Queue()
    # a callback subscriber stays declared in the background until its session closes
    session.declare_subscriber(keys.upload_verdict(serial, upload),
                               lambda s: verdicts.put(parse_message(IntakeVerdict, s.payload.to_bytes())))
    return verdicts


def _put_until_answered(session, key: str, payload: bytes, answers: queue.Queue) -> None:
    # the peers may still be linking when the test starts: put again until the service answers
    deadline = time.monotonic() + 20
    while answers.empty() and time.monotonic() < deadline:
        put_reliable(session, key, payload)
        time.sleep(0.2)
