"""Hypothesis properties of the recording format: exact round trips, corruptions always refused cleanly."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from pipelines.data.recording import (
    HEADER_KEY,
    SIGNALS,
    Recording,
    RecordingError,
    RecordingHeader,
    read_recording,
    to_table,
    validate_arrays,
    write_recording,
)

FINITE_F32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])


@st.composite
def recordings(draw) -> Recording:
    n = draw(st.integers(min_value=2, max_value=120))
    steps = draw(hnp.arrays(np.float64, n - 1, elements=st.floats(1e-4, 1.0)))
    t0 = draw(st.floats(-100.0, 100.0))
    t = t0 + np.concatenate([[0.0], np.cumsum(steps)])
    signals = {s: draw(hnp.arrays(np.float32, (n, 6), elements=FINITE_F32)) for s in SIGNALS}
    collision = draw(hnp.arrays(np.bool_, n))
    segment_start = draw(hnp.arrays(np.bool_, n))
    header = RecordingHeader(
        serial=draw(st.text(min_size=1, max_size=20)), robot_model="ur5", urdf_sha256="a" * 64,
        tool_mass_kg=draw(st.floats(0, 10)), rate_hz=draw(st.floats(1, 5000)), scenario="free_motion",
        source=draw(st.sampled_from(["sim", "import"])), observer_gain=(20.0,) * 6,
        seed=draw(st.none() | st.integers(0, 2**31)))
    return Recording(header, t, signals, collision, segment_start)


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint8)


@SETTINGS
@given(rec=recordings())
def test_valid_arrays_round_trip_bit_exactly(rec):
    with tempfile.TemporaryDirectory() as tmp:
        back = read_recording(write_recording(rec, Path(tmp) / "r.parquet"))
    assert back.header == rec.header
    assert np.array_equal(_bits(back.t), _bits(rec.t))
    for s in SIGNALS:
        assert np.array_equal(_bits(back.signals[s]), _bits(rec.signals[s]))
    assert np.array_equal(back.collision, rec.collision)
    assert np.array_equal(back.segment_start, rec.segment_start)


def _read_or_refuse(path: Path) -> None:
    """The only two acceptable outcomes: RecordingError, or a recording that validates."""
    try:
        rec = read_recording(path)
    except RecordingError:
        return
    validate_arrays(rec)
    assert rec.collision.dtype == np.bool_ and rec.segment_start.dtype == np.bool_
    assert all(rec.signals[s].dtype == np.float32 for s in SIGNALS)


def _valid_file(tmp: str, seed: int) -> Path:
    rng = np.random.default_rng(seed)
    n = 300
    header = RecordingHeader(serial="SN", robot_model="ur5", urdf_sha256="b" * 64, tool_mass_kg=0.0,
                             rate_hz=1000.0, scenario="free_motion", source="sim", observer_gain=(20.0,) * 6)
    signals = {s: rng.normal(size=(n, 6)).astype(np.float32) for s in SIGNALS}
    rec = Recording(header, np.arange(n) / 1e3, signals, rng.random(n) < 0.1, np.eye(1, n, dtype=bool)[0])
    return write_recording(rec, Path(tmp) / "r.parquet")


@SETTINGS
@given(seed=st.integers(0, 3), fraction=st.floats(0.0, 0.999))
def test_truncated_files_raise_recording_error(seed, fraction):
    with tempfile.TemporaryDirectory() as tmp:
        path = _valid_file(tmp, seed)
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * fraction)])
        try:
            read_recording(path)
        except RecordingError:
            return
        raise AssertionError("a truncated file was read without error")


@SETTINGS
@given(seed=st.integers(0, 3), edits=st.lists(st.tuples(st.floats(0.0, 0.9999), st.integers(0, 255)),
                                               min_size=1, max_size=8))
def test_corrupted_bytes_never_escape_as_library_errors(seed, edits):
    with tempfile.TemporaryDirectory() as tmp:
        path = _valid_file(tmp, seed)
        data = bytearray(path.read_bytes())
        for where, value in edits:
            data[int(where * len(data))] = value
        path.write_bytes(bytes(data))
        _read_or_refuse(path)


def test_invalid_utf8_column_name_in_footer_raises_recording_error(tmp_path):
    path = _valid_file(str(tmp_path), 0)
    data = bytearray(path.read_bytes())
    at = data.find(b"tau_mob_5", len(data) // 2)  # the footer's schema element (data pages come first)
    data[at] = 0xFF  # the column name is no longer UTF-8
    path.write_bytes(bytes(data))
    try:
        read_recording(path)
    except RecordingError:
        return
    raise AssertionError("a footer with a non-UTF-8 column name was accepted")


@SETTINGS
@given(raw=st.binary(max_size=200) | st.text(max_size=200).map(str.encode)
       | st.dictionaries(st.text(max_size=10), st.integers() | st.text(max_size=5)).map(
           lambda d: json.dumps(d).encode()))
def test_garbage_headers_raise_recording_error(raw):
    with tempfile.TemporaryDirectory() as tmp:
        path = _valid_file(tmp, 0)
        table = pq.read_table(path).replace_schema_metadata({HEADER_KEY: raw})
        pq.write_table(table, path)
        try:
            read_recording(path)
        except RecordingError:
            return
        raise AssertionError(f"header {raw!r} was accepted")


def test_table_schema_is_explicit():
    rec = Recording(RecordingHeader(serial="S", robot_model="ur5", urdf_sha256="c" * 64, tool_mass_kg=0,
                                    rate_hz=1000, scenario="x", source="sim", observer_gain=(1.0,) * 6),
                    np.arange(3.0), {s: np.zeros((3, 6), np.float32) for s in SIGNALS},
                    np.zeros(3, bool), np.array([True, False, False]))
    schema = to_table(rec).schema
    assert schema.field("t").type == "double" and not schema.field("t").nullable
    assert schema.field("q_0").type == "float" and schema.field("collision").type == "bool"
