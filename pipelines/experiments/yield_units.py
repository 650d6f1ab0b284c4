"""The new units of the first-pass yield experiment: drawn like production units, simulated once, cached.

Each unit is one twin unit of the robot model, drawn from the source units' fleet seed (the same
production spread), fitted with one customer tool, and records what a station records: a 1-hour
free-motion upload, and on another day a second free-motion session (`revisit`: other moves, another
start warmth) that no job ever sees. Units 1..N tune the recipe; units N+1..N+M are held out and are
looked at only to report. One folder per unit, each with its own fleet manifest, so an interrupted run
resumes at the first unit without one.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pipelines.sim.fleet import FleetConfig, FleetSessions, FleetUnit, is_simulated, read_manifest, run_fleet

#: The customer tools of new units, assigned in turn (kg): the baseline's three tools and the paper's
#: unseen 3.3 kg test tool.
UNIT_TOOLS_KG = (0.0, 2.0, 3.3, 5.0)
UPLOAD_MINUTES = 60.0
REVISIT_MINUTES = 15.0
UPLOAD_SPLIT, REVISIT_SPLIT = "upload", "revisit"


@dataclass(frozen=True)
class YieldUnit:
    """One new unit: serial, tool, whether it is held out, and its recordings (time order)."""

    serial: str
    tool_kg: float
    held_out: bool
    upload: tuple[Path, ...]
    revisit: tuple[Path, ...]
    manifest_sha256: str


def unit_serials(robot: str, tuning: int, held_out: int) -> list[tuple[str, float, bool]]:
    """Return (serial, tool, held out) of every unit: tuning units first, then the held-out ones."""
    prefix = f"{robot.upper()}-YLD-"
    return [(f"{prefix}{i + 1:04d}", UNIT_TOOLS_KG[i % len(UNIT_TOOLS_KG)], i >= tuning)
            for i in range(tuning + held_out)]


def unit_fleet_config(robot: str, fleet_seed: int, serial: str, tool_kg: float, twin: dict | None = None,
                      upload_minutes: float = UPLOAD_MINUTES, revisit_minutes: float = REVISIT_MINUTES) -> FleetConfig:
    """Return the one-unit fleet config whose recordings are this unit's upload and revisit session."""
    return FleetConfig(
        fleet_seed=fleet_seed, robot=robot, scale=1.0, max_part_minutes=10.0,
        units=[FleetUnit(serial=serial, role="new")], twin=twin or {},
        sessions=[FleetSessions(split=UPLOAD_SPLIT, scenario="free_motion", roles=["new"], tools_kg=[tool_kg],
                                minutes=upload_minutes),
                  FleetSessions(split=REVISIT_SPLIT, scenario="free_motion", roles=["new"], tools_kg=[tool_kg],
                                minutes=revisit_minutes)])


def _load_unit(folder: Path, serial: str, tool_kg: float, held_out: bool) -> YieldUnit:
    manifest = read_manifest(folder)
    rows = manifest["recordings"]

    def paths(split: str) -> tuple[Path, ...]:
        return tuple(folder / r["path"] for r in sorted((r for r in rows if r["split"] == split),
                                                         key=lambda r: r["part"]))

    digest = hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()
    return YieldUnit(serial, tool_kg, held_out, paths(UPLOAD_SPLIT), paths(REVISIT_SPLIT), digest)


def simulate_units(robot: str, fleet_seed: int, tuning: int, held_out: int, work: Path, workers: int = 2,
                   twin: dict | None = None, log: Callable[[str], None] = print,
                   minutes: tuple[float, float] = (UPLOAD_MINUTES, REVISIT_MINUTES),
                   held_out_flags: tuple[bool, ...] = (False, True)) -> list[YieldUnit]:
    """Simulate every unit whose folder has no current manifest; return the units in order.

    `minutes`: the upload's and the revisit session's lengths; `held_out_flags`: which groups to simulate
    and return (False: the tuning units, True: the held-out ones)."""
    units = []
    for serial, tool, hidden in unit_serials(robot, tuning, held_out):
        if hidden not in held_out_flags:
            continue
        folder = work / "units" / serial
        config = unit_fleet_config(robot, fleet_seed, serial, tool, twin, *minutes)
        if not is_simulated(folder, config):
            log(f"simulating {serial} ({tool:g} kg tool, {minutes[0]:g} + {minutes[1]:g} min)")
            run_fleet(config, folder, workers=workers)
        units.append(_load_unit(folder, serial, tool, hidden))
    return units
