"""Who may say what on the plant's Zenoh router: per-unit credentials and the router's access rules.

A plant runs a Zenoh router with user/password authentication and `access_control` (default: deny).
Each unit (and the station driving it) signs in as `unit-{serial}` and may only

- put its upload (manifest, chunks, commit) under `fleet/v1/units/{serial}/uploads/**` and its
  model acks on `fleet/v1/units/{serial}/models/ack`,
- ask its own upload status and model offer, and follow job progress (`fleet/v1/jobs/*/progress`),
- receive what the service says to it (verdicts, offers, progress) and declare its liveliness token.

Only a service principal may offer models, publish progress, answer the chunk-status queryable or
subscribe to every unit. The rules are rendered from the credential store by `router_config`, so a
plant with hundreds of units never edits them by hand; the router reads them when it starts, so a
provisioned or revoked unit takes effect on the router's next restart.

The store (`FLEET_HOME/credentials` by default) is owner-only: the folder 0700, every file 0600,
written atomically. Zenoh's dictionary file holds passwords in clear, so the store and the rendered
router folder belong on the router's host, readable by the account that runs the router alone.
"""

from __future__ import annotations

import json
import re
import secrets
import stat
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fleet.transport import keys
from pipelines.atomic import atomic_write

CREDENTIALS_VERSION: Literal[1] = 1
PRINCIPALS_DIR, CLIENTS_DIR, ROUTER_DIR = "principals", "clients", "router"
ROUTER_FILE, DICTIONARY_FILE = "router.json5", "dictionary.txt"
_USERNAME = re.compile(r"^[A-Za-z0-9_.\-]+$")
_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


class CredentialError(ValueError):
    """A credential store that is missing, readable by others, or asked for something it cannot do."""


class Credential(BaseModel):
    """One principal of the router: a unit (`unit-{serial}`) or a fleet service, with its password."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    schema_version: Literal[1] = CREDENTIALS_VERSION
    username: str = Field(pattern=_USERNAME.pattern, description="Zenoh user name (no ':')")
    role: Literal["unit", "service"]
    serial: str | None = Field(None, description="the unit's serial; None for a service")
    password: str = Field(min_length=16, pattern=r"^[A-Za-z0-9_\-]+$")
    created_at: datetime
    revoked_at: datetime | None = None

    @property
    def active(self) -> bool:
        """True while the credential has not been revoked."""
        return self.revoked_at is None


def unit_username(serial: str) -> str:
    """Return the router user name of unit `serial`: `unit-{serial}` (serials with ':' are refused)."""
    keys.check_chunk(serial, "serial")
    if ":" in serial:
        raise CredentialError(f"serial {serial!r}: a ':' cannot be part of a Zenoh user name")
    return f"unit-{serial}"


# --- owner-only files ---------------------------------------------------------------------------
def _check_private(path: Path) -> None:
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise CredentialError(f"{path} is open to other users (mode {mode:04o}); it must be owner-only "
                              f"(chmod {'700' if path.is_dir() else '600'} {path})")


def _private_dir(path: Path) -> Path:
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    _check_private(path)
    return path


def write_private(path: Path, text: str) -> Path:
    """Write `text` to `path` atomically (tmp + fsync + rename) with mode 0600, in an owner-only folder."""
    _private_dir(path.parent)
    data = text.encode("utf-8")
    return atomic_write(path, lambda fh: fh.write(data), mode=0o600)


def read_private(path: Path) -> str:
    """Read an owner-only file; CredentialError when it or its folder is open to other users."""
    _check_private(path.parent)
    _check_private(path)
    return path.read_text(encoding="utf-8")


# --- the store ----------------------------------------------------------------------------------
class CredentialStore:
    """Credentials of every unit and service, one owner-only JSON file each, plus their client configs."""

    def __init__(self, root: Path) -> None:
        self.root = _private_dir(Path(root).absolute())

    def _file(self, username: str) -> Path:
        return self.root / PRINCIPALS_DIR / f"{username}.json"

    def client_config_path(self, username: str) -> Path:
        """Path of the Zenoh client config (JSON5, 0600) written for `username` when it was provisioned."""
        return self.root / CLIENTS_DIR / f"{username}.json5"

    def get(self, username: str) -> Credential | None:
        """Return the credential of `username`, or None when it was never provisioned."""
        path = self._file(username)
        if not path.exists():
            return None
        try:
            return Credential.model_validate_json(read_private(path))
        except ValidationError as exc:
            raise CredentialError(f"{path}: not a credential of schema version {CREDENTIALS_VERSION}: "
                                  f"{exc.errors()[0]['msg']}") from exc

    def all(self) -> list[Credential]:
        """Return every credential (revoked ones included), sorted by user name."""
        folder = self.root / PRINCIPALS_DIR
        names = sorted(p.stem for p in folder.glob("*.json")) if folder.is_dir() else []
        return [c for c in (self.get(n) for n in names) if c is not None]

    def active(self) -> list[Credential]:
        """Return the credentials the router accepts (not revoked)."""
        return [c for c in self.all() if c.active]

    def provision_unit(self, serial: str, connect: list[str], tls_ca: Path | None = None) -> Credential:
        """Create unit `serial`'s credential and client config; refused while an active one exists."""
        return self._provision(unit_username(serial), "unit", serial, connect, tls_ca)

    def provision_service(self, name: str, connect: list[str], tls_ca: Path | None = None) -> Credential:
        """Create the credential and client config of fleet service `name` (user name `service-{name}`)."""
        keys.check_chunk(name, "service name")
        return self._provision(f"service-{name}", "service", None, connect, tls_ca)

    def revoke_unit(self, serial: str) -> Credential:
        """Revoke unit `serial`: kept on record with its revocation time, dropped from the router's rules."""
        username = unit_username(serial)
        current = self.get(username)
        if current is None:
            raise CredentialError(f"unit {serial} has no credentials to revoke")
        if not current.active:
            return current
        revoked = current.model_copy(update={"revoked_at": datetime.now(UTC)})
        write_private(self._file(username), revoked.model_dump_json(indent=2))
        self.client_config_path(username).unlink(missing_ok=True)
        return revoked

    def _provision(self, username: str, role: Literal["unit", "service"], serial: str | None,
                   connect: list[str], tls_ca: Path | None) -> Credential:
        existing = self.get(username)
        if existing is not None and existing.active:
            raise CredentialError(f"{username} is already provisioned (revoke it first to issue new credentials)")
        cred = Credential(username=username, role=role, serial=serial, password=secrets.token_urlsafe(24),
                          created_at=datetime.now(UTC))
        write_private(self._file(username), cred.model_dump_json(indent=2))
        write_private(self.client_config_path(username),
                      json.dumps(client_config(cred, connect, tls_ca), indent=2) + "\n")
        return cred


