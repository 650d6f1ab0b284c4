"""Fixtures of the feature tests (builders in feature_fixtures.py)."""

from __future__ import annotations

import pytest
from feature_fixtures import coded_recording

from pipelines.data.recording import Recording


@pytest.fixture
def coded() -> Recording:
    """120 samples at 1 kHz, one segment, values 100·k + j."""
    return coded_recording()
