"""The fleet service process: intake, model offers and the service's liveliness token on one zenoh session.

    python -m fleet.service.app --home DIR [--endpoint tcp/127.0.0.1:7447]
"""

from __future__ import annotations

import argparse
import logging
import threading
from pathlib import Path

from fleet.service.intake import Intake
from fleet.service.offers import OfferDesk
from fleet.transport import keys
from fleet.transport.session import exit_on_sigterm, open_service_session
from registry.home import resolve_home


def service_root(home: Path) -> Path:
    """Return the service's state folder inside a fleet home (`HOME/service`)."""
    return Path(home) / "service"


def serve_intake(home: Path, *, endpoint: str | None = None, config: str | None = None, name: str = "fleet",
                 stop: threading.Event | None = None) -> None:
    """Run upload intake and the offer desk until `stop` is set (or the process is told to stop)."""
    stop = stop or threading.Event()
    with open_service_session(endpoint, config) as session:
        token = session.liveliness().declare_token(keys.alive_service(name))
        desk = OfferDesk(session)
        with Intake(session, service_root(home)):
            logging.getLogger(__name__).info("fleet service %s ready", name)
            print(f"fleet service {name} ready", flush=True)
            while not stop.wait(0.5):
                pass
        desk.close()
        token.undeclare()


def main(argv: list[str] | None = None) -> None:
    """Command-line entry point of the intake-only service (tests and `fleet service run` use it)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--home", type=Path, default=None)
    parser.add_argument("--endpoint", default=None)
    parser.add_argument("--config", default=None)
    parser.add_argument("--name", default="fleet")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    exit_on_sigterm()
    try:
        serve_intake(resolve_home(args.home), endpoint=args.endpoint, config=args.config, name=args.name)
    except (KeyboardInterrupt, SystemExit):
        pass


if __name__ == "__main__":
    main()