# --- rendering: client configs, access rules, the router config -----------------------------------
def client_config(cred: Credential, connect: list[str], tls_ca: Path | None = None) -> dict[str, Any]:
    """Return a Zenoh client config (as a dict) that signs in to the router at `connect` as `cred`."""
    config: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": cred.username, "password": cred.password}}},
    }
    if tls_ca is not None:
        config["transport"]["link"] = {"tls": {"root_ca_certificate": str(Path(tls_ca).absolute())}}
    return config


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


def unit_rules(serial: str) -> list[dict[str, Any]]:
    """Return the allow rules of unit `serial` (everything else is denied by the router's default)."""
    user, unit = unit_username(serial), f"{keys.PREFIX}/units/{serial}"
    progress = f"{keys.PREFIX}/jobs/*/progress"
    return [
        _rule(f"{user}/put", "ingress", ["put"], [f"{unit}/uploads/*/manifest", f"{unit}/uploads/*/chunks/*",
                                                  f"{unit}/uploads/*/commit", keys.model_ack(serial)]),
        _rule(f"{user}/subscribe", "ingress", ["declare_subscriber"], [f"{unit}/**", progress]),
        _rule(f"{user}/query", "ingress", ["query"], [f"{unit}/uploads/*/status", keys.model_offer(serial),
                                                      progress]),
        _rule(f"{user}/receive", "egress", ["put", "reply"], [f"{unit}/uploads/*/verdict",
                                                              f"{unit}/uploads/*/status",
                                                              keys.model_offer(serial), progress]),
        _rule(f"{user}/alive", "ingress", ["liveliness_token"], [keys.alive_unit(serial)]),
        # the router tells a client which subscribers and queryables exist (routing only, no data)
        _rule(f"{user}/routes", "egress", ["declare_subscriber", "declare_queryable"], [f"{keys.PREFIX}/**"]),
    ]


def access_control(credentials: list[Credential]) -> dict[str, Any]:
    """Return the router's `access_control` section for the active `credentials` (default: deny)."""
    active = [c for c in credentials if c.active]
    services = [c.username for c in active if c.role == "service"]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    if services:
        rules += [_rule(f"service/{flow}", flow, _ALL_MESSAGES, [f"{keys.PREFIX}/**"])
                  for flow in ("ingress", "egress")]
        subjects.append({"id": "services", "usernames": services})
        policies.append({"id": "services", "rules": ["service/ingress", "service/egress"], "subjects": ["services"]})
    for cred in (c for c in active if c.role == "unit"):
        own = unit_rules(cred.serial or "")
        rules += own
        subjects.append({"id": cred.username, "usernames": [cred.username]})
        policies.append({"id": cred.username, "rules": [r["id"] for r in own], "subjects": [cred.username]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


@dataclass(frozen=True)
class TlsFiles:
    """The router's TLS files (PEM): the plant CA, the router's certificate and its private key."""

    root_ca: Path
    certificate: Path
    private_key: Path


def router_config(store: CredentialStore, listen: list[str], tls: TlsFiles | None = None) -> dict[str, Any]:
    """Return the router's config: listen endpoints, user/password dictionary, access rules, optional TLS."""
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(store.root / ROUTER_DIR / DICTIONARY_FILE)}}},
        "access_control": access_control(store.all()),
    }
    if tls is not None:
        config["transport"]["link"] = {"tls": {"root_ca_certificate": str(tls.root_ca.absolute()),
                                               "listen_certificate": str(tls.certificate.absolute()),
                                               "listen_private_key": str(tls.private_key.absolute())}}
    return config


def write_router_config(store: CredentialStore, listen: list[str], tls: TlsFiles | None = None) -> Path:
    """Render the router's dictionary and config into `{store}/router/` (0600 each); return the config path."""
    lines = [f"{c.username}:{c.password}\n" for c in store.active()]
    write_private(store.root / ROUTER_DIR / DICTIONARY_FILE, "".join(lines))
    text = "// Rendered by `fleet router render` from the credential store; do not edit by hand.\n"
    return write_private(store.root / ROUTER_DIR / ROUTER_FILE,
                         text + json.dumps(router_config(store, listen, tls), indent=2) + "\n")


def open_router(store: CredentialStore, listen: list[str], tls: TlsFiles | None = None) -> Any:
    """Render the router files and open a router-mode Zenoh session that enforces them (close it to stop)."""
    import zenoh

    return zenoh.open(zenoh.Config.from_file(str(write_router_config(store, listen, tls))))
