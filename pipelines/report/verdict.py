"""The unit verdict: what the EOL station decided about one unit, written to `units/{serial}/verdict.json`.

The station writes one `UnitVerdict` per unit when it is done (accepted, rejected or an error);
`fleet report` reads it, with the fine-tune job folder it names, to build the unit's report. The
file is versioned: a verdict of an unknown schema version is refused with `VerdictError`.
"""

from __future__ import annotations

import json
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pipelines.atomic import write_text_atomic

VERDICT_SCHEMA_VERSION = 1
VERDICT_FILE = "verdict.json"


class VerdictError(ValueError):
    """A verdict file that cannot be read: missing, not JSON, an unknown schema version, bad fields."""


class ModelRef(BaseModel):
    """The registry model the unit was given: name, version, artifact sha256 and its parent baseline."""

    model_config = ConfigDict(extra="forbid")
    name: str
    version: int | str
    sha256: str
    parent: str | None = Field(None, description="the parent baseline, as 'name@version' or 'name:version'")


class InstallRecord(BaseModel):
    """What the unit's agent acknowledged as installed (ModelAck), and when."""

    model_config = ConfigDict(extra="forbid")
    version: int | str
    sha256: str
    acknowledged_at: datetime


class Verification(BaseModel):
    """The station's check of the installed model on the unit itself (free motion and probe impacts)."""

    model_config = ConfigDict(extra="forbid")
    free_motion_s: float = Field(ge=0, description="seconds of free motion replayed through the installed model")
    false_alarms: int = Field(ge=0)
    probe_impacts: int = Field(ge=0, description="impacts from the station's instrumented fixture")
    probe_detected: int = Field(ge=0)


class JointHealth(BaseModel):
    """One joint's identified friction and how far it lies from the fleet (robust z-scores)."""

    model_config = ConfigDict(extra="allow")
    joint: int = Field(ge=1, le=6, description="joint number, 1..6")
    coulomb_nm: float
    viscous_nm_s_per_rad: float
    residual_std_nm: float | None = None
    z_coulomb: float | None = None
    z_viscous: float | None = None
    flagged: bool = False
    reason: str | None = None


class FleetFriction(BaseModel):
    """The fleet's per-joint friction figures the unit is held against (one list entry per fleet unit)."""

    model_config = ConfigDict(extra="allow")
    serials: list[str] = Field(default_factory=list)
    coulomb_nm: list[list[float]] = Field(default_factory=list, description="[unit][joint], Nm")
    viscous_nm_s_per_rad: list[list[float]] = Field(default_factory=list, description="[unit][joint], Nm·s/rad")


class UnitHealth(BaseModel):
    """Unit health at the EOL station (DESIGN.md §3.6): per-joint friction, fleet figures, overall flag."""

    model_config = ConfigDict(extra="allow")
    joints: list[JointHealth]
    fleet: FleetFriction | None = None
    z_limit: float = 3.5
    flagged: bool = False


class UnitVerdict(BaseModel):
    """The station's verdict on one unit (schema 1): outcome, evidence pointers, install and health."""

    model_config = ConfigDict(extra="forbid")
    schema_version: Literal[1] = VERDICT_SCHEMA_VERSION
    serial: str = Field(min_length=1)
    robot_model: str
    tool_kg: float = Field(ge=0)
    station: str
    started_at: datetime
    finished_at: datetime
    outcome: Literal["accepted", "rejected", "error"]
    exit_code: int
    reasons: list[str] = Field(default_factory=list)
    upload_sha256: str | None = None
    job_id: str | None = None
    job_dir: Path | None = Field(None, description="the fine-tune job's --out folder (job.json, report.json, ...)")
    model: ModelRef | None = None
    install: InstallRecord | None = None
    verification: Verification | None = None
    health: UnitHealth | None = None
    timings_s: dict[str, float] = Field(default_factory=dict)


def unit_dir(home: Path, serial: str) -> Path:
    """Return a unit's station results folder, `HOME/units/{serial}` (not created)."""
    if not serial or "/" in serial or serial in (".", ".."):
        raise VerdictError(f"{serial!r} is not a unit serial")
    return Path(home) / "units" / serial


def parse_verdict(data: Any, source: str = "verdict") -> UnitVerdict:
    """Return the UnitVerdict in JSON data; refuse an unknown schema version or bad fields with VerdictError."""
    if not isinstance(data, dict):
        raise VerdictError(f"{source}: a unit verdict is a JSON object, got {type(data).__name__}")
    version = data.get("schema_version")
    if version != VERDICT_SCHEMA_VERSION:
        raise VerdictError(f"{source}: unit verdict schema_version {version!r} is not supported "
                           f"(this version reads {VERDICT_SCHEMA_VERSION})")
    try:
        return UnitVerdict.model_validate(data)
    except ValidationError as exc:
        raise VerdictError(f"{source}: not a valid unit verdict: {exc}") from None


def read_verdict(path: Path) -> UnitVerdict:
    """Read and validate a `verdict.json` written by the station."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise VerdictError(f"{path}: no unit verdict there") from None
    except (OSError, ValueError) as exc:
        raise VerdictError(f"{path}: cannot read the unit verdict: {exc}") from None
    return parse_verdict(data, str(path))


def write_verdict(home: Path, verdict: UnitVerdict) -> Path:
    """Write the verdict atomically to `HOME/units/{serial}/verdict.json`; return the path."""
    path = unit_dir(home, verdict.serial) / VERDICT_FILE
    write_text_atomic(path, verdict.model_dump_json(indent=2) + "\n")
    return path
