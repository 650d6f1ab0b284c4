"""Fixtures of the training tests (builders in train_fixtures.py)."""

from __future__ import annotations

import pytest
from train_fixtures import synthetic_recording

from pipelines.data.recording import Recording


@pytest.fixture
def separable_recording() -> Recording:
    """A 20 s, 1 kHz recording with 12 collisions that a τ_MOB threshold separates."""
    return synthetic_recording()
