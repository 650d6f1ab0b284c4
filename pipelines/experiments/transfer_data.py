"""The transfer fleet on disk (a `fleet sim fleet` folder) and the target's test set in memory.

`load_fleet(folder)` reads the folder's manifest.json (pipelines.sim.fleet) into typed file entries:
source units with `train` free motion + collision sessions, one target unit with an `upload` of free
motion (its EOL hour) and a `test` set for every unit. `TestUnit` holds one unit's test recordings
and evaluates per-sample collision probabilities with the DD / DF / FPn contract as reference/003
§III does: DD and DF on the collision sessions, FPn per hour on the free-motion recordings, each at
the threshold without CF (t_c = 1 ms, one sample) and with the CF (t_c = 3 ms).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.data.recording import Recording, read_recording
from pipelines.evaluate import RecordingScores, evaluate_many
from pipelines.experiments.results import Metrics, metrics_from_reports
from pipelines.experiments.spec import CF_MS, GRACE_MS, NO_CF_MS
from pipelines.experiments.transfer_results import Evaluated
from pipelines.sim.config import SimConfigError
from pipelines.sim.fleet import read_manifest

__all__ = ["FleetFile", "TestUnit", "TransferDataError", "TransferFleet", "load_fleet"]

FREE = "free_motion"
COLLISION = "collision_session"


class TransferDataError(ValueError):
    """A transfer fleet folder that cannot serve the experiments (no manifest, missing files or roles)."""


@dataclass(frozen=True)
class FleetFile:
    """One recording of the fleet: path, unit, role, split, scenario, tool (kg), part, seconds, sha256."""

    path: Path
    serial: str
    role: str
    split: str
    scenario: str
    tool_kg: float
    part: int
    duration_s: float
    sha256: str


@dataclass(frozen=True)
class TransferFleet:
    """A simulated fleet folder: its manifest and recordings, in the manifest's (time) order."""

    root: Path
    manifest: dict[str, Any]
    files: tuple[FleetFile, ...]

    def select(self, serial: str | None = None, split: str | None = None,
               scenario: str | None = None) -> list[FleetFile]:
        """Return the files matching every given field, in manifest order (per tool, parts in time order)."""
        return [f for f in self.files if (serial is None or f.serial == serial)
                and (split is None or f.split == split) and (scenario is None or f.scenario == scenario)]

    def serials(self, role: str) -> list[str]:
        """Return the serials of the units with `role` ('source', 'target'), in manifest order."""
        return [u["serial"] for u in self.manifest["fleet"]["units"] if u["role"] == role]

    @property
    def twin_config_sha256(self) -> str:
        """Return the sha256 of the twin config every unit of the fleet was drawn from."""
        return str(self.manifest["twin_config_sha256"])

    def unit_summary(self, serial: str) -> dict[str, Any]:
        """Return the drawn parameters of one unit (friction, masses, …) as written in the manifest."""
        return next(u for u in self.manifest["units"] if u["serial"] == serial)

    def minutes(self, serial: str, split: str) -> dict[str, float]:
        """Return the minutes recorded by one unit in one split, per scenario."""
        out: dict[str, float] = {}
        for f in self.select(serial, split):
            out[f.scenario] = round(out.get(f.scenario, 0.0) + f.duration_s / 60.0, 4)
        return out


def _file(root: Path, entry: dict[str, Any]) -> FleetFile:
    return FleetFile(root / entry["path"], entry["serial"], entry["role"], entry["split"], entry["scenario"],
                     float(entry["tool_kg"]), int(entry["part"]), float(entry["duration_s"]), entry["sha256"])


def load_fleet(folder: str | Path) -> TransferFleet:
    """Read a simulated fleet folder (manifest.json + recordings); raise TransferDataError if unusable."""
    root = Path(folder)
    try:
        manifest = read_manifest(root)
    except SimConfigError as exc:
        raise TransferDataError(f"{root}: {exc}; simulate it first with `fleet sim fleet --config … "
                                f"--out {root}`") from None
    files = tuple(_file(root, e) for e in manifest["recordings"])
    missing = [f.path for f in files if not f.path.is_file()]
    if missing:
        raise TransferDataError(f"{root}: {len(missing)} recording(s) listed in the manifest are missing, "
                                f"e.g. {missing[0]}")
    return TransferFleet(root, manifest, files)


def check_transfer_fleet(fleet: TransferFleet, sources_needed: int) -> None:
    """Refuse a fleet without the roles and splits the transfer experiments need, naming what lacks."""
    sources, targets = fleet.serials("source"), fleet.serials("target")
    if len(sources) < sources_needed:
        raise TransferDataError(f"{fleet.root}: {len(sources)} source unit(s); these experiments need "
                                f"{sources_needed}")
    if len(targets) != 1:
        raise TransferDataError(f"{fleet.root}: need exactly one target unit, found {targets}")
    needs = [(s, "train", COLLISION) for s in sources] + [(targets[0], "upload", FREE)]
    needs += [(u, "test", sc) for u in sources + targets for sc in (FREE, COLLISION)]
    for serial, split, scenario in needs:
        if not fleet.select(serial, split, scenario):
            raise TransferDataError(f"{fleet.root}: unit {serial} has no {split!r} {scenario} recordings")


@dataclass
class TestUnit:
    """One unit's test recordings (collision sessions and free motion), held in memory."""

    serial: str
    files: tuple[FleetFile, ...]
    recordings: list[Recording]

    @classmethod
    def load(cls, fleet: TransferFleet, serial: str) -> TestUnit:
        """Read every `test` recording of `serial` (validated, without ground truth)."""
        files = tuple(fleet.select(serial, "test"))
        if not files:
            raise TransferDataError(f"{fleet.root}: unit {serial} has no test recordings")
        return cls(serial, files, [read_recording(f.path) for f in files])

    @property
    def events(self) -> int:
        """Return the number of labelled collision events in the test set."""
        return int(sum(np.count_nonzero(np.diff(r.collision.astype(np.int8), prepend=0) == 1)
                       for r in self.recordings))

    def _parts(self, probabilities: Sequence[np.ndarray], scenario: str) -> list[RecordingScores]:
        return [RecordingScores(p, r.collision, f.tool_kg, r.segment_start)
                for f, r, p in zip(self.files, self.recordings, probabilities, strict=True) if f.scenario == scenario]

    def evaluate(self, probabilities: Sequence[np.ndarray], threshold: float) -> Evaluated:
        """Return DD/DF (collision sessions) and FPn/h (free motion) without and with CF at `threshold`."""
        if len(probabilities) != len(self.recordings):
            raise TransferDataError(f"{len(probabilities)} score arrays for {len(self.recordings)} recordings")
        collisions, free = self._parts(probabilities, COLLISION), self._parts(probabilities, FREE)
        out: dict[str, Any] = {}
        for name, cf_ms in (("raw", NO_CF_MS), ("cf", CF_MS)):
            run = functools.partial(evaluate_many, threshold=threshold, cf_ms=cf_ms, grace_ms=GRACE_MS,
                                    sample_thresholds=())
            events, fp = run(collisions), run(free)
            out[name] = metrics_from_reports(events, fp)
            out[f"{name}_per_tool"] = {kg: metrics_from_reports(events.per_tool[kg], fp.per_tool.get(kg))
                                       for kg in events.per_tool}
        return Evaluated(unit=self.serial, threshold=threshold, **out)


def total(evaluated: Evaluated, cf: bool) -> Metrics:
    """Return the all-tools metrics of an evaluation, with (cf=True) or without the continuous filter."""
    return evaluated.cf if cf else evaluated.raw
