"""Fixtures for the service tests: a tiny twin fleet (sources, a baseline MNN, one unit's upload) and gates."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

LENIENT_GATES = (Path(__file__).resolve().parents[1] / "lenient_gates.toml").read_text().replace(
    "min_free_motion_minutes = 0.5", "min_free_motion_minutes = 0.4")


@dataclass
class TinyFleet:
    """A baseline detector folder, source collisions the baseline never saw, an upload, and gate files."""

    root: Path
    baseline_dir: Path
    source_collisions: list[Path]
    upload: Path
    lenient_gates: Path
    strict_gates: Path


@pytest.fixture(scope="session")
def tiny_fleet(tmp_path_factory) -> TinyFleet:
    from pipelines.data.recording import write_recording
    from pipelines.sim import Session, simulate, twin_config
    from pipelines.train import train_detector

    root = tmp_path_factory.mktemp("tiny_fleet")
    twin = twin_config("ur5")

    def sim(serial: str, scenario: str, seconds: float, session: str) -> Path:
        rec = simulate(twin, Session(serial, 6, scenario, 2.0, seconds, session=session))
        return write_recording(rec, root / f"{serial}_{scenario}_{session}.parquet")

    train = [sim("SRC-1", "collision_session", 60, "t"), sim("SRC-2", "collision_session", 60, "t"),
             sim("SRC-1", "free_motion", 40, "t")]
    pool = [sim("SRC-1", "collision_session", 45, "pool"), sim("SRC-2", "collision_session", 45, "pool")]
    upload = sim("UR5-T1", "free_motion", 100, "eol")
    baseline = root / "baseline"
    train_detector("mnn", "ver4", train, out_dir=baseline, max_epochs=3, num_threads=1, batch_size=512, seed=0)
    lenient = root / "lenient.toml"
    lenient.write_text(LENIENT_GATES)
    from pipelines.acceptance.gates import DEFAULT_GATES_FILE

    return TinyFleet(root, baseline, pool, upload, lenient, DEFAULT_GATES_FILE)


@pytest.fixture
def fleet_home(tiny_fleet: TinyFleet, tmp_path: Path) -> Path:
    """A FLEET_HOME whose registry has a signing key and the tiny baseline as mnn-ur5@production."""
    return make_fleet_home(tiny_fleet, tmp_path / "home")


@pytest.fixture
def fleet_home_at(tiny_fleet: TinyFleet):
    """Factory: fleet_home_at(home) gives that home's registry a key and the tiny baseline (see fleet_home)."""
    return lambda home: make_fleet_home(tiny_fleet, home)


def make_fleet_home(tiny_fleet: TinyFleet, home: Path) -> Path:
    """Give `home`'s registry (on whatever blob store its config.toml names) a key and the tiny baseline."""
    from fleet.publish import publish_baseline
    from pipelines.data.recording import read_recording
    from pipelines.export import export_detector
    from pipelines.models import load_detector
    from registry.api import Registry

    onnx = tiny_fleet.root / "baseline.onnx"
    if not onnx.exists():
        export_detector(load_detector(tiny_fleet.baseline_dir), onnx, [read_recording(tiny_fleet.upload)],
                        model_version="baseline", threshold=0.99, cf_ms=3, training_data_sha256=[])
    with Registry.open_home(home) as reg:
        reg.keygen(actor="test")
        publish_baseline(reg, onnx, tiny_fleet.baseline_dir, name="mnn-ur5", actor="test", training_data_sha256=[],
                         model_version="baseline", threshold=0.99, alias="production", reason="test baseline")
    return home
