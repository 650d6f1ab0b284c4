"""The credential store and the router config rendered from it (no network: see tests/e2e/test_e2e_security.py)."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from fleet.transport.access import (
    CredentialError,
    CredentialStore,
    TlsFiles,
    access_control,
    router_config,
    unit_username,
    write_router_config,
)
from fleet.transport.session import build_config, is_client_config

REPO = Path(__file__).resolve().parents[2]
ROUTER = "tcp/10.0.0.5:7447"


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_provisioning_writes_owner_only_files_atomically(tmp_path: Path) -> None:
    store = CredentialStore(tmp_path / "credentials")
    cred = store.provision_unit("UR5-0001", [ROUTER])
    client = store.client_config_path(cred.username)
    assert (cred.username, cred.role, cred.serial, cred.active) == ("unit-UR5-0001", "unit", "UR5-0001", True)
    assert _mode(store.root) == 0o700
    assert {_mode(p) for p in store.root.rglob("*")} == {0o700, 0o600}
    assert not list(store.root.rglob(".*.tmp"))
    config = json.loads(client.read_text())
    assert config["mode"] == "client" and config["connect"]["endpoints"] == [ROUTER]
    assert config["transport"]["auth"]["usrpwd"] == {"user": "unit-UR5-0001", "password": cred.password}
    assert store.get(cred.username) == cred
    assert is_client_config(client) and not is_client_config(None) and not is_client_config("peer")


def test_passwords_are_random_and_a_second_provision_is_refused(tmp_path: Path) -> None:
    store = CredentialStore(tmp_path / "c")
    a, b = store.provision_unit("UR5-0001", [ROUTER]), store.provision_unit("UR5-0002", [ROUTER])
    assert a.password != b.password and len(a.password) >= 32
    with pytest.raises(CredentialError, match="already provisioned"):
        store.provision_unit("UR5-0001", [ROUTER])
    assert store.get(a.username) == a


def test_a_store_open_to_other_users_is_refused(tmp_path: Path) -> None:
    store = CredentialStore(tmp_path / "c")
    cred = store.provision_unit("UR5-0001", [ROUTER])
    principal = store.root / "principals" / f"{cred.username}.json"
    os.chmod(principal, 0o644)
    with pytest.raises(CredentialError, match=r"mode 0644.*chmod 600"):
        store.get(cred.username)
    os.chmod(principal, 0o600)
    os.chmod(store.root, 0o755)
    with pytest.raises(CredentialError, match=r"mode 0755.*chmod 700"):
        CredentialStore(store.root)


def test_revocation_drops_the_unit_from_dictionary_and_rules_and_keeps_the_record(tmp_path: Path) -> None:
    store = CredentialStore(tmp_path / "c")
    store.provision_service("fleet-service", [ROUTER])
    kept, gone = store.provision_unit("UR5-0001", [ROUTER]), store.provision_unit("UR5-0002", [ROUTER])
    revoked = store.revoke_unit("UR5-0002")
    assert revoked.revoked_at is not None and store.get(gone.username) == revoked
    assert not store.client_config_path(gone.username).exists()
    assert store.revoke_unit("UR5-0002") == revoked  # revoking twice changes nothing
    path = write_router_config(store, ["tcp/127.0.0.1:7447"])
    dictionary = (path.parent / "dictionary.txt").read_text().splitlines()
    assert sorted(dictionary) == sorted([f"service-fleet-service:{store.get('service-fleet-service').password}",
                                         f"{kept.username}:{kept.password}"])
    assert _mode(path) == _mode(path.parent / "dictionary.txt") == 0o600
    assert "UR5-0002" not in path.read_text()
    assert zenoh.Config.from_file(str(path)) is not None  # zenoh itself reads the rendered file
    with pytest.raises(CredentialError, match="no credentials"):
        store.revoke_unit("UR5-0404")
    reissued = store.provision_unit("UR5-0002", [ROUTER])
    assert reissued.active and reissued.password != gone.password


def test_a_units_rules_name_only_its_own_key_space(tmp_path: Path) -> None:
    store = CredentialStore(tmp_path / "c")
    store.provision_service("fleet-service", [ROUTER])
    for serial in ("UR5-0001", "UR5-0002"):
        store.provision_unit(serial, [ROUTER])
    acl = access_control(store.all())
    assert (acl["enabled"], acl["default_permission"]) == (True, "deny")
    rules = {r["id"]: r for r in acl["rules"]}
    policy = next(p for p in acl["policies"] if p["subjects"] == ["unit-UR5-0001"])
    own = [rules[r] for r in policy["rules"]]
    for rule in own:
        for key in rule["key_exprs"]:
            assert "UR5-0002" not in key
            assert key.startswith(("fleet/v1/units/UR5-0001/", "fleet/v1/alive/units/UR5-0001",
                                   "fleet/v1/jobs/*/progress")) or rule["id"].endswith("/routes")
    ingress = {m for r in own if r["flows"] == ["ingress"] for m in r["messages"]}
    assert ingress == {"put", "declare_subscriber", "query", "liveliness_token"}  # no queryable, reply or delete
    puts = next(r for r in own if r["id"].endswith("/put"))["key_exprs"]
    assert "fleet/v1/units/UR5-0001/models/offer" not in puts and "fleet/v1/units/UR5-0001/models/ack" in puts
    assert next(s for s in acl["subjects"] if s["id"] == "services")["usernames"] == ["service-fleet-service"]


def test_serials_that_cannot_be_user_names_are_refused() -> None:
    assert unit_username("UR5-0001") == "unit-UR5-0001"
    with pytest.raises(CredentialError, match="':'"):
        unit_username("UR5:0001")
    with pytest.raises(ValueError, match="not a valid key chunk"):
        unit_username("UR5/0001")


def test_unknown_credential_schema_is_refused(tmp_path: Path) -> None:
    store = CredentialStore(tmp_path / "c")
    cred = store.provision_unit("UR5-0001", [ROUTER])
    path = store.root / "principals" / f"{cred.username}.json"
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, "schema_version": 9}))
    with pytest.raises(CredentialError, match="schema version 1"):
        store.get(cred.username)


def test_tls_paths_go_into_router_and_client_configs(tmp_path: Path) -> None:
    store = CredentialStore(tmp_path / "c")
    tls = TlsFiles(tmp_path / "ca.pem", tmp_path / "router.pem", tmp_path / "router.key")
    cred = store.provision_unit("UR5-0001", ["tls/router.plant:7447"], tls_ca=tls.root_ca)
    link = router_config(store, ["tls/0.0.0.0:7447"], tls)["transport"]["link"]["tls"]
    assert link == {"root_ca_certificate": str(tls.root_ca), "listen_certificate": str(tls.certificate),
                    "listen_private_key": str(tls.private_key)}
    client = json.loads(store.client_config_path(cred.username).read_text())
    assert client["transport"]["link"]["tls"] == {"root_ca_certificate": str(tls.root_ca)}


def test_the_loopback_peer_default_is_unchanged() -> None:
    config = build_config(None, connect=["tcp/127.0.0.1:7447"])
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("access_control/enabled")) is False


def test_station_provision_and_revoke_on_the_command_line(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO), "FLEET_HOME": str(tmp_path / "home")}

    def fleet(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "fleet.cli", *args], env=env, cwd=REPO, text=True,
                              capture_output=True, timeout=60)

    assert fleet("station", "provision", "--serial", "UR5-0007", "--router", ROUTER).returncode == 0
    again = fleet("station", "provision", "--serial", "UR5-0007")
    assert again.returncode == 2 and "already provisioned" in again.stderr
    assert fleet("station", "revoke", "--serial", "UR5-0007").returncode == 0
    listed = fleet("router", "list")
    assert listed.returncode == 0 and "unit-UR5-0007\tunit\tUR5-0007" in listed.stdout
    assert "revoked 20" in listed.stdout
    store = CredentialStore(tmp_path / "home" / "credentials")
    assert store.active() == [] and _mode(store.root) == 0o700


DEPLOY = REPO / "deploy"


def test_every_deploy_zenoh_config_is_one_zenoh_reads() -> None:
    for path in sorted((DEPLOY / "zenoh").glob("*.json5")):
        assert zenoh.Config.from_file(str(path)) is not None, path


def _no_nulls(value: object) -> object:
    """Drop the null fields zenoh fills into a config it read back."""
    if isinstance(value, dict):
        return {k: _no_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_no_nulls(v) for v in value]
    return value


def test_the_plant_router_example_is_what_the_store_renders(tmp_path: Path) -> None:
    example = zenoh.Config.from_file(str(DEPLOY / "zenoh" / "router-plant.example.json5"))
    store = CredentialStore(tmp_path / "c")
    store.provision_service("fleet-service", [ROUTER])
    store.provision_unit("UR5-0001", [ROUTER])
    assert _no_nulls(json.loads(example.get_json("access_control"))) == access_control(store.all())
    tls = zenoh.Config.from_file(str(DEPLOY / "zenoh" / "router-tls.example.json5"))
    assert _no_nulls(json.loads(tls.get_json("access_control"))) == access_control(store.all())
    assert json.loads(tls.get_json("listen/endpoints")) == ["tls/0.0.0.0:7447"]


def test_the_plant_service_config_signs_in_as_a_client() -> None:
    from fleet.service.config import load_service_config

    config = load_service_config(DEPLOY / "service-plant.example.toml")
    assert config.zenoh_config == Path("/var/lib/cobot-fleet/credentials/clients/service-fleet-service.json5")
    assert is_client_config(DEPLOY / "zenoh" / "service-client.example.json5")
    assert is_client_config(DEPLOY / "zenoh" / "unit-client.example.json5")
