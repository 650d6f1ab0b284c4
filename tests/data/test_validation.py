"""Upload validation: each class of bad input its own rejection; clean twin free motion passes."""

from __future__ import annotations

from dataclasses import replace
from functools import cache
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipelines.data.recording import Recording, to_table, write_recording
from pipelines.data.validation import (
    REJECTION_CODES,
    collision_spikes,
    min_free_motion_s,
    validate_upload,
)

MIN_S = 20.0
SETTINGS = settings(max_examples=15, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


@cache
def twin(serial: str, scenario: str, tool: float, seconds: float, seed: int) -> Recording:
    from pipelines.sim import Session, simulate, twin_config

    return simulate(twin_config("ur5"), Session(serial, seed, scenario, tool, seconds, session=f"v{seed}"))


def clean() -> Recording:
    return twin("SN-V1", "free_motion", 2.0, 30.0, 7)


def codes(rec, **kw) -> list[str]:
    kw = {"expected_robot_model": "ur5", "min_free_motion_s": MIN_S, **kw}
    return [r.code for r in validate_upload(rec, **kw)]


def with_signal(rec: Recording, name: str, values: np.ndarray) -> Recording:
    return replace(rec, signals={**rec.signals, name: values})


def test_codes_are_the_shared_contract():
    assert REJECTION_CODES == ("non_finite", "time_not_monotonic", "gap", "too_short", "wrong_robot_model",
                               "unknown_serial", "labels_in_free_motion", "collision_spike", "bad_schema",
                               "checksum")


@pytest.mark.parametrize("serial,tool,seed", [("SN-V1", 2.0, 7), ("SN-V2", 0.0, 8), ("SN-V3", 5.0, 9),
                                              ("SN-V4", 3.3, 10)])
def test_clean_twin_free_motion_of_several_units_is_valid(serial, tool, seed):
    rec = twin(serial, "free_motion", tool, 30.0, seed)
    assert validate_upload(rec, expected_robot_model="ur5", min_free_motion_s=MIN_S, known_serials=[serial]) == []


def test_collision_session_relabelled_as_free_motion_is_a_collision_spike():
    rec = twin("SN-V5", "collision_session", 2.0, 30.0, 11)
    assert rec.collision.any()
    relabelled = replace(rec, collision=np.zeros(len(rec), dtype=bool),
                         header=rec.header.model_copy(update={"scenario": "free_motion"}))
    found = validate_upload(relabelled, expected_robot_model="ur5", min_free_motion_s=MIN_S)
    assert [r.code for r in found] == ["collision_spike"]
    assert "joint" in found[0].reason and "MAD" in found[0].reason
    assert len(collision_spikes(relabelled)) >= 3


def test_labelled_collisions_are_refused_with_their_first_row():
    rec = clean()
    labels = np.zeros(len(rec), dtype=bool)
    labels[5000:5100] = True
    found = validate_upload(replace(rec, collision=labels), expected_robot_model="ur5", min_free_motion_s=MIN_S)
    assert [r.code for r in found] == ["labels_in_free_motion"]
    assert "100 samples" in found[0].reason and "row 5000" in found[0].reason


def test_nan_in_memory_and_on_disk_is_non_finite(tmp_path: Path):
    rec = clean()
    tau = rec.tau_m.copy()
    tau[1234, 2] = np.nan
    bad = with_signal(rec, "tau_m", tau)
    found = validate_upload(bad, expected_robot_model="ur5", min_free_motion_s=MIN_S)
    assert [r.code for r in found] == ["non_finite"] and "tau_m_2" in found[0].reason and "1234" in found[0].reason
    table = to_table(rec)
    column = table.column("tau_m_2").to_numpy().copy()
    column[1234] = np.inf
    table = table.set_column(table.schema.get_field_index("tau_m_2"), table.schema.field("tau_m_2"),
                             pa.array(column, pa.float32()))
    pq.write_table(table, tmp_path / "inf.parquet")
    assert codes(tmp_path / "inf.parquet") == ["non_finite"]


def test_time_going_backwards_names_the_row():
    rec = clean()
    t = rec.t.copy()
    t[1234], t[1235] = t[1235], t[1234]
    found = validate_upload(replace(rec, t=t), expected_robot_model="ur5", min_free_motion_s=MIN_S)
    assert [r.code for r in found] == ["time_not_monotonic"]
    assert "sample 1235" in found[0].reason


def test_a_gap_names_where_and_how_long():
    rec = clean()
    keep = np.r_[0:10_000, 10_250:len(rec)]
    gapped = Recording(rec.header, rec.t[keep], {k: v[keep] for k, v in rec.signals.items()}, rec.collision[keep],
                       rec.segment_start[keep])
    found = validate_upload(gapped, expected_robot_model="ur5", min_free_motion_s=MIN_S)
    assert [r.code for r in found] == ["gap"]
    assert "row 10000" in found[0].reason and "251.0 ms" in found[0].reason


def test_too_short_wrong_model_and_unknown_serial_each_have_their_code():
    rec = clean()
    assert codes(rec, min_free_motion_s=60.0) == ["too_short"]
    assert codes(rec, expected_robot_model="m0609") == ["wrong_robot_model"]
    assert codes(rec, known_serials=["SN-OTHER"]) == ["unknown_serial"]


def test_unreadable_files_are_bad_schema(tmp_path: Path):
    (tmp_path / "junk.parquet").write_bytes(b"not parquet at all")
    assert codes(tmp_path / "junk.parquet") == ["bad_schema"]
    table = to_table(clean()).replace_schema_metadata({})
    pq.write_table(table, tmp_path / "no_header.parquet")
    assert codes(tmp_path / "no_header.parquet") == ["bad_schema"]
    assert codes(tmp_path / "missing.parquet") == ["bad_schema"]


def test_a_valid_file_on_disk_passes(tmp_path: Path):
    path = write_recording(clean(), tmp_path / "ok.parquet")
    assert codes(path) == []


def test_minimum_upload_is_the_gates_holdout_plus_training():
    assert min_free_motion_s(10.0, 15.0, 30.0) == 45 * 60
    assert min_free_motion_s(20.0, 15.0, 30.0) == 50 * 60


@SETTINGS
@given(row=st.integers(1, 29_999), joint=st.integers(0, 5), signal=st.sampled_from(["q", "dq", "tau_mob"]),
       value=st.sampled_from([np.nan, np.inf, -np.inf]))
def test_any_non_finite_value_is_refused_naming_its_row(row, joint, signal, value):
    rec = clean()
    arr = rec.signals[signal].copy()
    arr[row, joint] = value
    found = validate_upload(with_signal(rec, signal, arr), expected_robot_model="ur5", min_free_motion_s=MIN_S)
    assert [r.code for r in found] == ["non_finite"]
    assert f"{signal}_{joint}" in found[0].reason and f"sample {row}" in found[0].reason


@SETTINGS
@given(at=st.integers(1, 29_000), missing=st.integers(1, 500))
def test_any_dropped_run_of_samples_is_a_gap_at_its_row(at, missing):
    rec = clean()
    keep = np.r_[0:at, at + missing:len(rec)]
    gapped = Recording(rec.header, rec.t[keep], {k: v[keep] for k, v in rec.signals.items()}, rec.collision[keep],
                       rec.segment_start[keep])
    found = [r for r in validate_upload(gapped, expected_robot_model="ur5", min_free_motion_s=1.0)]
    assert [r.code for r in found] == ["gap"]
    assert f"row {at}" in found[0].reason


@SETTINGS
@given(seconds=st.floats(0.5, 29.9), minimum=st.floats(0.1, 40.0))
def test_length_is_refused_exactly_when_below_the_minimum(seconds, minimum):
    rec = clean().slice(0, int(seconds * 1000))
    got = "too_short" in codes(rec, min_free_motion_s=minimum)
    assert got == (rec.duration_s < minimum)
