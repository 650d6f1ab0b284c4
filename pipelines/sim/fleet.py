"""A simulated fleet: units of one robot model and the sessions each role records (TOML), run in parallel.

The paper's layout (reference/003 Tables I–II) at scale 1: source units record 120 min of free
motion and 70 min of collisions with tools of 0, 2 and 5 kg (training), the target unit 25 min of
free motion per tool, and every unit 15 min free + 5 min collisions with 0, 2, 3.3 and 5 kg (test).
`scale` multiplies every duration. Long sessions are cut into parts of at most `max_part_minutes`
that continue one warm-up clock. The output folder gets one Parquet recording per part and a
`manifest.json` listing them (written last, atomically: a folder without it is incomplete).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from pipelines.atomic import write_json_atomic
from pipelines.data.recording import read_recording
from pipelines.sim.config import SimConfigError, TwinConfig, twin_config
from pipelines.sim.runner import Session, simulate_to_file
from pipelines.sim.scenarios import SCENARIOS
from pipelines.sim.unit import draw_unit
from pipelines.typed_files import first_error, read_toml

MANIFEST_NAME = "manifest.json"
MANIFEST_SCHEMA = "cobot_fleet.sim_manifest"
MANIFEST_VERSION = 1


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FleetUnit(_Strict):
    """One unit of the fleet: its serial and role ('source', 'target', …)."""

    serial: str = Field(min_length=1, pattern=r"^[A-Za-z0-9._-]+$")
    role: str = Field(min_length=1)


class FleetSessions(_Strict):
    """What the units of some roles record: a scenario with each tool for `minutes` (before scaling)."""

    split: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_-]+$", description="e.g. 'train' or 'test'")
    scenario: str
    roles: list[str] = Field(min_length=1)
    tools_kg: list[float] = Field(min_length=1)
    minutes: float = Field(gt=0)
    program: str | None = Field(None, description="motion program name: every unit runs the same moves")


class FleetConfig(_Strict):
    """A fleet: seed, robot model, units, sessions, a time scale and optional twin overrides."""

    fleet_seed: int
    robot: str = "ur5"
    urdf: str | None = None
    scale: float = Field(1.0, gt=0)
    max_part_minutes: float = Field(10.0, gt=0)
    units: list[FleetUnit] = Field(min_length=1)
    sessions: list[FleetSessions] = Field(min_length=1)
    twin: dict[str, Any] = Field(default_factory=dict, description="overrides of the robot's twin preset")
    label: str | None = Field(None, min_length=1, exclude=True,
                              description="what this fleet is, as experiment tables name it (not part of its content)")

    @model_validator(mode="after")
    def _consistent(self) -> FleetConfig:
        serials = [u.serial for u in self.units]
        if len(set(serials)) != len(serials):
            raise ValueError(f"unit serials must be unique, got {serials}")
        roles = {u.role for u in self.units}
        for s in self.sessions:
            SCENARIOS.get(s.scenario)
            if unknown := set(s.roles) - roles:
                raise ValueError(f"sessions {s.split}/{s.scenario} name roles {sorted(unknown)} no unit has")
            if any(t < 0 for t in s.tools_kg):
                raise ValueError(f"tool masses must be >= 0 kg, got {s.tools_kg}")
        return self

    def twin_config(self) -> TwinConfig:
        """Return the twin config: the robot's preset with this fleet's URDF and overrides."""
        return twin_config(self.robot, self.urdf).with_overrides(self.twin)


def load_fleet_config(path: str | Path) -> FleetConfig:
    """Read a fleet TOML file; raise SimConfigError naming the file and the first problem."""
    path = Path(path)
    raw = read_toml(path, "fleet config", SimConfigError)
    try:
        config = FleetConfig.model_validate(raw)
        config.twin_config()
    except ValidationError as exc:
        where, msg = first_error(exc, "fleet")
        raise SimConfigError(f"{path}: {where}: {msg}") from exc
    except SimConfigError as exc:
        raise SimConfigError(f"{path}: {exc}") from exc
    return config


@dataclass(frozen=True)
class FleetJob:
    """One recording to make: which unit and role, which split/scenario/tool, which part of the session."""

    serial: str
    role: str
    split: str
    session: Session
    relative_path: str


def plan_fleet(config: FleetConfig) -> list[FleetJob]:
    """Return every recording the fleet config asks for, in a stable order."""
    jobs = []
    for unit in config.units:
        for spec in config.sessions:
            if unit.role not in spec.roles:
                continue
            for tool in spec.tools_kg:
                jobs += _session_parts(config, unit, spec, tool)
    paths = [j.relative_path for j in jobs]
    if len(set(paths)) != len(paths):
        duplicate = next(p for p in paths if paths.count(p) > 1)
        raise SimConfigError(
            f"two session entries make the same recording {duplicate}: give them different splits"
        )
    return jobs


def _session_parts(config: FleetConfig, unit: FleetUnit, spec: FleetSessions, tool: float) -> list[FleetJob]:
    total_s = spec.minutes * config.scale * 60.0
    part_s = config.max_part_minutes * 60.0
    parts = max(1, math.ceil(total_s / part_s - 1e-9))
    jobs = []
    for p in range(parts):
        duration = min(part_s, total_s - p * part_s)
        session = Session(
            unit.serial,
            config.fleet_seed,
            spec.scenario,
            tool,
            duration,
            session=spec.split,
            part=p,
            time_offset_s=p * part_s,
            program=spec.program,
        )
        name = f"{unit.serial}/{spec.split}/{spec.scenario}_{tool:g}kg_p{p:02d}.parquet"
        jobs.append(FleetJob(unit.serial, unit.role, spec.split, session, name))
    return jobs


def _run_job(twin: dict[str, Any], job: FleetJob, out_dir: str) -> dict[str, Any]:
    config = TwinConfig.model_validate(twin)
    path = simulate_to_file(config, job.session, Path(out_dir) / job.relative_path)
    return _entry(job, path)


def _entry(job: FleetJob, path: Path) -> dict[str, Any]:
    rec = read_recording(path)
    events = int(np.count_nonzero(np.diff(rec.collision.astype(np.int8)) == 1) + int(rec.collision[0]))
    return {
        "path": job.relative_path,
        "serial": job.serial,
        "role": job.role,
        "split": job.split,
        "scenario": job.session.scenario,
        "tool_kg": job.session.tool_kg,
        "part": job.session.part,
        "duration_s": rec.duration_s,
        "samples": len(rec),
        "collision_events": events,
        "label_fraction": float(rec.collision.mean()),
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
    }


def run_fleet(
    config: FleetConfig,
    out_dir: str | Path,
    workers: int = 1,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> Path:
    """Simulate every job of the fleet into out_dir with `workers` processes; return the manifest path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    twin = config.twin_config()
    jobs = plan_fleet(config)
    entries: list[dict[str, Any]] = []
    if workers <= 1:
        for job in jobs:
            entries.append(_run_job(twin.model_dump(mode="json"), job, str(out_dir)))
            if on_done:
                on_done(entries[-1])
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_run_job, twin.model_dump(mode="json"), job, str(out_dir)) for job in jobs]
            for future in futures:
                entries.append(future.result())
                if on_done:
                    on_done(entries[-1])
    return write_manifest(out_dir, config, twin, entries)


