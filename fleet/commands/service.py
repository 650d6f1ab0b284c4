"""`fleet service run`: the fleet service (intake, job queue, worker pool, publication, model offers)."""

from __future__ import annotations

from pathlib import Path

import typer

from fleet.errors import user_errors

service_app = typer.Typer(help="The fleet service: upload intake, fine-tune jobs, publication, model offers.",
                          no_args_is_help=True)


@service_app.callback()
def service_group() -> None:
    """Keep `run` a sub-command (typer collapses a group of one command)."""


@service_app.command("run")
def run_cmd(
    config: Path = typer.Option(Path("deploy/service.toml"), "--config", help="service config (TOML)"),
    home: Path | None = typer.Option(None, "--home", help="fleet state folder (default: FLEET_HOME)"),
    endpoint: str | None = typer.Option(None, "--endpoint",
                                        help="Zenoh endpoint to listen on (default: FLEET_ZENOH_ENDPOINT or "
                                             "tcp/127.0.0.1:7447)"),
) -> None:
    """Serve uploads over Zenoh until stopped (Ctrl-C or SIGTERM); a restart resumes uploads and jobs."""
    import logging

    from fleet.service.app import serve
    from fleet.service.config import ServiceConfigError
    from fleet.transport.session import exit_on_sigterm

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    exit_on_sigterm()
    with user_errors(ServiceConfigError, FileNotFoundError):
        try:
            serve(config, home=home, endpoint=endpoint)
        except KeyboardInterrupt:
            pass
