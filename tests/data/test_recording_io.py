"""Recording files: writer/reader round trip and one specific error per kind of bad file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipelines.data.recording import (
    HEADER_KEY,
    SIGNALS,
    RecordingError,
    content_hash,
    read_header,
    read_recording,
    to_table,
    write_recording,
)


def assert_same(a, b, with_truth: bool = False) -> None:
    assert a.header == b.header
    np.testing.assert_array_equal(a.t, b.t)
    for s in SIGNALS:
        assert b.signals[s].dtype == np.float32
        np.testing.assert_array_equal(a.signals[s], b.signals[s])
    np.testing.assert_array_equal(a.collision, b.collision)
    np.testing.assert_array_equal(a.segment_start, b.segment_start)
    if with_truth:
        assert sorted(a.truth) == sorted(b.truth)
        for k in a.truth:
            np.testing.assert_array_equal(a.truth[k], b.truth[k])


def test_round_trip_is_exact(tmp_path, recording_factory):
    rec = recording_factory(n=200, seed=3, truth=True)
    path = write_recording(rec, tmp_path / "r.parquet")
    back = read_recording(path, with_truth=True)
    assert_same(rec, back, with_truth=True)
    assert content_hash(back) == content_hash(rec)
    assert read_header(path) == rec.header


def test_truth_columns_are_left_out_unless_asked(tmp_path, recording_factory):
    path = write_recording(recording_factory(truth=True), tmp_path / "r.parquet")
    assert read_recording(path).truth == {}
    assert list(read_recording(path, with_truth=True).truth) == ["truth_force_n"]


def test_writer_leaves_no_temp_file(tmp_path, recording_factory):
    write_recording(recording_factory(), tmp_path / "r.parquet")
    assert [p.name for p in tmp_path.iterdir()] == ["r.parquet"]


def _write_table(table: pa.Table, path: Path) -> Path:
    pq.write_table(table, path)
    return path


def _replace_column(table: pa.Table, name: str, values: pa.Array) -> pa.Table:
    i = table.schema.get_field_index(name)
    return table.set_column(i, pa.field(name, values.type, nullable=False), values)


def test_missing_column_is_named(tmp_path, recording_factory):
    table = to_table(recording_factory())
    table = table.drop_columns(["dq_d_3"])
    path = _write_table(table, tmp_path / "r.parquet")
    with pytest.raises(RecordingError, match=r"missing column 'dq_d_3'"):
        read_recording(path)


def test_wrong_dtype_is_named(tmp_path, recording_factory):
    table = to_table(recording_factory())
    table = _replace_column(table, "tau_m_2", table.column("tau_m_2").cast(pa.float64()).combine_chunks())
    path = _write_table(table, tmp_path / "r.parquet")
    with pytest.raises(RecordingError, match=r"'tau_m_2' has dtype double, expected float"):
        read_recording(path)


def _with_header(table: pa.Table, **changes) -> pa.Table:
    header = json.loads(table.schema.metadata[HEADER_KEY])
    header.update(changes)
    return table.replace_schema_metadata({HEADER_KEY: json.dumps(header).encode()})


def test_unknown_schema_version(tmp_path, recording_factory):
    table = _with_header(to_table(recording_factory()), schema_version=99)
    path = _write_table(table, tmp_path / "r.parquet")
    with pytest.raises(RecordingError, match=r"unknown recording schema version 99"):
        read_recording(path)
    with pytest.raises(RecordingError, match=r"schema version 99"):
        read_header(path)


def test_missing_header(tmp_path, recording_factory):
    table = to_table(recording_factory()).replace_schema_metadata({})
    path = _write_table(table, tmp_path / "r.parquet")
    with pytest.raises(RecordingError, match=r"no Cobot Fleet recording header"):
        read_recording(path)


def test_bad_header_field(tmp_path, recording_factory):
    table = _with_header(to_table(recording_factory()), rate_hz=-5)
    path = _write_table(table, tmp_path / "r.parquet")
    with pytest.raises(RecordingError, match=r"invalid recording header: rate_hz"):
        read_recording(path)


def test_nan_is_located(tmp_path, recording_factory):
    table = to_table(recording_factory(n=30))
    values = table.column("tau_mob_4").to_numpy().copy()
    values[17] = np.nan
    table = _replace_column(table, "tau_mob_4", pa.array(values, type=pa.float32()))
    path = _write_table(table, tmp_path / "r.parquet")
    with pytest.raises(RecordingError, match=r"tau_mob_4 is NaN/inf at sample 17"):
        read_recording(path)


def test_non_monotonic_time_is_located(tmp_path, recording_factory):
    table = to_table(recording_factory(n=30))
    t = table.column("t").to_numpy().copy()
    t[[10, 11]] = t[[11, 10]]
    table = _replace_column(table, "t", pa.array(t, type=pa.float64()))
    path = _write_table(table, tmp_path / "r.parquet")
    with pytest.raises(RecordingError, match=r"time is not strictly increasing at sample 11"):
        read_recording(path)


def test_writer_refuses_bad_arrays(tmp_path, recording_factory):
    rec = recording_factory(n=20)
    rec.signals["q"][5, 1] = np.inf
    with pytest.raises(RecordingError, match=r"q_1 is NaN/inf at sample 5"):
        write_recording(rec, tmp_path / "r.parquet")
    assert not list(tmp_path.iterdir())


def test_truncated_file(tmp_path, recording_factory):
    path = write_recording(recording_factory(n=500), tmp_path / "r.parquet")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match=r"not a readable Parquet recording"):
        read_recording(path)


def test_damaged_data_pages(tmp_path, recording_factory):
    path = write_recording(recording_factory(n=2000), tmp_path / "r.parquet")
    data = bytearray(path.read_bytes())
    data[200:2200] = bytes(2000)  # zero a stretch of compressed column data; footer intact
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError):
        read_recording(path)


def test_not_parquet(tmp_path):
    path = tmp_path / "r.parquet"
    path.write_text("t,q_0\n0,1\n")
    with pytest.raises(RecordingError, match=r"not a readable Parquet recording"):
        read_recording(path)


def test_no_such_file(tmp_path):
    with pytest.raises(RecordingError, match=r"no such recording file"):
        read_recording(tmp_path / "absent.parquet")


def test_too_short(tmp_path, recording_factory):
    rec = recording_factory(n=20).slice(0, 1)
    with pytest.raises(RecordingError, match=r"too short \(1 samples\)"):
        write_recording(rec, tmp_path / "r.parquet")
