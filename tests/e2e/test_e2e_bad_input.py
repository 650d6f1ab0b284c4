"""Each class of bad upload, sent over Zenoh to a running service, gets its own rejection; nothing is kept as valid."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from e2e_helpers import FLEET_SEED, ServiceProcess, free_endpoint, make_home, write_service_config

from fleet.agent.uploader import Uploader, upload_file
from fleet.service.jobs import JobQueue
from fleet.transport.chunks import plan_upload
from fleet.transport.session import open_unit_session
from pipelines.data.recording import Recording, write_recording

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]
SERIAL = "UR5-BAD-1"


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Recording:
    from pipelines.sim import Session, simulate, twin_config

    return simulate(twin_config("ur5"), Session(SERIAL, FLEET_SEED, "free_motion", 0.0, 75.0, session="bad"))


@pytest.fixture(scope="module")
def service(tiny_fleet, tmp_path_factory):
    home = make_home(tiny_fleet, tmp_path_factory.mktemp("bad_input") / "home")
    config = write_service_config(tiny_fleet, home, known_serials=[SERIAL, "UR5-BAD-2"])
    running = ServiceProcess(home, free_endpoint(), "--config", str(config)).start()
    yield running
    running.stop()


def _signal(rec: Recording, name: str, edit) -> Recording:  # noqa: D103
    values = rec.signals[name].copy()
    edit(values)
    return replace(rec, signals={**rec.signals, name: values})


def _time(rec: Recording, edit) -> Recording:
    t = rec.t.copy()
    edit(t)
    return replace(rec, t=t)


def _spiked(rec: Recording) -> Recording:
    def push(tau: np.ndarray) -> None:
        tau[30000:30300, 1] += 60.0  # a 300 ms, 60 Nm push on joint 2, unlabelled

    return _signal(_signal(rec, "tau_mob", push), "tau_m", push)


def _labelled(rec: Recording) -> Recording:
    labels = np.zeros(len(rec), dtype=bool)
    labels[20000:20100] = True
    return replace(rec, collision=labels)


def _write_raw(path: Path, column: str, edit) -> None:
    """Edit one column of a written recording with pyarrow: what a broken logger on a unit would write
    (write_recording itself refuses NaN and time going backwards)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    values = table.column(column).to_numpy().copy()
    edit(values)
    index = table.schema.get_field_index(column)
    pq.write_table(table.set_column(index, table.schema.field(index), pa.array(values)), path)


RAW = {
    "non_finite": ("q_0", lambda v: v.__setitem__(1000, np.nan)),
    "time_not_monotonic": ("t", lambda t: t.__setitem__(slice(5000, 5002), t[5000:5002][::-1].copy())),
}
BAD = {
    "gap": lambda r: _time(r, lambda t: t.__setitem__(slice(40000, None), t[40000:] + 0.5)),
    "too_short": lambda r: r.slice(0, 30000),
    "labels_in_free_motion": _labelled,
    "collision_spike": _spiked,
}


@pytest.mark.parametrize("code", [*RAW, *BAD, "wrong_robot_model", "unknown_serial", "bad_schema", "checksum"])
def test_each_bad_upload_class_gets_its_specific_rejection(code, clean, service, tmp_path: Path):
    serial = "UR5-NOT-IN-FLEET" if code == "unknown_serial" else SERIAL
    path = tmp_path / "free.parquet"
    robot_model = "m0609" if code == "wrong_robot_model" else "ur5"
    if code in RAW:
        write_recording(clean, path)
        _write_raw(path, *RAW[code])
    elif code in BAD:
        write_recording(BAD[code](clean), path)
    elif code == "bad_schema":
        path.write_bytes(b"PAR1 this is not a parquet file " * 1000)
    else:
        write_recording(clean, path)
    with open_unit_session(service.endpoint) as session:
        if code == "checksum":  # a manifest whose whole-file sha256 is not the file's
            m = plan_upload(path, serial=serial, session=code, robot_model=robot_model, chunk_size=1 << 20)
            m = m.model_copy(update={"sha256": "0" * 64})
            verdict = Uploader(session, path, m).run(timeout_s=120).verdict
        else:
            verdict = upload_file(session, path, serial=serial, session_id=code, robot_model=robot_model,
                                  chunk_size=1 << 20, timeout_s=120).verdict
    print(f"\n{code}: {verdict.code}: {verdict.reason}")
    assert (verdict.accepted, verdict.code) == (False, code)
    assert verdict.reason and verdict.job_id is None
    if code in ("collision_spike", "labels_in_free_motion"):  # the motion was real: its joints were inspected
        assert verdict.health is not None and verdict.health["serial"] == SERIAL
    folder = service.home / "service" / "uploads" / serial / code
    assert not (folder / "free.parquet").exists()  # nothing stored under a valid upload's name
    queue = JobQueue(service.home / "service" / "service.sqlite")
    recorded = [u for u in queue.uploads(serial) if u.session == code]
    jobs = [j for j in queue.list() if j.serial == serial]
    queue.close()
    assert [(u.accepted, u.code) for u in recorded] == [(False, code)] and jobs == []


def test_a_clean_upload_of_the_same_unit_is_accepted(clean, service, tmp_path: Path):
    path = write_recording(clean, tmp_path / "free.parquet")
    with open_unit_session(service.endpoint) as session:
        verdict = upload_file(session, path, serial=SERIAL, session_id="clean", robot_model="ur5",
                              timeout_s=120).verdict
    assert (verdict.accepted, verdict.code) == (True, "accepted") and verdict.job_id
    assert json.loads(json.dumps(verdict.health))["serial"] == SERIAL
