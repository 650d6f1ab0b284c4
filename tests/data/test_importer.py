"""Importing real logs: hand-made CSV/Parquet files through a TOML column map into recordings."""

from __future__ import annotations

import gzip
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipelines.data.importer import (
    ImportMapError,
    LogImportError,
    import_file,
    import_log,
    load_import_map,
)
from pipelines.data.recording import read_recording
from pipelines.dynamics import load_robot, momentum_observer


def test_import_writes_a_valid_recording(tmp_path, csv_log, map_file, logkit):
    rec = import_file(csv_log, map_file, "ur5", tmp_path / "out.parquet")
    back = read_recording(tmp_path / "out.parquet")
    h = back.header
    assert (h.source, h.serial, h.robot_model, h.rate_hz, h.observer_gain) == (
        "import", "SN-CSV-1", "ur5", 100.0, (20.0,) * 6)
    assert h.scenario == "collision" and h.extra["import_file"] == "log.csv"
    assert h.extra["import_map"] == "map"
    assert len(h.extra["import_sha256"]) == 64
    cols = logkit.columns()
    np.testing.assert_array_equal(back.t, cols["t"])
    np.testing.assert_allclose(back.q[:, 2], cols["q3"], rtol=1e-6)
    np.testing.assert_array_equal(back.collision, cols["label"] == 1)
    robot = load_robot("ur5")
    expected = momentum_observer(robot, rec.q.astype(float), rec.dq.astype(float), rec.tau_m.astype(float),
                                 0.01, 20.0, rec.segment_start)
    np.testing.assert_allclose(back.tau_mob, expected, atol=1e-4)
    assert np.abs(back.tau_mob).max() > 1.0


def test_serial_and_scenario_overrides(csv_log, map_file):
    rec = import_log(csv_log, load_import_map(map_file), "ur5", serial="SN-OTHER", scenario="probe")
    assert (rec.header.serial, rec.header.scenario) == ("SN-OTHER", "probe")


def test_degrees_give_the_same_recording_as_radians(tmp_path, csv_log, map_file, logkit):
    cols = logkit.columns()
    deg = {k: (np.degrees(v) if k[:1] == "q" else v) for k, v in cols.items()}
    deg_map = logkit.write_map(tmp_path / "deg.toml", {'angle_unit = "rad"': 'angle_unit = "deg"'})
    a = import_log(csv_log, load_import_map(map_file), "ur5")
    b = import_log(logkit.write_csv(tmp_path / "deg.csv", deg), load_import_map(deg_map), "ur5")
    for s in ("q", "dq", "q_d", "dq_d", "tau_mob"):
        np.testing.assert_allclose(b.signals[s], a.signals[s], rtol=1e-5, atol=1e-5)


