"""Import real controller logs (CSV or Parquet) into recordings, driven by a TOML column map.

A column map (see deploy/import_maps/) names the file's columns for each per-joint signal (a
template such as ``"q{j}"`` with ``{j}`` the joint number, or a list of six names), their units
(rad or deg, s/ms/us/ns), where the motor torque comes from (a torque column, or motor current ×
torque constant × gear ratio × sign per joint), the collision-label and segment-break columns,
and the unit's serial, robot model and tool. The importer sorts and validates time, marks
segment starts (file start, the segment-break column, time gaps), computes τ_MOB with the nominal
model from a URDF (batch momentum observer, restarted at every segment start) and returns a
`Recording` with header source='import' at the file's own rate (no resampling).
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from pipelines.data.recording import (
    N_JOINTS,
    Recording,
    RecordingError,
    RecordingHeader,
    validate_arrays,
    write_recording,
)
from pipelines.dynamics.observer import DEFAULT_GAIN, momentum_observer, observer_gain
from pipelines.dynamics.robot import Tool, file_sha256, load_robot
from pipelines.typed_files import first_error

MAP_FORMAT_VERSION = 1
TIME_SCALE_S = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
ANGLE_SCALE_RAD = {"rad": 1.0, "deg": np.pi / 180.0}
CURRENT_SCALE_A = {"A": 1.0, "mA": 1e-3}
TORQUE_SCALE_NM = {"Nm": 1.0, "mNm": 1e-3}
Six = tuple[float, float, float, float, float, float]


class LogImportError(ValueError):
    """A log file that cannot be imported: missing column, bad value, bad time axis, unreadable file."""


class ImportMapError(LogImportError):
    """A column-map file that is missing, not TOML, or does not follow the map format."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class UnitSection(_Section):
    """Which unit the log comes from and what was on its flange."""

    serial: str = Field(min_length=1)
    robot_model: str = Field(min_length=1)
    tool_mass_kg: float = Field(default=0.0, ge=0)
    tool_com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotor_inertia: Six | None = Field(default=None, description="kg m^2 per joint; None = robot default")
    scenario: str | None = Field(default=None,
                                 description="None: 'collision' if labelled, else 'free_motion'")


class TimeSection(_Section):
    """The time column: name, unit, whether to sort it, the nominal rate and the gap rule."""

    column: str = "t"
    unit: Literal["s", "ms", "us", "ns"] = "s"
    sort: bool = False
    rate_hz: float | None = Field(default=None, gt=0)
    gap_factor: float = Field(default=5.0, gt=1, description="a step > gap_factor periods starts a segment")


class SignalSection(_Section):
    """Per-joint kinematic columns (template with {j} or six names) and their angle unit."""

    joint_base: int = Field(default=1, ge=0)
    angle_unit: Literal["rad", "deg"] = "rad"
    q: str | list[str] = "q{j}"
    dq: str | list[str] = "qdot{j}"
    q_d: str | list[str] = "q_d{j}"
    dq_d: str | list[str] = "qdot_d{j}"


class TorqueSection(_Section):
    """Motor torque: a torque column, or current × torque constant × gear ratio × sign per joint."""

    source: Literal["column", "current"] = "column"
    column: str | list[str] = "tau_m{j}"
    unit: Literal["Nm", "mNm"] = "Nm"
    current: str | list[str] = "cur{j}"
    current_unit: Literal["A", "mA"] = "A"
    torque_constant_nm_per_a: Six | None = None
    gear_ratio: Six | None = None
    sign: Six = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)

    @field_validator("sign")
    @classmethod
    def _unit_signs(cls, value: Six) -> Six:
        if any(s not in (-1.0, 1.0) for s in value):
            raise ValueError(f"signs must be +1 or -1, got {list(value)}")
        return value

    def motor_constant(self) -> np.ndarray:
        """Return k_t · G · sign per joint (Nm per A at the joint side)."""
        if self.torque_constant_nm_per_a is None or self.gear_ratio is None:
            raise ImportMapError("torque.source = 'current' needs torque_constant_nm_per_a and gear_ratio")
        return np.asarray(self.torque_constant_nm_per_a) * np.asarray(self.gear_ratio) * np.asarray(self.sign)


