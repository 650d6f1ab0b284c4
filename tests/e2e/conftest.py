"""Fixtures for multi-process tests over real zenoh sessions on 127.0.0.1 (bounded waits everywhere)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from e2e_helpers import free_endpoint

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
