"""Shared test fixtures: where the read-only shared folder (real-robot samples, papers) lives.

The shared folder is found through the FLEET_SHARED environment variable, else as ../shared
relative to the repository root. Tests that need it skip cleanly when it is absent.
"""

from __future__ import annotations

import os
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
