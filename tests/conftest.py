"""Shared test fixtures: the read-only shared folder (real-robot samples, papers), and twin transfer data.

The shared folder is found through the FLEET_SHARED environment variable, else as ../shared
relative to the repository root. Tests that need it skip cleanly when it is absent.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
M0609_SAMPLE = "datasets/doosan_m0609_sample"


def find_shared_dir() -> Path | None:
    """Return the shared folder (FLEET_SHARED or <repo>/../shared) if it exists, else None."""
    configured = os.environ.get("FLEET_SHARED")
    candidate = Path(configured) if configured else REPO_ROOT.parent / "shared"
    return candidate if candidate.is_dir() else None


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The shared folder; skips the test when it is absent."""
    found = find_shared_dir()
    if found is None:
        pytest.skip("shared folder not found (set FLEET_SHARED or place it at ../shared)")
    return found


@pytest.fixture(scope="session")
def m0609_sample(shared_dir: Path) -> Path:
    """The real Doosan M0609 sample folder (CSV logs + URDF); skips the test when it is absent."""
    folder = shared_dir / M0609_SAMPLE
    needed = ("m0609.urdf", "random_collision_log4.csv", "random_free_log7.csv")
    if not all((folder / name).is_file() for name in needed):
        pytest.skip(f"real M0609 sample not found under {folder}")
    return folder


#: How the fixture's baseline MNN is trained (seed aside).
BASELINE_TRAINING = {"max_epochs": 40, "num_threads": 1, "batch_size": 512}


@dataclass
class TransferData:
    """Twin recordings of two source units and a target, and a small baseline MNN trained on the sources."""

    baseline_dir: Path
    source_collisions: list[Path]
    source_pool: list[Path]
    target_upload: list[Path]
    target: list  # list[Recording]
    source_free: list[Path]
    baseline_training: dict = field(default_factory=lambda: dict(BASELINE_TRAINING))


@pytest.fixture(scope="session")
def transfer_data(tmp_path_factory) -> TransferData:
    from pipelines.data.recording import read_recording, write_recording
    from pipelines.sim import Session, simulate, twin_config
    from pipelines.train import train_detector

    root = tmp_path_factory.mktemp("transfer")
    twin = twin_config("ur5")

    def sim(serial: str, scenario: str, tool: float, seconds: float, session: str) -> Path:
        rec = simulate(twin, Session(serial, 3, scenario, tool, seconds, session=session))
        return write_recording(rec, root / f"{serial}_{scenario}_{tool:g}_{session}.parquet")

    # 10 min of collisions on two units and two tools, 4 min of free motion (the baseline is seed 0 of
    # the three MNNs that test_detectors_on_twin.py holds against MOB + friction)
    source = [sim(f"SRC-{1 + i % 2}", "collision_session", (2.0, 0.0)[i // 2], 150, f"a{i}") for i in range(4)]
    source_free = [sim("SRC-1", "free_motion", tool, 120, f"b{i}") for i, tool in enumerate((2.0, 0.0))]
    pool = [sim("SRC-1", "collision_session", 2.0, 150, "pool"), sim("SRC-2", "collision_session", 0.0, 150, "pool")]
    target = [sim("TGT-3", "free_motion", 2.0, 150, "u0"), sim("TGT-3", "free_motion", 0.0, 150, "u1")]
    baseline = root / "baseline"
    train_detector("mnn", "ver4", source + source_free, out_dir=baseline, **BASELINE_TRAINING, seed=0)
    return TransferData(baseline, source, pool, target, [read_recording(p) for p in target], source_free)


@pytest.fixture(scope="session")
def s3_server(tmp_path_factory):
    """A moto S3 server on 127.0.0.1 (one per test session) with a bucket; skips when moto is missing."""
    from s3_server import S3Server, skip_reason

    reason = skip_reason()
    if reason is not None:
        pytest.skip(reason)
    server = S3Server.start(tmp_path_factory.mktemp("s3"))
    yield server
    server.stop()
