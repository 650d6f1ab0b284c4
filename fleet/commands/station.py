"""`fleet station run`: one unit at the EOL station, from free motion to verdict (exit 0 / 1 / 2).

`fleet station provision --serial SN` issues the unit's router credentials (a station step, before the
unit first connects to a plant router); `fleet station revoke --serial SN` withdraws them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console

from fleet.commands.router import CREDENTIALS_OPTION, HOME_OPTION, open_store, router_endpoints
from fleet.errors import fail, finite, non_empty, user_errors

if TYPE_CHECKING:
    from rich.progress import TaskID

station_app = typer.Typer(help="EOL station automation: one unit from start to verdict, unattended.",
                          no_args_is_help=True)


def parse_defect(text: str | None) -> tuple[tuple[int, float, float], ...]:
    """Parse `JOINT:FACTOR` (Coulomb and viscous friction of joint 1..6 times FACTOR) for the twin unit."""
    if not text:
        return ()
    try:
        joint_text, factor_text = text.split(":")
        joint, factor = int(joint_text), float(factor_text)
    except ValueError:
        raise fail(f"--defect {text!r}: expected JOINT:FACTOR, e.g. 2:3.0") from None
    if not 1 <= joint <= 6 or not factor > 0:
        raise fail(f"--defect {text!r}: the joint is 1..6 and the factor positive")
    return ((joint, factor, factor),)


@station_app.callback()
def station_group() -> None:
    """Keep `run` a sub-command (typer collapses a group of one command)."""


@station_app.command("run")
def run_cmd(
    serial: str = typer.Option(..., "--serial", callback=non_empty, help="the unit's serial number"),
    minutes: float = typer.Option(60.0, "--minutes", callback=finite(0.0, low_open=True),
                                  help="free-motion program length, minutes"),
    tool_kg: float = typer.Option(0.0, "--tool-kg", callback=finite(0.0), help="tool at the flange, kg"),
    seed: int = typer.Option(7, "--seed", help="fleet seed (with the serial it defines the twin unit)"),
    robot: str = typer.Option("ur5", "--robot", help="robot model preset"),
    defect: str | None = typer.Option(None, "--defect", help="twin only: JOINT:FACTOR, a defective joint"),
    replay: Path | None = typer.Option(None, "--replay", help="upload this recording instead of the twin's"),
    verify_minutes: float = typer.Option(3.0, "--verify-minutes", callback=finite(0.0, low_open=True)),
    probe_minutes: float = typer.Option(1.0, "--probe-minutes", callback=finite(0.0, low_open=True)),
    job_timeout: float = typer.Option(1800.0, "--job-timeout", callback=finite(0.0, low_open=True),
                                      help="seconds to wait for the fine-tune job"),
    station: str = typer.Option("eol-1", "--station", help="station name in the verdict"),
    home: Path | None = typer.Option(None, "--home", help="fleet state folder (default: FLEET_HOME)"),
    endpoint: str | None = typer.Option(None, "--endpoint", help="the fleet service's Zenoh endpoint"),
    zenoh_config: Path | None = typer.Option(None, "--zenoh-config",
                                             help="the unit's client config (its credentials, from `fleet station "
                                                  "provision`); default: a loopback peer"),
) -> None:
    """Run the station program on a unit, upload, wait for its model, install, verify; write the verdict."""
    from fleet.agent.app import TwinUnit
    from fleet.station.run import StationRun, run_station
    from pipelines.report.verdict import unit_dir
    from registry.home import resolve_home

    console = Console()
    unit = TwinUnit(serial=serial, fleet_seed=seed, robot=robot, tool_kg=tool_kg, defects=parse_defect(defect))
    run = StationRun(unit=unit, home=resolve_home(home), minutes=minutes, verify_minutes=verify_minutes,
                     probe_minutes=probe_minutes, replay=replay, endpoint=endpoint, station=station,
                     job_timeout_s=job_timeout, zenoh_config=str(zenoh_config) if zenoh_config else None)
    with _progress_bar(console, serial) as on_progress:
        run.on_progress = on_progress
        verdict = run_station(run)
    colour = {"accepted": "green", "rejected": "yellow", "error": "red"}[verdict.outcome]
    console.print(f"{serial}: [bold {colour}]{verdict.outcome}[/] (exit {verdict.exit_code}) "
                  f"{'; '.join(verdict.reasons)}", highlight=False)
    console.print(f"  verdict: {unit_dir(run.home, serial) / 'verdict.json'}", highlight=False)
    raise typer.Exit(verdict.exit_code)


@station_app.command("provision")
def provision_cmd(
    serial: str = typer.Option(..., "--serial", callback=non_empty, help="the unit's serial number"),
    router: list[str] | None = typer.Option(None, "--router", help="router endpoint(s) the unit connects to "
                                            "(default: FLEET_ZENOH_ENDPOINT or tcp/127.0.0.1:7447)"),
    tls_ca: Path | None = typer.Option(None, "--tls-ca", help="plant CA (PEM) for a tls/ router endpoint"),
    credentials: Path | None = CREDENTIALS_OPTION,
    home: Path | None = HOME_OPTION,
) -> None:
    """Issue the unit's router credentials and write its client config (0600); restart the router to apply."""
    from fleet.transport.access import CredentialError

    store = open_store(credentials, home)
    with user_errors(CredentialError, ValueError):
        cred = store.provision_unit(serial, router_endpoints(router), tls_ca)
    Console().print(f"{serial}: user {cred.username}, client config {store.client_config_path(cred.username)} "
                    "(0600; give it to the unit as --zenoh-config); restart the router to apply", highlight=False)


@station_app.command("revoke")
def revoke_cmd(
    serial: str = typer.Option(..., "--serial", callback=non_empty, help="the unit's serial number"),
    credentials: Path | None = CREDENTIALS_OPTION,
    home: Path | None = HOME_OPTION,
) -> None:
    """Revoke the unit's router credentials; the router refuses them from its next restart on."""
    from fleet.transport.access import CredentialError

    store = open_store(credentials, home)
    with user_errors(CredentialError, ValueError):
        cred = store.revoke_unit(serial)
    Console().print(f"{serial}: {cred.username} revoked at {cred.revoked_at:%Y-%m-%d %H:%M:%S} UTC; "
                    "restart the router to apply", highlight=False)


class _progress_bar:  # noqa: N801 - used as a context manager like rich's own
    def __init__(self, console: Console, serial: str) -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                                 TimeElapsedColumn(), console=console, transient=False)
        self.serial = serial
        self.task: TaskID | None = None

    def __enter__(self):  # type: ignore[no-untyped-def]
        self.progress.start()
        self.task = self.progress.add_task(f"{self.serial}: station program", total=1.0)
        return self.update

    def update(self, event) -> None:  # type: ignore[no-untyped-def]
        if self.task is None:
            return
        self.progress.update(self.task, completed=event.fraction,
                             description=f"{self.serial}: job {event.state} {event.step}")

    def __exit__(self, *exc: object) -> None:
        self.progress.stop()
