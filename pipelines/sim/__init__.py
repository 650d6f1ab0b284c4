"""The digital twin of a cobot unit: physics, scenarios, runner, fleets (DESIGN.md §4)."""

from pipelines.sim.config import SimConfigError, TwinConfig, twin_config
from pipelines.sim.fleet import FleetConfig, load_fleet_config, plan_fleet, read_manifest, run_fleet
from pipelines.sim.runner import Session, simulate, simulate_to_file
from pipelines.sim.scenarios import SCENARIOS
from pipelines.sim.unit import UnitParameters, draw_unit

__all__ = [
    "SCENARIOS",
    "FleetConfig",
    "Session",
    "SimConfigError",
    "TwinConfig",
    "UnitParameters",
    "draw_unit",
    "load_fleet_config",
    "plan_fleet",
    "read_manifest",
    "run_fleet",
    "simulate",
    "simulate_to_file",
    "twin_config",
]
