"""Fixtures for the data tests: seeded random recordings, hand-made CSV logs and their column map."""

from __future__ import annotations

import textwrap
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from pipelines.data.recording import SIGNALS, Recording, RecordingHeader

UR5_LIKE_SHA = "0" * 64


def make_recording(n: int = 50, seed: int = 0, truth: bool = False, rate_hz: float = 1000.0) -> Recording:
    """Return a valid recording of n samples with seeded random signals (no physics)."""
    rng = np.random.default_rng(seed)
    header = RecordingHeader(serial="SN-TEST", robot_model="ur5", urdf_sha256=UR5_LIKE_SHA, tool_mass_kg=2.0,
                             rate_hz=rate_hz, scenario="collision", source="sim", observer_gain=(20.0,) * 6,
                             seed=seed)
    t = np.arange(n, dtype=np.float64) / rate_hz
    signals = {s: rng.normal(size=(n, 6)).astype(np.float32) for s in SIGNALS}
    collision = rng.random(n) < 0.2
    segment_start = np.zeros(n, dtype=bool)
    segment_start[0] = True
    extra = {"truth_force_n": rng.random(n).astype(np.float32)} if truth else {}
    return Recording(header, t, signals, collision, segment_start, extra)


@pytest.fixture
def recording_factory() -> Callable[..., Recording]:
    """A function (n, seed, truth, rate_hz) -> a valid random Recording."""
    return make_recording


# --- hand-made controller logs (CSV at 100 Hz) and a column map for them -------------------------

RATE = 100.0
KT = np.array([0.09368] * 3 + [0.09064] * 3)
GEAR = np.array([120.0, 120.0, 100.0, 80.0, 80.0, 80.0])
SIGN = np.array([-1.0, -1.0, 1.0, -1.0, 1.0, -1.0])

MAP = """
format_version = 1
observer_gain = 20.0
[unit]
serial = "SN-CSV-1"
robot_model = "ur5"
tool_mass_kg = 0.0
[time]
column = "t"
unit = "s"
rate_hz = 100.0
[signals]
angle_unit = "rad"
q = "q{j}"
dq = "qdot{j}"
q_d = "q_d{j}"
dq_d = "qdot_d{j}"
[torque]
source = "column"
column = "tau{j}"
[label]
column = "label"
[segments]
column = "seg_break"
"""


def log_columns(n: int = 300, seed: int = 0) -> dict[str, np.ndarray]:
    """A smooth six-joint motion at 100 Hz, in SI units, with currents matching the torques."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE
    phase = rng.uniform(0, np.pi, 6)
    q = 0.5 * np.sin(2 * np.pi * 0.3 * t[:, None] + phase)
    dq = 0.5 * 2 * np.pi * 0.3 * np.cos(2 * np.pi * 0.3 * t[:, None] + phase)
    tau = rng.normal(0, 5, (n, 6))
    cols = {"t": t}
    for j in range(6):
        cols |= {f"q{j + 1}": q[:, j], f"qdot{j + 1}": dq[:, j], f"q_d{j + 1}": q[:, j] + 1e-3,
                 f"qdot_d{j + 1}": dq[:, j] + 2e-3, f"tau{j + 1}": tau[:, j],
                 f"cur{j + 1}": tau[:, j] / (KT[j] * GEAR[j] * SIGN[j])}
    cols["label"] = (np.arange(n) // 50 % 3 == 2).astype(np.int64)
    cols["seg_break"] = np.eye(1, n, dtype=np.int64)[0]
    return cols


def write_csv(path: Path, cols: dict[str, np.ndarray],
              replace: dict[tuple[str, int], str] | None = None) -> Path:
    names = list(cols)
    rows = [[repr(float(cols[c][i])) if cols[c].dtype.kind == "f" else str(cols[c][i]) for c in names]
            for i in range(len(cols["t"]))]
    for (name, row), text in (replace or {}).items():
        rows[row][names.index(name)] = text
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(r) for r in rows) + "\n")
    return path


def write_map(path: Path, edits: dict[str, str] | None = None) -> Path:
    text = MAP
    for old, new in (edits or {}).items():
        assert old in text, old
        text = text.replace(old, new)
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture
def logkit() -> SimpleNamespace:
    """Hand-made log helpers: columns(n, seed), write_csv(path, cols, replace), write_map(path, edits)."""
    return SimpleNamespace(columns=log_columns, write_csv=write_csv, write_map=write_map, MAP=MAP,
                           KT=KT, GEAR=GEAR, SIGN=SIGN, RATE=RATE)


@pytest.fixture
def csv_log(tmp_path) -> Path:
    """A valid hand-made CSV log (300 rows at 100 Hz, SI units)."""
    return write_csv(tmp_path / "log.csv", log_columns())


@pytest.fixture
def map_file(tmp_path) -> Path:
    """The column map for `csv_log` (torque from the tau{j} columns)."""
    return write_map(tmp_path / "map.toml")
