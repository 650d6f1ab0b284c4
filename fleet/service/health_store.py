"""Unit health figures in the service database: each unit's identified friction, and its verdict.

The `unit_health` table of `service.sqlite` keeps one row per assessed upload; the fleet a new unit
is compared against is the latest row of every other unit of the same robot model.
`assess_and_record` is what the service runs on a validated upload (DESIGN.md §3.6).
"""

from __future__ import annotations

import time
from pathlib import Path

from fleet.service.jobs import open_db
from pipelines.acceptance.health import UnitFriction, UnitHealth, assess_unit_health, identify_joint_friction
from pipelines.data.recording import Recording

_SCHEMA = """
CREATE TABLE IF NOT EXISTS unit_health (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    serial TEXT NOT NULL,
    robot_model TEXT NOT NULL,
    upload_sha256 TEXT,
    friction_json TEXT NOT NULL,
    health_json TEXT,
    at REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS unit_health_by_model ON unit_health (robot_model, serial, id);
"""


class HealthStore:
    """The units' friction and health verdicts in the service database (`db_path`)."""

    def __init__(self, db_path: str | Path) -> None:
        self.conn = open_db(Path(db_path))
        self.conn.executescript(_SCHEMA)

    def close(self) -> None:
        """Close the database connection."""
        self.conn.close()

    def save(self, friction: UnitFriction, health: UnitHealth | None, upload_sha256: str | None = None) -> None:
        """Store one unit's identified friction (and its health verdict when assessed)."""
        self.conn.execute("BEGIN IMMEDIATE")
        self.conn.execute("INSERT INTO unit_health (serial, robot_model, upload_sha256, friction_json, health_json, at)"
                          " VALUES (?, ?, ?, ?, ?, ?)",
                          (friction.serial, friction.robot_model, upload_sha256, friction.model_dump_json(),
                           None if health is None else health.model_dump_json(), time.time()))
        self.conn.execute("COMMIT")

    def fleet(self, robot_model: str, exclude: str | None = None) -> list[UnitFriction]:
        """Return the latest identified friction of every unit of `robot_model` (except `exclude`)."""
        rows = self.conn.execute(
            "SELECT friction_json FROM unit_health WHERE id IN (SELECT MAX(id) FROM unit_health "
            "WHERE robot_model = ? GROUP BY serial) ORDER BY serial", (robot_model,))
        units = [UnitFriction.model_validate_json(r["friction_json"]) for r in rows]
        return [u for u in units if u.serial != exclude]

    def latest(self, serial: str) -> UnitHealth | None:
        """Return the latest health verdict of a unit, None when it has none."""
        row = self.conn.execute("SELECT health_json FROM unit_health WHERE serial = ? AND health_json IS NOT NULL "
                                "ORDER BY id DESC LIMIT 1", (serial,)).fetchone()
        return None if row is None else UnitHealth.model_validate_json(row["health_json"])


def assess_and_record(store: HealthStore, recording: Recording, *, upload_sha256: str | None = None,
                      z_limit: float = 3.5, min_fleet: int = 3) -> UnitHealth:
    """Identify a unit's friction from its upload, compare it with the stored fleet, store both; return the health."""
    friction = identify_joint_friction(recording)
    peers = store.fleet(friction.robot_model, exclude=friction.serial)
    health = assess_unit_health(friction, peers, z_limit=z_limit, min_fleet=min_fleet)
    store.save(friction, health, upload_sha256)
    return health
