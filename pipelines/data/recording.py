"""Recordings: one unit's 1 kHz joint signals in Parquet, with a versioned JSON header (DESIGN.md §5).

Columns (6 joints each, wide, 0-based: `q_0 … q_5`): t, q, dq (q̇), q_d, dq_d (q̇_d), tau_m (τ_m),
tau_mob (τ_MOB), then `collision` (the collision switch label) and `segment_start` (true where the
observer restarted: file start or a gap). Simulator ground truth lives only in `truth_*` columns,
which no training or gate code reads. The header sits in the Parquet key-value metadata under
`cobot_fleet.recording` and is validated by pydantic.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from pipelines.atomic import atomic_write
from pipelines.typed_files import first_error

SCHEMA_VERSION = 1
SUPPORTED_SCHEMA_VERSIONS = frozenset({1})
HEADER_KEY = b"cobot_fleet.recording"
N_JOINTS = 6
#: Per-joint signal groups in column order.
SIGNALS = ("q", "dq", "q_d", "dq_d", "tau_m", "tau_mob")
SIGNAL_DTYPE = np.float32


class RecordingError(ValueError):
    """A recording file that is missing, damaged or does not follow the recording contract.

    `code` names the class of problem for callers that answer with it (an upload's rejection):
    'bad_schema' (unreadable file, header or columns), 'non_finite', 'time_not_monotonic', 'too_short'.
    """

    def __init__(self, message: str, code: str = "bad_schema") -> None:
        super().__init__(message)
        self.code = code


class RecordingHeader(BaseModel):
    """What a recording is: which unit, which robot model, which tool, which scenario, how it was made."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_version: int = SCHEMA_VERSION
    serial: str = Field(min_length=1)
    robot_model: str = Field(min_length=1, description="robot model name, e.g. 'ur5' or 'm0609'")
    urdf_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    tool_mass_kg: float = Field(ge=0)
    tool_com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate_hz: float = Field(gt=0)
    scenario: str = Field(min_length=1)
    source: Literal["sim", "import"]
    observer_gain: tuple[float, float, float, float, float, float]
    seed: int | None = None
    session: str | None = None
    extra: dict[str, str | int | float | bool | None] = Field(default_factory=dict)

    @field_validator("schema_version")
    @classmethod
    def _known_version(cls, value: int) -> int:
        if value not in SUPPORTED_SCHEMA_VERSIONS:
            raise ValueError(f"unknown recording schema version {value}; this build reads "
                             f"{sorted(SUPPORTED_SCHEMA_VERSIONS)}")
        return value


def signal_columns(signal: str) -> list[str]:
    """Return the six wide column names of one per-joint signal, e.g. q -> q_0 … q_5."""
    return [f"{signal}_{j}" for j in range(N_JOINTS)]


def arrow_schema(truth_columns: tuple[str, ...] = ()) -> pa.Schema:
    """Return the explicit Arrow schema of a recording (truth columns are float32 and optional)."""
    fields = [pa.field("t", pa.float64(), nullable=False)]
    fields += [pa.field(c, pa.float32(), nullable=False) for s in SIGNALS for c in signal_columns(s)]
    fields += [pa.field("collision", pa.bool_(), nullable=False),
               pa.field("segment_start", pa.bool_(), nullable=False)]
    fields += [pa.field(c, pa.float32(), nullable=False) for c in truth_columns]
    return pa.schema(fields)


@dataclass
class Recording:
    """A recording in memory: header plus arrays (t [n] s, signals [n, 6], labels [n] bool)."""

    header: RecordingHeader
    t: np.ndarray
    signals: dict[str, np.ndarray]
    collision: np.ndarray
    segment_start: np.ndarray
    truth: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    def __getattr__(self, name: str) -> np.ndarray:
        signals = self.__dict__.get("signals", {})
        if name in signals:
            return signals[name]
        raise AttributeError(name)

    @property
    def duration_s(self) -> float:
        """Recorded time span in seconds (n / rate)."""
        return len(self.t) / self.header.rate_hz

    def slice(self, start: int, stop: int) -> Recording:
        """Return samples [start, stop) as a new recording; its first sample starts a segment."""
        seg = self.segment_start[start:stop].copy()
        if len(seg):
            seg[0] = True
        return Recording(self.header, self.t[start:stop], {k: v[start:stop] for k, v in self.signals.items()},
                         self.collision[start:stop], seg, {k: v[start:stop] for k, v in self.truth.items()})


def to_table(recording: Recording) -> pa.Table:
    """Convert a recording to an Arrow table with the explicit schema and the header in its metadata."""
    validate_arrays(recording)
    truth_names = tuple(sorted(recording.truth))
    columns: dict[str, np.ndarray] = {"t": np.asarray(recording.t, dtype=np.float64)}
    for s in SIGNALS:
        arr = np.asarray(recording.signals[s], dtype=SIGNAL_DTYPE)
        columns.update({c: arr[:, j] for j, c in enumerate(signal_columns(s))})
    columns["collision"] = np.asarray(recording.collision, dtype=bool)
    columns["segment_start"] = np.asarray(recording.segment_start, dtype=bool)
    columns.update({c: np.asarray(recording.truth[c], dtype=np.float32) for c in truth_names})
    schema = arrow_schema(truth_names).with_metadata({HEADER_KEY: recording.header.model_dump_json().encode()})
    return pa.Table.from_pydict(columns, schema=schema)


def write_recording(recording: Recording, path: str | Path) -> Path:
    """Write a recording atomically (temp file, fsync, rename): readers never see a half-written file."""
    table = to_table(recording)
    return atomic_write(path, lambda fh: pq.write_table(table, fh, compression="zstd", row_group_size=1 << 18))


def read_header(path: str | Path) -> RecordingHeader:
    """Read and validate only the header of a recording file."""
    return _parse_header(_open(Path(path)).schema_arrow.metadata, Path(path))


def read_recording(path: str | Path, with_truth: bool = False) -> Recording:
    """Read a recording and validate it fully; raise RecordingError naming the file and the problem.

    Ground-truth columns are loaded only with `with_truth=True` (benchmarks and twin diagnostics).
    """
    path = Path(path)
    parquet = _open(path)
    header = _parse_header(parquet.schema_arrow.metadata, path)
    _check_schema(parquet.schema_arrow, path)
    truth_names = [n for n in parquet.schema_arrow.names if n.startswith("truth_")]
    wanted = arrow_schema().names + (truth_names if with_truth else [])
    try:
        table = parquet.read(columns=wanted)
    except (OSError, ValueError, pa.ArrowException) as exc:
        raise RecordingError(f"{path}: damaged Parquet data ({exc})") from exc
    recording = _from_table(table, header, truth_names if with_truth else [])
    validate_arrays(recording, where=str(path))
    return recording


def _open(path: Path) -> pq.ParquetFile:
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording file")
    try:
        return pq.ParquetFile(path)
    except (OSError, ValueError, pa.ArrowException) as exc:
        raise RecordingError(f"{path}: not a readable Parquet recording ({exc})") from exc


def _parse_header(metadata: dict[bytes, bytes] | None, path: Path) -> RecordingHeader:
    raw = (metadata or {}).get(HEADER_KEY)
    if raw is None:
        raise RecordingError(f"{path}: no Cobot Fleet recording header (key {HEADER_KEY.decode()!r})")
    try:
        return RecordingHeader.model_validate(json.loads(raw))
    except (ValueError, ValidationError) as exc:
        raise RecordingError(f"{path}: invalid recording header: {_first_error(exc)}") from exc


def _first_error(exc: Exception) -> str:
    if isinstance(exc, ValidationError):
        return ": ".join(first_error(exc, "header"))
    return str(exc)


def _check_schema(schema: pa.Schema, path: Path) -> None:
    for expected in arrow_schema():
        if expected.name not in schema.names:
            raise RecordingError(f"{path}: missing column {expected.name!r}")
        actual = schema.field(expected.name).type
        if actual != expected.type:
            raise RecordingError(f"{path}: column {expected.name!r} has dtype {actual}, expected {expected.type}")


def _from_table(table: pa.Table, header: RecordingHeader, truth_names: list[str]) -> Recording:
    def col(name: str) -> np.ndarray:
        return table.column(name).to_numpy()

    signals = {s: np.column_stack([col(c) for c in signal_columns(s)]) for s in SIGNALS}
    return Recording(header, col("t"), signals, col("collision"), col("segment_start"),
                     {n: col(n) for n in truth_names})


def validate_arrays(recording: Recording, where: str = "recording") -> None:
    """Check shapes, finiteness and time order; raise RecordingError with the first problem found."""
    n = len(recording.t)
    if n < 2:
        raise RecordingError(f"{where}: too short ({n} samples)", code="too_short")
    for s in SIGNALS:
        arr = recording.signals.get(s)
        if arr is None or np.shape(arr) != (n, N_JOINTS):
            raise RecordingError(f"{where}: signal {s!r} must have shape ({n}, 6), got "
                                 f"{None if arr is None else np.shape(arr)}")
        bad = ~np.isfinite(arr)
        if bad.any():
            row, joint = np.argwhere(bad)[0]
            raise RecordingError(f"{where}: {s}_{joint} is NaN/inf at sample {row} (t={recording.t[row]:.4f} s)",
                                 code="non_finite")
    if not np.all(np.isfinite(recording.t)):
        raise RecordingError(f"{where}: time column t has NaN/inf at sample "
                             f"{int(np.argmax(~np.isfinite(recording.t)))}", code="non_finite")
    steps = np.diff(recording.t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise RecordingError(f"{where}: time is not strictly increasing at sample {k} "
                             f"(t={recording.t[k - 1]:.6f} then {recording.t[k]:.6f} s)", code="time_not_monotonic")
    for name in ("collision", "segment_start"):
        if np.shape(getattr(recording, name)) != (n,):
            raise RecordingError(f"{where}: {name} must have shape ({n},)")


def content_hash(recording: Recording) -> str:
    """Return a sha256 over the header and the non-truth arrays: the dataset hash models record."""
    h = hashlib.sha256(recording.header.model_dump_json().encode())
    h.update(np.ascontiguousarray(recording.t, dtype=np.float64).tobytes())
    for s in SIGNALS:
        h.update(np.ascontiguousarray(recording.signals[s], dtype=SIGNAL_DTYPE).tobytes())
    h.update(np.ascontiguousarray(recording.collision, dtype=bool).tobytes())
    h.update(np.ascontiguousarray(recording.segment_start, dtype=bool).tobytes())
    return h.hexdigest()
