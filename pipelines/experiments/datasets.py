"""The paper's data layout (Tables I and II) recorded on one twin unit, at a scale, cached on disk.

Training (Table I, per unit): tools 0 / 2 / 5 kg, 120 min free motion + 70 min collision session
each. Test (Table II): tools 0 / 2 / 3.3 / 5 kg, 15 min free motion + 5 min collisions each (about
60 collisions per tool). ``scale`` multiplies every duration (1.0 = the paper's volumes); no
session is shorter than ``MIN_SESSION_S``. The sessions are planned by the twin's fleet generator
(``pipelines.sim.fleet.plan_fleet``: long sessions in parts that continue one warm-up clock; the
split name is part of every random stream, so no test sample was simulated for training).

Each part is cached as a Parquet recording named by the sha256 of (unit serial, fleet seed,
scenario, tool, duration, split, part, time offset, twin config hash, twin version); a rerun with
the same arguments reuses the files and simulates only what is missing, in a pool of ``jobs``.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

from pipelines.data.recording import Recording, RecordingError, read_header, read_recording
from pipelines.experiments.paper import TABLE_I, TABLE_II
from pipelines.sim.config import SimConfigError, TwinConfig
from pipelines.sim.fleet import FleetConfig, FleetJob, FleetSessions, FleetUnit, plan_fleet
from pipelines.sim.runner import TWIN_VERSION, Session, simulate_to_file

__all__ = [
    "SCENARIO_OF",
    "DatasetFile",
    "ExperimentDataError",
    "TwinDataset",
    "build_dataset",
    "paper_fleet",
]

Split = Literal["train", "test"]
#: Paper scenario -> twin scenario name (pipelines.sim.scenarios).
SCENARIO_OF = {"free_motion": "free_motion", "collision": "collision_session"}
MIN_SESSION_S = 5.0
MAX_PART_MINUTES = 10.0
UNIT_ROLE = "unit"


class ExperimentDataError(ValueError):
    """An experiment dataset that cannot be built (bad scale, unknown robot, bad twin overrides, …)."""


@dataclass(frozen=True)
class DatasetFile:
    """One cached recording of the dataset: where it is and what it holds (split, scenario, tool, s)."""

    path: Path
    split: str
    scenario: str
    tool_kg: float
    duration_s: float
    part: int


@dataclass(frozen=True)
class TwinDataset:
    """The training and test recordings of one twin unit at one scale."""

    robot: str
    serial: str
    fleet_seed: int
    scale: float
    twin_config_sha256: str
    train: tuple[DatasetFile, ...]
    test: tuple[DatasetFile, ...]

    def files(self, split: Split) -> tuple[DatasetFile, ...]:
        """Return the files of one split ('train' or 'test')."""
        return self.train if split == "train" else self.test

    def minutes(self, split: Split) -> dict[str, dict[float, float]]:
        """Return minutes recorded per twin scenario and tool mass (kg) of one split."""
        out: dict[str, dict[float, float]] = {}
        for f in self.files(split):
            per_tool = out.setdefault(f.scenario, {})
            per_tool[f.tool_kg] = round(per_tool.get(f.tool_kg, 0.0) + f.duration_s / 60.0, 6)
        return out

    def load(self, split: Split) -> list[Recording]:
        """Read every recording of a split (validated, without ground truth)."""
        return [read_recording(f.path) for f in self.files(split)]


def _check_scale(scale: float) -> float:
    if isinstance(scale, bool) or not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0):
        raise ExperimentDataError(f"scale must be a number > 0 (1.0 = the paper's volumes), got {scale!r}")
    return float(scale)


def _sessions(split: Split, table: dict[str, dict[float, float]], scale: float) -> list[FleetSessions]:
    floor_min = MIN_SESSION_S / 60.0 / scale  # paper minutes that give MIN_SESSION_S after scaling
    return [FleetSessions(split=split, scenario=SCENARIO_OF[scenario], roles=[UNIT_ROLE], tools_kg=[tool],
                          minutes=max(minutes, floor_min))
            for scenario, per_tool in table.items() for tool, minutes in per_tool.items()]


def paper_fleet(serial: str, fleet_seed: int, scale: float, robot: str = "ur5",
                twin: dict[str, Any] | None = None, unit: str = "unit 1") -> FleetConfig:
    """Return the fleet config of one unit recording Table I (split 'train') and Table II ('test')."""
    scale = _check_scale(scale)
    sessions = _sessions("train", TABLE_I[unit], scale) + _sessions("test", TABLE_II, scale)
    try:
        config = FleetConfig(fleet_seed=int(fleet_seed), robot=robot, scale=scale,
                             max_part_minutes=MAX_PART_MINUTES, sessions=sessions, twin=twin or {},
                             units=[FleetUnit(serial=serial, role=UNIT_ROLE)])
        config.twin_config()
    except (ValueError, SimConfigError) as exc:
        raise ExperimentDataError(f"cannot plan the twin dataset: {exc}") from None
    return config


def cache_key(config: TwinConfig, session: Session) -> str:
    """Return the sha256 naming a session part's recording (session fields + twin config + version)."""
    payload = asdict(session) | {"twin_config_sha256": config.sha256(), "twin_version": TWIN_VERSION}
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def cache_path(root: Path, config: TwinConfig, job: FleetJob) -> Path:
    """Return where a planned recording is cached under `root` (its fleet name + the cache key)."""
    stem = Path(job.relative_path).with_suffix("")
    return Path(root) / "recordings" / f"{stem}-{cache_key(config, job.session)[:16]}.parquet"


def _is_cached(path: Path, config: TwinConfig, session: Session) -> bool:
    if not path.is_file():
        return False
    try:
        header = read_header(path)
    except RecordingError:
        return False
    return (header.serial == session.serial and header.scenario == session.scenario
            and header.extra.get("twin_config_sha256") == config.sha256())


def _simulate_job(job: tuple[dict[str, Any], Session, str]) -> str:
    twin, session, path = job
    return str(simulate_to_file(TwinConfig.model_validate(twin), session, path))


def _run_jobs(jobs: Sequence[tuple[dict[str, Any], Session, str]], workers: int) -> None:
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            _simulate_job(job)
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=context) as pool:
        list(pool.map(_simulate_job, jobs))


def build_dataset(root: str | Path, serial: str, fleet_seed: int, scale: float, robot: str = "ur5",
                  twin: dict[str, Any] | None = None, jobs: int = 2) -> TwinDataset:
    """Record (or reuse from `root`) the Table I training and Table II test sets of one twin unit."""
    fleet = paper_fleet(serial, fleet_seed, scale, robot, twin)
    config = fleet.twin_config()
    files: dict[str, list[DatasetFile]] = {"train": [], "test": []}
    missing = []
    for job in plan_fleet(fleet):
        path = cache_path(Path(root), config, job)
        if not _is_cached(path, config, job.session):
            missing.append((config.model_dump(mode="json"), job.session, str(path)))
        files[job.split].append(DatasetFile(path, job.split, job.session.scenario, job.session.tool_kg,
                                            job.session.duration_s, job.session.part))
    _run_jobs(missing, jobs)
    return TwinDataset(robot, serial, int(fleet_seed), fleet.scale, config.sha256(), tuple(files["train"]),
                       tuple(files["test"]))
