"""Twin data and a small baseline for the transfer-learning tests (built once per session)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from pipelines.data.recording import Recording, write_recording
from pipelines.sim import Session, simulate, twin_config
from pipelines.train import train_detector

#: How the fixture's baseline MNN is trained (seed aside).
BASELINE_TRAINING = {"max_epochs": 40, "num_threads": 1, "batch_size": 512}


@dataclass
class TransferData:
    baseline_dir: Path
    source_collisions: list[Path]
    source_pool: list[Path]
    target_upload: list[Path]
    target: list[Recording]
    source_free: list[Path]
    baseline_training: dict = field(default_factory=lambda: dict(BASELINE_TRAINING))


@pytest.fixture(scope="session")
def transfer_data(tmp_path_factory) -> TransferData:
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
    from pipelines.data.recording import read_recording

    return TransferData(baseline, source, pool, target, [read_recording(p) for p in target], source_free)
