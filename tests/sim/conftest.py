"""Shared twin fixtures: simulations cached per test session (each costs about 10 µs per sample)."""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import pytest

from pipelines.data.recording import Recording
from pipelines.sim import Session, TwinConfig, simulate, twin_config


@cache
def _cached_simulation(
    robot: str,
    serial: str,
    scenario: str,
    tool_kg: float,
    seconds: float,
    session: str = "0",
    fleet_seed: int = 5,
) -> Recording:
    return simulate(
        twin_config(robot), Session(serial, fleet_seed, scenario, tool_kg, seconds, session=session)
    )


@pytest.fixture(scope="session")
def simulated() -> Callable[..., Recording]:
    """simulated(robot, serial, scenario, tool_kg, seconds, session='0', fleet_seed=5): cached recordings."""
    return _cached_simulation


@pytest.fixture(scope="session")
def ur5() -> TwinConfig:
    """The UR5 preset twin config."""
    return twin_config("ur5")