class OptionalColumn(_Section):
    """An optional 0/1 column (collision label, segment break); None = not in the file."""

    column: str | None = None


class ImportMap(_Section):
    """A whole column map: how to read one vendor's log format into a recording."""

    format_version: int
    name: str = "import"
    unit: UnitSection
    observer_gain: float | Six = DEFAULT_GAIN
    time: TimeSection = TimeSection()
    signals: SignalSection = SignalSection()
    torque: TorqueSection = TorqueSection()
    label: OptionalColumn = OptionalColumn()
    segments: OptionalColumn = OptionalColumn()

    @field_validator("format_version")
    @classmethod
    def _known_version(cls, value: int) -> int:
        if value != MAP_FORMAT_VERSION:
            raise ValueError(f"unknown column-map format_version {value}; "
                             f"this build reads {MAP_FORMAT_VERSION}")
        return value

    @field_validator("observer_gain")
    @classmethod
    def _positive_gain(cls, value: float | Six) -> float | Six:
        if np.any(~np.isfinite(value)) or np.any(np.asarray(value) <= 0):
            raise ValueError(f"observer gain (1/s) must be positive and finite, got {value}")
        return value

    def joint_columns(self, spec: str | list[str], what: str) -> list[str]:
        """Return the six column names of one per-joint signal from a {j} template or a list."""
        if isinstance(spec, list):
            if len(spec) != N_JOINTS:
                raise ImportMapError(f"{what}: needs {N_JOINTS} column names, got {len(spec)}")
            return list(spec)
        if "{j}" not in spec:
            raise ImportMapError(f"{what}: template {spec!r} has no '{{j}}' placeholder for the joint number")
        return [spec.replace("{j}", str(j + self.signals.joint_base)) for j in range(N_JOINTS)]


def load_import_map(path: str | Path) -> ImportMap:
    """Read and validate a TOML column map; raise ImportMapError naming the file and the bad key."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ImportMapError(f"{path}: no such column-map file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ImportMapError(f"{path}: not a TOML file ({exc})") from None
    raw.setdefault("name", path.stem)
    try:
        return ImportMap.model_validate(raw)
    except ValidationError as exc:
        where, msg = first_error(exc, "map")
        raise ImportMapError(f"{path}: {where}: {msg}") from None


def read_log_table(path: str | Path) -> pa.Table:
    """Read a CSV (one header row, plain or gzip-compressed) or Parquet log into an Arrow table.

    LogImportError if the file is absent, unreadable or of another format.
    """
    path = Path(path)
    if not path.is_file():
        raise LogImportError(f"{path}: no such log file")
    suffix = _log_suffix(path)
    try:
        if suffix in (".parquet", ".pq"):
            return pq.read_table(path)
        if suffix in (".csv", ".txt", ".csv.gz", ".txt.gz"):
            return pa_csv.read_csv(path)  # Arrow inflates gzip from the file name
    except (OSError, pa.ArrowException) as exc:
        raise LogImportError(f"{path}: cannot read as {suffix[1:]} ({_short(exc)})") from None
    raise LogImportError(f"{path}: unknown log format {suffix!r}; use .csv, .csv.gz or .parquet")


def _log_suffix(path: Path) -> str:
    """The log's format suffix in lower case, keeping a compression suffix with its inner one ('.csv.gz')."""
    suffixes = [s.lower() for s in path.suffixes]
    if len(suffixes) >= 2 and suffixes[-1] == ".gz":
        return "".join(suffixes[-2:])
    return path.suffix.lower()


def _short(exc: Exception) -> str:
    return str(exc).strip().splitlines()[0][:300]


