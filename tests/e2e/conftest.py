"""Fixtures for multi-process tests over real zenoh sessions on 127.0.0.1 (bounded waits everywhere)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from e2e_helpers import FLEET_SEED, LENIENT_GATES, TinyFleet, free_endpoint, make_home

from fleet.service.intake import Intake
from fleet.transport.session import open_service_session, open_unit_session


@pytest.fixture
def endpoint() -> str:
    return free_endpoint()


@pytest.fixture
def service_session(endpoint: str) -> Iterator[object]:
    with open_service_session(endpoint) as session:
        yield session


@pytest.fixture
def intake(service_session: object, tmp_path: Path) -> Iterator[Intake]:
    with Intake(service_session, tmp_path / "home" / "service") as running:  # type: ignore[arg-type]
        yield running


@pytest.fixture
def unit_session(endpoint: str, service_session: object) -> Iterator[object]:
    with open_unit_session(endpoint) as session:
        yield session


@pytest.fixture(scope="session")
def tiny_fleet(tmp_path_factory) -> TinyFleet:
    from pipelines.data.recording import read_recording, write_recording
    from pipelines.export import export_detector
    from pipelines.sim import Session, simulate, twin_config
    from pipelines.train import train_detector

    root = tmp_path_factory.mktemp("e2e_fleet")
    twin = twin_config("ur5")

    def sim(serial: str, scenario: str, seconds: float, session: str) -> Path:
        rec = simulate(twin, Session(serial, FLEET_SEED, scenario, 0.0, seconds, session=session))
        return write_recording(rec, root / f"{serial}_{scenario}_{session}.parquet")

    train = [sim("SRC-1", "collision_session", 60, "t"), sim("SRC-2", "collision_session", 60, "t"),
             sim("SRC-1", "free_motion", 40, "t")]
    pool = [sim("SRC-1", "collision_session", 45, "pool"), sim("SRC-2", "collision_session", 45, "pool")]
    baseline = root / "baseline"
    detector = train_detector("mnn", "ver4", train, out_dir=baseline, max_epochs=3, num_threads=1, batch_size=512,
                              seed=0)
    onnx = export_detector(detector, root / "baseline.onnx", [read_recording(train[2])], model_version="baseline",
                           threshold=0.99, cf_ms=3, training_data_sha256=[])
    gates = root / "lenient.toml"
    gates.write_text(LENIENT_GATES)
    return TinyFleet(root, baseline, onnx, pool, gates)


@pytest.fixture
def fleet_home(tiny_fleet: TinyFleet, tmp_path: Path) -> Path:
    """A FLEET_HOME whose registry has a signing key and the tiny baseline as mnn-ur5@production."""
    return make_home(tiny_fleet, tmp_path / "home")


