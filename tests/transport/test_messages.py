"""Messages and keys of the fleet's Zenoh transport: versioned, strict, refused with a reason."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleet.transport import keys
from fleet.transport.chunks import plan_upload, read_chunk
from fleet.transport.messages import (
    MAX_CHUNK_BYTES,
    ChunkStatus,
    IntakeVerdict,
    JobProgress,
    MessageError,
    ModelAck,
    UploadManifest,
    parse_message,
)
from fleet.transport.session import build_config, config_path


def manifest(tmp_path: Path, size: int = 10_000, chunk: int = 4096) -> tuple[Path, UploadManifest]:
    path = tmp_path / "free.parquet"
    path.write_bytes(bytes(range(256)) * (size // 256) + b"x" * (size % 256))
    return path, plan_upload(path, serial="UR5-0001", session="s1", robot_model="ur5", chunk_size=chunk)


def test_a_manifest_describes_every_chunk_and_round_trips(tmp_path: Path) -> None:
    path, m = manifest(tmp_path)
    assert (m.size, m.n_chunks, len(m.chunk_sha256)) == (10_000, 3, 3)
    assert b"".join(read_chunk(path, m, i) for i in range(3)) == path.read_bytes()
    assert parse_message(UploadManifest, m.to_bytes()) == m


@pytest.mark.parametrize("cls", [UploadManifest, ChunkStatus, IntakeVerdict, JobProgress, ModelAck])
def test_an_unknown_schema_version_is_refused_with_a_reason(cls) -> None:
    with pytest.raises(MessageError) as err:
        parse_message(cls, json.dumps({"schema_version": 2}).encode())
    assert err.value.code == "unknown_version"
    assert f"{cls.__name__}: schema_version 2 is not supported" in err.value.reason


def test_bad_json_and_bad_fields_have_their_own_codes(tmp_path: Path) -> None:
    _, m = manifest(tmp_path)
    assert _code(b"{not json") == "bad_json"
    assert _code(b"[1, 2]") == "bad_message"
    wrong = json.loads(m.to_bytes()) | {"n_chunks": 4}
    with pytest.raises(MessageError, match="n_chunks 4 != ceil"):
        parse_message(UploadManifest, json.dumps(wrong).encode())
    extra = json.loads(m.to_bytes()) | {"surprise": 1}
    assert _code(json.dumps(extra).encode()) == "bad_message"


def test_chunks_are_at_most_4_mib_and_names_stay_plain(tmp_path: Path) -> None:
    path, _ = manifest(tmp_path)
    with pytest.raises(ValueError, match="chunk_size"):
        plan_upload(path, serial="UR5-0001", session="s1", robot_model="ur5", chunk_size=MAX_CHUNK_BYTES + 1)
    with pytest.raises(ValueError, match="not a valid key chunk"):
        plan_upload(path, serial="UR5/../x", session="s1", robot_model="ur5")


def test_the_key_space_is_the_design_one() -> None:
    assert keys.upload_chunk("SN-1", "s1", 7) == "fleet/v1/units/SN-1/uploads/s1/chunks/7"
    assert keys.upload_status("SN-1", "s1") == "fleet/v1/units/SN-1/uploads/s1/status"
    assert keys.model_offer("SN-1") == "fleet/v1/units/SN-1/models/offer"
    assert keys.job_progress("J1") == "fleet/v1/jobs/J1/progress"
    assert keys.alive_service("svc") == "fleet/v1/alive/services/svc"
    assert keys.parse_upload_key("fleet/v1/units/SN-1/uploads/s1/chunks/7") == ("SN-1", "s1", ["chunks", "7"])
    assert keys.parse_unit_key(keys.alive_unit("SN-1")) == "SN-1"


def test_the_session_configs_load_and_stay_on_loopback() -> None:
    for name in ("peer", "client", "router"):
        text = config_path(name).read_text()
        assert "127.0.0.1" in text and "multicast: { enabled: false }" in text
        build_config(name, listen=["tcp/127.0.0.1:7999"])


def _code(payload: bytes) -> str:
    with pytest.raises(MessageError) as err:
        parse_message(UploadManifest, payload)
    return err.value.code


def test_an_admitted_chunk_status_reads_as_before_and_a_waiting_one_says_its_place():
    admitted = ChunkStatus(held=[0, 1])
    assert json.loads(admitted.to_bytes()) == {"schema_version": 1, "known": True, "held": [0, 1], "corrupt": [],
                                               "committed": False, "verdict": None}
    waiting = parse_message(ChunkStatus, ChunkStatus(admitted=False, position=3).to_bytes())
    assert (waiting.admitted, waiting.position) == (False, 3)