class _Columns:
    """Numeric columns of a log table, checked for presence, dtype and missing values."""

    def __init__(self, table: pa.Table, source: Path) -> None:
        self.table, self.source = table, source

    def require(self, names: list[str]) -> None:
        missing = [n for n in names if n not in self.table.column_names]
        if missing:
            raise LogImportError(f"{self.source}: missing column(s) {', '.join(map(repr, missing))} "
                                 f"(the file has {len(self.table.column_names)} columns)")

    def numeric(self, name: str) -> np.ndarray:
        if self.table.num_rows == 0:
            raise LogImportError(f"{self.source}: no data rows, only a header; a log needs at least 2 samples")
        column = self.table.column(name)
        kind = column.type
        if not (pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_boolean(kind)):
            raise LogImportError(f"{self.source}: column {name!r} is not numeric (type {kind})")
        values = column.to_numpy(zero_copy_only=False).astype(np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            row = int(np.argmax(bad))
            raise LogImportError(f"{self.source}: column {name!r} has a missing or NaN/inf value at data row "
                                 f"{row + 1}")
        return values

    def joints(self, names: list[str]) -> np.ndarray:
        return np.column_stack([self.numeric(n) for n in names])

    def flag(self, name: str) -> np.ndarray:
        values = self.numeric(name)
        odd = ~np.isin(values, (0.0, 1.0))
        if odd.any():
            row = int(np.argmax(odd))
            raise LogImportError(f"{self.source}: column {name!r} must be 0/1, got {values[row]:g} at data "
                                 f"row {row + 1}")
        return values.astype(bool)


def time_order(t_s: np.ndarray, sort: bool, source: Path) -> np.ndarray:
    """Return the row order that makes time strictly increasing; raise on unsorted (unless sort) or ties."""
    steps = np.diff(t_s)
    if np.any(steps < 0) and not sort:
        row = int(np.argmax(steps < 0)) + 1
        raise LogImportError(f"{source}: time is not monotonic at data row {row + 1} "
                             f"(t={t_s[row - 1]:.6f} then {t_s[row]:.6f} s); set time.sort = true in the map")
    order = np.argsort(t_s, kind="stable")
    tied = np.diff(t_s[order]) == 0
    if tied.any():
        k = int(np.argmax(tied))
        raise LogImportError(f"{source}: duplicate time stamp t={t_s[order[k]]:.6f} s at data rows "
                             f"{order[k] + 1} and {order[k + 1] + 1}")
    return order


def nominal_rate_hz(t_s: np.ndarray, declared_hz: float | None, source: Path) -> float:
    """Return the log's sample rate in Hz: the map's, checked against the median time step, or estimated."""
    if len(t_s) < 2:
        raise LogImportError(f"{source}: too short ({len(t_s)} rows) to be a recording")
    measured = 1.0 / float(np.median(np.diff(t_s)))
    if declared_hz is None:
        return float(np.round(measured, 1))
    if abs(measured / declared_hz - 1.0) > 0.05:
        raise LogImportError(f"{source}: the time column runs at {measured:.2f} Hz but the map says "
                             f"time.rate_hz = {declared_hz:g}")
    return float(declared_hz)


def segment_starts(t_s: np.ndarray, rate_hz: float, gap_factor: float,
                   breaks: np.ndarray | None) -> np.ndarray:
    """Return True where the observer restarts: first row, the break column, steps > gap_factor periods."""
    starts = np.zeros(len(t_s), dtype=bool)
    starts[0] = True
    starts[1:] |= np.diff(t_s) > gap_factor / rate_hz
    if breaks is not None:
        starts |= breaks
    return starts


def motor_torque(cols: _Columns, imap: ImportMap) -> np.ndarray:
    """Return τ_m [n, 6] in Nm at the joint: a torque column, or sign · k_t · G · current."""
    spec = imap.torque
    if spec.source == "column":
        names = imap.joint_columns(spec.column, "torque.column")
        return cols.joints(names) * TORQUE_SCALE_NM[spec.unit]
    constant = spec.motor_constant()
    current = cols.joints(imap.joint_columns(spec.current, "torque.current"))
    return current * CURRENT_SCALE_A[spec.current_unit] * constant


def _required_columns(imap: ImportMap) -> list[str]:
    sig, tq = imap.signals, imap.torque
    names = [imap.time.column]
    for what in ("q", "dq", "q_d", "dq_d"):
        names += imap.joint_columns(getattr(sig, what), f"signals.{what}")
    torque_spec = (tq.column, "torque.column") if tq.source == "column" else (tq.current, "torque.current")
    names += imap.joint_columns(*torque_spec)
    names += [c for c in (imap.label.column, imap.segments.column) if c is not None]
    return names


def _log_arrays(cols: _Columns, imap: ImportMap) -> dict[str, np.ndarray]:
    """Read every mapped column in file order, converted to SI (s, rad, rad/s, Nm, bool)."""
    sig = imap.signals
    angle = ANGLE_SCALE_RAD[sig.angle_unit]
    arrays = {"t": cols.numeric(imap.time.column) * TIME_SCALE_S[imap.time.unit]}
    for what in ("q", "dq", "q_d", "dq_d"):
        arrays[what] = cols.joints(imap.joint_columns(getattr(sig, what), f"signals.{what}")) * angle
    arrays["tau_m"] = motor_torque(cols, imap)
    n = len(arrays["t"])
    arrays["collision"] = cols.flag(imap.label.column) if imap.label.column else np.zeros(n, dtype=bool)
    if imap.segments.column:
        arrays["breaks"] = cols.flag(imap.segments.column)
    return arrays


def import_log(path: str | Path, imap: ImportMap, urdf: str | Path, *, serial: str | None = None,
               scenario: str | None = None, progress: Callable[[str], None] | None = None) -> Recording:
    """Import one log file into a `Recording` with τ_MOB computed by the batch momentum observer.

    `urdf` is the nominal model (rotor inertia from the map or the robot default, the map's tool
    attached); `serial`/`scenario` override the map. `progress(stage)` is told each stage.
    """
    path, say = Path(path), progress or (lambda _stage: None)
    say("reading")
    cols = _Columns(read_log_table(path), path)
    cols.require(_required_columns(imap))
    arrays = _log_arrays(cols, imap)
    order = time_order(arrays["t"], imap.time.sort, path)
    arrays = {k: v[order] for k, v in arrays.items()}
    rate_hz = nominal_rate_hz(arrays["t"], imap.time.rate_hz, path)
    starts = segment_starts(arrays["t"], rate_hz, imap.time.gap_factor, arrays.get("breaks"))
    unit = imap.unit
    robot = load_robot(urdf, rotor_inertia=unit.rotor_inertia, tool=Tool(unit.tool_mass_kg, unit.tool_com_m))
    gain = observer_gain(imap.observer_gain)
    say("observer")
    tau_mob = momentum_observer(robot, arrays["q"], arrays["dq"], arrays["tau_m"], 1.0 / rate_hz, gain,
                                starts)
    header = RecordingHeader(
        serial=serial or unit.serial, robot_model=unit.robot_model, urdf_sha256=robot.urdf_sha256,
        tool_mass_kg=unit.tool_mass_kg, tool_com_m=unit.tool_com_m, rate_hz=rate_hz,
        scenario=scenario or unit.scenario or ("collision" if arrays["collision"].any() else "free_motion"),
        source="import", observer_gain=tuple(float(g) for g in gain),
        session=path.name[:len(path.name) - len(_log_suffix(path))],
        extra={"import_file": path.name, "import_sha256": file_sha256(path), "import_map": imap.name,
               "rows_reordered": int(np.count_nonzero(order != np.arange(len(order)))),
               "segments": int(np.count_nonzero(starts))})
    signals = {k: arrays[k].astype(np.float32) for k in ("q", "dq", "q_d", "dq_d", "tau_m")}
    signals["tau_mob"] = tau_mob.astype(np.float32)
    recording = Recording(header, arrays["t"], signals, arrays["collision"], starts)
    try:
        validate_arrays(recording, where=str(path))
    except RecordingError as exc:
        raise LogImportError(str(exc)) from None
    return recording


def import_file(path: str | Path, map_path: str | Path, urdf: str | Path, out: str | Path, *,
                serial: str | None = None, scenario: str | None = None,
                progress: Callable[[str], None] | None = None) -> Recording:
    """Import `path` with the column map at `map_path` and write the recording atomically to `out`."""
    recording = import_log(path, load_import_map(map_path), urdf, serial=serial, scenario=scenario,
                           progress=progress)
    if progress:
        progress("writing")
    write_recording(recording, out)
    return recording
