"""`fleet router`: the plant's Zenoh router with per-unit credentials and access rules.

    fleet router provision-service --name fleet-service [--router tcp/HOST:7447]
    fleet router render --listen tcp/0.0.0.0:7447        # files for zenohd, or to read
    fleet router run --listen tcp/0.0.0.0:7447           # a router-mode session in this process
    fleet router list

Units are provisioned and revoked at the station (`fleet station provision|revoke --serial SN`); the
router reads the credential store when it starts, so restart it to apply a change.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from fleet.errors import fail, user_errors

router_app = typer.Typer(help="The plant's Zenoh router: user/password sign-in and per-unit access rules.",
                         no_args_is_help=True)

# The options the router's and the station's credential verbs share (typer reads each as metadata).
CREDENTIALS_OPTION = typer.Option(None, "--credentials", help="credential store (default: FLEET_HOME/credentials)")
HOME_OPTION = typer.Option(None, "--home", help="fleet state folder (default: FLEET_HOME)")
LISTEN_OPTION = typer.Option(["tcp/0.0.0.0:7447"], "--listen", help="endpoint(s) the router listens on")
TLS_CA_OPTION = typer.Option(None, "--tls-ca", help="plant CA certificate (PEM)")
TLS_CERT_OPTION = typer.Option(None, "--tls-cert", help="the router's certificate (PEM)")
TLS_KEY_OPTION = typer.Option(None, "--tls-key", help="the router's private key (PEM)")


def open_store(credentials: Path | None, home: Path | None):  # type: ignore[no-untyped-def]
    """Open the credential store at `credentials`, or FLEET_HOME/credentials (created 0700 if missing)."""
    from fleet.transport.access import CredentialError, CredentialStore
    from registry.home import resolve_home

    with user_errors(CredentialError, OSError):
        return CredentialStore(credentials or resolve_home(home) / "credentials")


def router_endpoints(router: list[str] | None) -> list[str]:
    """The router endpoints a client config names: `--router` values, else `default_endpoint()`."""
    from fleet.transport.session import default_endpoint

    return list(router) if router else [default_endpoint()]


def _tls(ca: Path | None, cert: Path | None, key: Path | None):  # type: ignore[no-untyped-def]
    from fleet.transport.access import TlsFiles

    given = [p for p in (ca, cert, key) if p is not None]
    if not given:
        return None
    if len(given) != 3:
        raise fail("--tls-ca, --tls-cert and --tls-key go together (all three PEM files, or none)")
    for path in given:
        if not path.is_file():
            raise fail(f"TLS file {path} not found")
    return TlsFiles(ca, cert, key)  # type: ignore[arg-type]


@router_app.command("provision-service")
def provision_service_cmd(
    name: str = typer.Option("fleet-service", "--name", help="service name (user name service-NAME)"),
    router: list[str] | None = typer.Option(None, "--router", help="router endpoint(s) the service connects to"),
    tls_ca: Path | None = typer.Option(None, "--tls-ca", help="plant CA (PEM) for a tls/ router endpoint"),
    credentials: Path | None = CREDENTIALS_OPTION,
    home: Path | None = HOME_OPTION,
) -> None:
    """Create the fleet service's credentials and its client config (set it as `zenoh_config` in service.toml)."""
    from fleet.transport.access import CredentialError

    store = open_store(credentials, home)
    with user_errors(CredentialError, ValueError):
        cred = store.provision_service(name, router_endpoints(router), tls_ca)
    Console().print(f"{cred.username}: client config {store.client_config_path(cred.username)} (0600); "
                    "restart the router to apply", highlight=False)


@router_app.command("render")
def render_cmd(
    listen: list[str] = LISTEN_OPTION,
    tls_ca: Path | None = TLS_CA_OPTION,
    tls_cert: Path | None = TLS_CERT_OPTION,
    tls_key: Path | None = TLS_KEY_OPTION,
    credentials: Path | None = CREDENTIALS_OPTION,
    home: Path | None = HOME_OPTION,
) -> None:
    """Write the router's config and user/password dictionary (0600) from the credential store."""
    from fleet.transport.access import CredentialError, write_router_config

    store = open_store(credentials, home)
    with user_errors(CredentialError, ValueError):
        path = write_router_config(store, list(listen), _tls(tls_ca, tls_cert, tls_key))
    typer.echo(str(path))


@router_app.command("run")
def run_cmd(
    listen: list[str] = LISTEN_OPTION,
    tls_ca: Path | None = TLS_CA_OPTION,
    tls_cert: Path | None = TLS_CERT_OPTION,
    tls_key: Path | None = TLS_KEY_OPTION,
    credentials: Path | None = CREDENTIALS_OPTION,
    home: Path | None = HOME_OPTION,
) -> None:
    """Run the router, enforcing the store's credentials and rules, until Ctrl-C or SIGTERM."""
    import threading

    from fleet.transport.access import CredentialError, open_router
    from fleet.transport.session import exit_on_sigterm

    store = open_store(credentials, home)
    exit_on_sigterm()
    with user_errors(CredentialError, ValueError):
        session = open_router(store, list(listen), _tls(tls_ca, tls_cert, tls_key))
    active = store.active()
    units = sum(c.role == "unit" for c in active)
    print(f"fleet router ready on {', '.join(listen)}: {units} units, {len(active) - units} services",
          flush=True)
    try:
        threading.Event().wait()
    except (KeyboardInterrupt, SystemExit):
        pass
    finally:
        session.close()


@router_app.command("list")
def list_cmd(
    credentials: Path | None = CREDENTIALS_OPTION,
    home: Path | None = HOME_OPTION,
) -> None:
    """List every principal of the store: user name, role, serial, created and revoked times (no passwords)."""
    from fleet.transport.access import CredentialError

    store = open_store(credentials, home)
    with user_errors(CredentialError):
        for cred in store.all():
            revoked = cred.revoked_at.isoformat(timespec="seconds") if cred.revoked_at else "-"
            typer.echo(f"{cred.username}\t{cred.role}\t{cred.serial or '-'}\t"
                       f"{cred.created_at.isoformat(timespec='seconds')}\trevoked {revoked}")
