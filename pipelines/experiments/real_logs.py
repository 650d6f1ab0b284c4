"""The real Doosan M0609 logs of the shared folder, split by whole files, imported and cached.

The split never cuts a file: every sample of one log lands in one split, so no collision, no
warm-up state and no motion of a validation log was seen in training.

- ``train``: ``tool5kg_log1`` … ``tool5kg_log6`` (499 labelled collisions, 5 kg tool) and
  ``joint_free_log3`` (91 s free motion, one joint at a time, same tool);
- ``validation``: ``tool5kg_log7`` … ``tool5kg_log9`` (277 collisions, same tool);
- ``sample``: the no-payload sample (``random_collision_log4``, 18 collisions, and
  ``random_free_log7``), another payload state of the same arm, for a check beyond validation.

The tool logs import with ``m0609_tool5kg.urdf`` (the identified 5.11 kg tool lumped into link 6)
and the sample with ``m0609.urdf``, both through ``deploy/import_maps/doosan_m0609.toml``. Each
imported recording is cached under the sha256 of (log file, map, URDF), so a rerun reuses it.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pipelines.data.importer import import_file, load_import_map
from pipelines.data.recording import Recording, RecordingError, read_recording
from pipelines.dynamics.robot import RobotModel, Tool, file_sha256, load_robot

__all__ = ["REAL_SPLIT", "RealLog", "RealLogsMissing", "import_split", "nominal_robot", "real_logs"]

RealSplit = Literal["train", "validation", "sample"]
TOOL_DIR = "datasets/doosan_m0609_tool5kg"
SAMPLE_DIR = "datasets/doosan_m0609_sample"
DEFAULT_MAP = Path(__file__).resolve().parents[2] / "deploy" / "import_maps" / "doosan_m0609.toml"

#: split -> (folder under the shared folder, URDF in that folder, log files)
REAL_SPLIT: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "train": (TOOL_DIR, "m0609_tool5kg.urdf",
              tuple(f"tool5kg_log{i}.csv.gz" for i in range(1, 7)) + ("joint_free_log3.csv.gz",)),
    "validation": (TOOL_DIR, "m0609_tool5kg.urdf", tuple(f"tool5kg_log{i}.csv.gz" for i in range(7, 10))),
    "sample": (SAMPLE_DIR, "m0609.urdf", ("random_collision_log4.csv", "random_free_log7.csv")),
}


class RealLogsMissing(FileNotFoundError):
    """A real log, or its URDF, is not in the shared folder."""


@dataclass(frozen=True)
class RealLog:
    """One real log file of a split: the CSV, the URDF it imports with, its sha256."""

    split: str
    path: Path
    urdf: Path
    sha256: str


def real_logs(shared_dir: str | Path, split: RealSplit) -> list[RealLog]:
    """The log files of `split` under `shared_dir`, with their hashes; RealLogsMissing if one is absent."""
    if split not in REAL_SPLIT:
        raise ValueError(f"unknown real-log split {split!r}; use one of {sorted(REAL_SPLIT)}")
    folder, urdf_name, names = REAL_SPLIT[split]
    root = Path(shared_dir) / folder
    urdf = root / urdf_name
    missing = [str(p) for p in [urdf, *(root / n for n in names)] if not p.is_file()]
    if missing:
        raise RealLogsMissing(f"real logs of split {split!r} not found: {', '.join(missing)}")
    return [RealLog(split, root / n, urdf, file_sha256(root / n)) for n in names]


def _cache_name(log: RealLog, map_path: Path) -> str:
    key = hashlib.sha256(f"{log.sha256}|{file_sha256(map_path)}|{file_sha256(log.urdf)}".encode()).hexdigest()
    stem = log.path.name.split(".")[0]
    return f"{stem}-{key[:16]}.parquet"


def import_split(shared_dir: str | Path, split: RealSplit, cache_dir: str | Path,
                 map_path: str | Path = DEFAULT_MAP) -> list[Recording]:
    """Import every log of `split` (cached as Parquet recordings under `cache_dir`), in split order."""
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    map_path = Path(map_path)
    recordings = []
    for log in real_logs(shared_dir, split):
        out = cache / _cache_name(log, map_path)
        try:
            recordings.append(read_recording(out))
            continue
        except (OSError, RecordingError):
            pass
        recordings.append(import_file(log.path, map_path, log.urdf, out))
    return recordings


def nominal_robot(shared_dir: str | Path, split: RealSplit, map_path: str | Path = DEFAULT_MAP) -> RobotModel:
    """The nominal model `split` imports with: its URDF, the map's rotor inertia and declared tool."""
    unit = load_import_map(map_path).unit
    urdf = real_logs(shared_dir, split)[0].urdf
    return load_robot(urdf, rotor_inertia=unit.rotor_inertia, tool=Tool(unit.tool_mass_kg, unit.tool_com_m))