def write_manifest(
    out_dir: Path, config: FleetConfig, twin: TwinConfig, entries: list[dict[str, Any]]
) -> Path:
    """Write manifest.json (fleet config, twin config and hash, units, recordings) atomically."""
    manifest = {
        "schema": MANIFEST_SCHEMA,
        "version": MANIFEST_VERSION,
        "fleet": config.model_dump(mode="json"),
        "twin_config_sha256": twin.sha256(),
        "twin_config": twin.model_dump(mode="json"),
        "units": [
            dict(role=u.role, **draw_unit(twin, u.serial, config.fleet_seed).summary()) for u in config.units
        ],
        "recordings": entries,
    }
    return write_json_atomic(out_dir / MANIFEST_NAME, manifest, indent=1, sort_keys=False)


def is_simulated(out_dir: str | Path, config: FleetConfig) -> bool:
    """Whether out_dir holds a complete simulation of exactly this fleet config (its manifest says so)."""
    out_dir = Path(out_dir)
    return (out_dir / MANIFEST_NAME).is_file() and read_manifest(out_dir)["fleet"] == config.model_dump(mode="json")


def read_manifest(path: str | Path) -> dict[str, Any]:
    """Read a fleet manifest (file or folder); raise SimConfigError if it is missing or not ours."""
    path = Path(path)
    path = path / MANIFEST_NAME if path.is_dir() else path
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SimConfigError(f"{path}: no readable fleet manifest ({exc})") from exc
    if manifest.get("schema") != MANIFEST_SCHEMA or manifest.get("version") != MANIFEST_VERSION:
        raise SimConfigError(f"{path}: not a version-{MANIFEST_VERSION} fleet manifest")
    return manifest
