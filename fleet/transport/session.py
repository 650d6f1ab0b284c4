"""Zenoh sessions of the fleet, opened from the JSON5 configs in `deploy/zenoh/`.

The embedded default is a peer on loopback (`peer.json5`): the service listens on one endpoint
(`FLEET_ZENOH_ENDPOINT`, default tcp/127.0.0.1:7447) and every unit or station connects to it. A plant
uses `client.json5` against its routers (or a unit's own client config with its credentials, written by
`fleet station provision`); `fleet router run` runs the plant's router, with its access rules, inside a
Python process (`fleet.transport.access`).
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import zenoh

CONFIG_DIR = Path(__file__).resolve().parents[2] / "deploy" / "zenoh"
ENDPOINT_ENV = "FLEET_ZENOH_ENDPOINT"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def default_endpoint() -> str:
    """Return the service endpoint: `FLEET_ZENOH_ENDPOINT` when set, else tcp/127.0.0.1:7447."""
    return os.environ.get(ENDPOINT_ENV, "").strip() or DEFAULT_ENDPOINT


def config_path(name_or_path: str | Path | None) -> Path:
    """Resolve `peer`, `client`, `router` (files in deploy/zenoh) or a path to a JSON5 config file."""
    if name_or_path is None:
        return CONFIG_DIR / "peer.json5"
    candidate = Path(name_or_path)
    if candidate.suffix == "" and (CONFIG_DIR / f"{candidate}.json5").is_file():
        return CONFIG_DIR / f"{candidate}.json5"
    if not candidate.is_file():
        raise FileNotFoundError(f"zenoh config {name_or_path!r} not found (try peer, client, router or a path)")
    return candidate


def build_config(config: str | Path | None = None, *, listen: list[str] | None = None,
                 connect: list[str] | None = None, overrides: dict[str, Any] | None = None) -> zenoh.Config:
    """Load a zenoh Config from a JSON5 file, then set listen / connect endpoints and any other overrides."""
    cfg = zenoh.Config.from_file(str(config_path(config)))
    if listen is not None:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    if connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    for key, value in (overrides or {}).items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


def open_session(config: str | Path | None = None, *, listen: list[str] | None = None,
                 connect: list[str] | None = None, overrides: dict[str, Any] | None = None) -> zenoh.Session:
    """Open a zenoh session (close it, or use it as a context manager: an unclosed session hangs exit)."""
    return zenoh.open(build_config(config, listen=listen, connect=connect, overrides=overrides))


def is_client_config(config: str | Path | None) -> bool:
    """True when the JSON5 config's mode is `client` (a plant session that signs in to a router)."""
    if config is None:
        return False
    return json.loads(zenoh.Config.from_file(str(config_path(config))).get_json("mode")) == "client"


def _router_endpoints(endpoint: str | None) -> list[str] | None:
    """A client's routers: `endpoint`, else `FLEET_ZENOH_ENDPOINT`, else None (the config file's own)."""
    explicit = endpoint or os.environ.get(ENDPOINT_ENV, "").strip()
    return [explicit] if explicit else None


def open_service_session(endpoint: str | None = None, config: str | Path | None = None) -> zenoh.Session:
    """Open the service's session: a peer listening on `endpoint` (default: `default_endpoint()`), or, with a
    client config, a client of the plant's router at `endpoint` (default: the config's connect endpoints)."""
    if is_client_config(config):
        return open_session(config, connect=_router_endpoints(endpoint))
    return open_session(config, listen=[endpoint or default_endpoint()])


def open_unit_session(endpoint: str | None = None, config: str | Path | None = None) -> zenoh.Session:
    """Open a unit's or station's session: a peer connecting to the service's `endpoint`, or, with a client
    config (its credentials), a client of the plant's router at `endpoint` (default: the config's)."""
    if is_client_config(config):
        return open_session(config, connect=_router_endpoints(endpoint), listen=[])
    return open_session(config, connect=[endpoint or default_endpoint()], listen=[])


def exit_on_sigterm() -> None:
    """Turn SIGTERM into SystemExit so `with session:` blocks close their zenoh session on the way out."""
    def _raise(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _raise)