def test_torque_from_current_times_constants(tmp_path, csv_log, map_file, logkit):
    current_map = logkit.write_map(tmp_path / "cur.toml", {'source = "column"': textwrap.dedent(f"""
        source = "current"
        current = "cur{{j}}"
        torque_constant_nm_per_a = {logkit.KT.tolist()}
        gear_ratio = {logkit.GEAR.tolist()}
        sign = {logkit.SIGN.tolist()}""")})
    a = import_log(csv_log, load_import_map(map_file), "ur5")
    b = import_log(csv_log, load_import_map(current_map), "ur5")
    np.testing.assert_allclose(b.tau_m, a.tau_m, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(b.tau_mob, a.tau_mob, rtol=1e-4, atol=1e-3)


def test_seg_break_restarts_the_observer(tmp_path, map_file, logkit):
    cols = logkit.columns()
    cols["seg_break"][150] = 1
    rec = import_log(logkit.write_csv(tmp_path / "brk.csv", cols), load_import_map(map_file), "ur5")
    tail = {k: v[150:] for k, v in cols.items()}
    tail["t"] = tail["t"] - tail["t"][0]
    alone = import_log(logkit.write_csv(tmp_path / "tail.csv", tail), load_import_map(map_file), "ur5")
    assert rec.segment_start[[0, 150]].all() and rec.segment_start.sum() == 2
    assert np.all(rec.tau_mob[150] == 0)
    np.testing.assert_allclose(rec.tau_mob[150:], alone.tau_mob, atol=1e-4)
    assert np.abs(rec.tau_mob[150:155] - rec.tau_mob[145:150]).max() > 0.1


def test_time_gap_starts_a_segment(tmp_path, map_file, logkit):
    cols = logkit.columns()
    cols["t"][200:] += 1.0
    rec = import_log(logkit.write_csv(tmp_path / "gap.csv", cols), load_import_map(map_file), "ur5")
    assert np.flatnonzero(rec.segment_start).tolist() == [0, 200]
    assert rec.header.extra["segments"] == 2


def test_unsorted_time_is_sorted_only_when_the_map_says_so(tmp_path, map_file, logkit):
    cols = logkit.columns()
    order = np.arange(300)
    order[[40, 41, 120, 121]] = order[[41, 40, 121, 120]]
    shuffled = logkit.write_csv(tmp_path / "shuf.csv", {k: v[order] for k, v in cols.items()})
    with pytest.raises(LogImportError, match=r"time is not monotonic at data row 42 .*time.sort = true"):
        import_log(shuffled, load_import_map(map_file), "ur5")
    sort_map = logkit.write_map(tmp_path / "sort.toml", {'unit = "s"': 'unit = "s"\nsort = true'})
    rec = import_log(shuffled, load_import_map(sort_map), "ur5")
    np.testing.assert_array_equal(rec.t, cols["t"])
    np.testing.assert_allclose(rec.q[:, 0], cols["q1"], rtol=1e-6)
    assert rec.header.extra["rows_reordered"] == 4


def test_milliseconds_and_parquet_input(tmp_path, csv_log, map_file, logkit):
    cols = logkit.columns()
    cols["t"] = cols["t"] * 1e3
    pq.write_table(pa.table(cols), tmp_path / "log.parquet")
    ms_map = logkit.write_map(tmp_path / "ms.toml", {'unit = "s"': 'unit = "ms"'})
    a = import_log(csv_log, load_import_map(map_file), "ur5")
    b = import_log(tmp_path / "log.parquet", load_import_map(ms_map), "ur5")
    np.testing.assert_allclose(b.t, a.t, atol=1e-12)
    np.testing.assert_array_equal(b.tau_mob, a.tau_mob)


@pytest.mark.parametrize(("replace", "message"), [
    ({("q3", 5): "abc"}, r"column 'q3' is not numeric \(type string\)"),
    ({("qdot_d2", 7): ""}, r"column 'qdot_d2' has a missing or NaN/inf value at data row 8"),
    ({("tau4", 9): "nan"}, r"column 'tau4' has a missing or NaN/inf value at data row 10"),
    ({("label", 3): "2"}, r"column 'label' must be 0/1, got 2 at data row 4"),
    ({("t", 3): "0.02"}, r"duplicate time stamp t=0.020000 s at data rows 3 and 4"),
])
def test_bad_values_are_named(tmp_path, map_file, replace, message, logkit):
    bad = logkit.write_csv(tmp_path / "bad.csv", logkit.columns(), replace)
    with pytest.raises(LogImportError, match=message):
        import_log(bad, load_import_map(map_file), "ur5")


def test_missing_columns_are_named(tmp_path, map_file, logkit):
    cols = logkit.columns()
    del cols["qdot5"], cols["label"]
    with pytest.raises(LogImportError, match=r"missing column\(s\) 'qdot5', 'label'"):
        import_log(logkit.write_csv(tmp_path / "m.csv", cols), load_import_map(map_file), "ur5")


def test_rate_mismatch_and_too_short(tmp_path, csv_log, map_file, logkit):
    fast = logkit.write_map(tmp_path / "fast.toml", {"rate_hz = 100.0": "rate_hz = 1000.0"})
    with pytest.raises(LogImportError, match=r"runs at 100.00 Hz but the map says time.rate_hz = 1000"):
        import_log(csv_log, load_import_map(fast), "ur5")
    one = logkit.write_csv(tmp_path / "one.csv", {k: v[:1] for k, v in logkit.columns().items()})
    with pytest.raises(LogImportError, match=r"too short \(1 rows\)"):
        import_log(one, load_import_map(map_file), "ur5")


def test_unreadable_log_files(tmp_path, map_file):
    imap = load_import_map(map_file)
    (tmp_path / "x.parquet").write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(LogImportError, match=r"cannot read as parquet"):
        import_log(tmp_path / "x.parquet", imap, "ur5")
    (tmp_path / "x.h5").write_bytes(b"")
    with pytest.raises(LogImportError, match=r"unknown log format '.h5'"):
        import_log(tmp_path / "x.h5", imap, "ur5")
    with pytest.raises(LogImportError, match=r"no such log file"):
        import_log(tmp_path / "absent.csv", imap, "ur5")


@pytest.mark.parametrize(("edits", "message"), [
    ({'angle_unit = "rad"': 'angle_unit = "grad"'}, r"signals.angle_unit: Input should be 'rad' or 'deg'"),
    ({'unit = "s"': 'unit = "min"'}, r"time.unit: Input should be"),
    ({"format_version = 1": "format_version = 9"}, r"unknown column-map format_version 9"),
    ({"tool_mass_kg = 0.0": "tool_mass_kg = 0.0\ncolour = 3"},
     r"unit.colour: Extra inputs are not permitted"),
    ({'q = "q{j}"': 'q = "q"'}, r"signals.q: template 'q' has no '\{j\}'"),
    ({'q = "q{j}"': 'q = ["a", "b"]'}, r"signals.q: needs 6 column names, got 2"),
    ({'source = "column"': 'source = "current"'}, r"needs torque_constant_nm_per_a and gear_ratio"),
    ({'source = "column"': 'sign = [1, 1, 1, 1, 1, 0.5]'},
     r"torque.sign: Value error, signs must be \+1 or -1"),
    ({"observer_gain = 20.0": "observer_gain = -1.0"}, r"observer gain \(1/s\) must be positive"),
    ({"[unit]": "[unit"}, r"not a TOML file"),
    ({'serial = "SN-CSV-1"\n': ""}, r"unit.serial: Field required"),
])
def test_bad_maps_are_refused_with_the_key(tmp_path, csv_log, edits, message, logkit):
    path = logkit.write_map(tmp_path / "bad.toml", edits)
    with pytest.raises(ImportMapError, match=message):
        import_log(csv_log, load_import_map(path), "ur5")


def test_missing_map_file(tmp_path):
    with pytest.raises(ImportMapError, match=r"no such column-map file"):
        load_import_map(tmp_path / "absent.toml")


def test_shipped_maps_load():
    folder = Path(__file__).resolve().parents[2] / "deploy" / "import_maps"
    maps = sorted(folder.glob("*.toml"))
    assert maps
    for path in maps:
        imap = load_import_map(path)
        assert imap.name == path.stem


def test_a_gzip_compressed_csv_imports_like_the_plain_one(tmp_path, map_file, logkit):
    plain = logkit.write_csv(tmp_path / "unit.csv", logkit.columns())
    packed = tmp_path / "unit.csv.gz"
    packed.write_bytes(gzip.compress(plain.read_bytes(), mtime=0))
    imap = load_import_map(map_file)
    a, b = import_log(plain, imap, "ur5"), import_log(packed, imap, "ur5")
    assert np.array_equal(a.tau_mob, b.tau_mob) and np.array_equal(a.collision, b.collision)
    assert b.header.session == "unit"
    (tmp_path / "bad.csv.gz").write_bytes(b"not gzip at all")
    with pytest.raises(LogImportError, match=r"bad.csv.gz: cannot read as csv.gz"):
        import_log(tmp_path / "bad.csv.gz", imap, "ur5")
