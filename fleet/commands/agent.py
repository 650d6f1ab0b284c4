"""`fleet agent run`: the unit's agent: record (twin) or replay, upload, install the model, detect."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from fleet.errors import finite, non_empty

agent_app = typer.Typer(help="The unit's agent: upload free motion, install signed models, run the detector.",
                        no_args_is_help=True)


@agent_app.callback()
def agent_group() -> None:
    """Keep `run` a sub-command (typer collapses a group of one command)."""


@agent_app.command("run")
def run_cmd(
    serial: str = typer.Option(..., "--serial", callback=non_empty, help="the unit's serial number"),
    state: Path = typer.Option(..., "--state", help="the agent's state folder (installed models)"),
    replay: Path | None = typer.Option(None, "--replay", help="stand in for the robot with this recording"),
    minutes: float = typer.Option(60.0, "--minutes", callback=finite(0.0, low_open=True),
                                  help="twin: free-motion program length, minutes"),
    seed: int = typer.Option(7, "--seed", help="twin: fleet seed"),
    robot: str = typer.Option("ur5", "--robot", help="twin: robot model preset"),
    trusted_keys: Path | None = typer.Option(None, "--trusted-keys",
                                             help="PEM file or folder of trusted keys (default: the registry's)"),
    home: Path | None = typer.Option(None, "--home", help="fleet state folder (default: FLEET_HOME)"),
    endpoint: str | None = typer.Option(None, "--endpoint", help="the fleet service's Zenoh endpoint"),
    job_timeout: float = typer.Option(1800.0, "--job-timeout", callback=finite(0.0, low_open=True)),
    zenoh_config: Path | None = typer.Option(None, "--zenoh-config",
                                             help="the unit's client config (its credentials, from `fleet station "
                                                  "provision`); default: a loopback peer"),
) -> None:
    """Upload the unit's free motion, wait for its model, install and ack it, replay it through the detector."""
    import time

    from fleet.agent.app import TwinUnit, UnitAgent, replay_robot
    from fleet.station.follow import follow_job
    from fleet.transport.session import open_unit_session
    from pipelines.data.recording import read_header, read_recording
    from registry.home import resolve_home

    console = Console()
    keys = trusted_keys or resolve_home(home) / "registry" / "keys" / "trusted"
    unit = TwinUnit(serial=serial, fleet_seed=seed, robot=robot)
    path = replay or unit.record("free_motion", minutes, state / "recordings" / "free_motion.parquet")
    robot_model = read_header(path).robot_model
    with open_unit_session(endpoint, zenoh_config) as session:
        agent = UnitAgent(session, serial, state, keys)
        try:
            result = agent.upload(path, session_id=f"agent-{int(time.time())}", robot_model=robot_model)
            console.print(f"upload: {result.verdict.code} ({result.verdict.reason}), "
                          f"{result.chunks_resent} chunks resent", highlight=False)
            if not result.verdict.accepted:
                raise typer.Exit(1)
            shown: set[tuple[str, str]] = set()

            def show(event) -> None:  # type: ignore[no-untyped-def]
                if (event.state, event.step) not in shown:  # the service is also asked every 2 s
                    shown.add((event.state, event.step))
                    console.print(f"  job {event.state} {event.step} {event.fraction:.0%}", highlight=False)

            final = follow_job(session, result.verdict.job_id or "", timeout_s=job_timeout, on_progress=show)
            if final.state != "published" or final.model is None:
                console.print(f"job {final.state}: {'; '.join(final.reasons) or final.message}", highlight=False)
                raise typer.Exit(1)
            ack = agent.wait_for_install(int(final.model["version"]), 120.0)
            console.print(f"install: {ack.reason} (version {ack.version})", highlight=False)
            robot_nominal = replay_robot(path) if replay else unit.nominal_robot()
            alarms = agent.detector(robot_nominal).replay(read_recording(path))
            console.print(f"runtime detector over {path.name}: {int(alarms.sum())} alarm samples", highlight=False)
        finally:
            agent.close()
