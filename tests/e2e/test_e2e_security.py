"""Who may say what, over a real router on 127.0.0.1 with the access rules rendered from the credential store.

Each attack is counted: what was sent, what arrived, what was stored or installed. Every test also sends
the legitimate message the attack imitates and sees it arrive, so a router that dropped everything
would fail them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh
from e2e_helpers import FLEET_SEED, REPO, ServiceProcess, free_endpoint, random_file, write_service_config
from security_helpers import Models, make_certificates

from fleet.agent.app import TwinUnit, UnitAgent
from fleet.agent.uploader import Backoff, Uploader, upload_file
from fleet.service.intake import Intake
from fleet.service.offers import OfferDesk, build_offer
from fleet.station.run import StationRun, run_station
from fleet.transport import keys
from fleet.transport.access import CredentialStore, open_router, unit_username
from fleet.transport.chunks import plan_upload, put_reliable, read_chunk
from fleet.transport.messages import JobProgress, ModelAck
from fleet.transport.session import build_config, open_service_session, open_unit_session

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(120)]
UNIT_A, UNIT_B, UNIT_C = "UR5-A001", "UR5-B002", "UR5-C003"
N = 20
CHUNK = 64 * 1024


@dataclass
class Plant:
    """A router enforcing the store's rules, a service principal and units A and B provisioned."""

    store: CredentialStore
    endpoint: str
    router: zenoh.Session
    sessions: list[zenoh.Session] = field(default_factory=list)

    def restart_router(self) -> None:
        """Close the router and open it again from the store (what applies a provision or a revocation)."""
        self.router.close()
        deadline = time.monotonic() + 10.0
        while True:
            try:
                self.router = open_router(self.store, [self.endpoint])
                return
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def session(self, username: str) -> zenoh.Session:
        """Open a client session signed in with `username`'s provisioned client config."""
        opened = open_unit_session(self.endpoint, self.store.client_config_path(username))
        self.sessions.append(opened)
        return opened


@pytest.fixture
def plant(tmp_path: Path) -> Iterator[Plant]:
    store = CredentialStore(tmp_path / "credentials")
    endpoint = free_endpoint()
    store.provision_service("fleet-service", [endpoint])
    for serial in (UNIT_A, UNIT_B):
        store.provision_unit(serial, [endpoint])
    made = Plant(store, endpoint, open_router(store, [endpoint]))
    yield made
    for opened in reversed(made.sessions):
        opened.close()
    made.router.close()


def _counter(session: zenoh.Session, key_expr: str) -> list[str]:
    seen: list[str] = []
    session.declare_subscriber(key_expr, lambda s: seen.append(str(s.key_expr)))
    return seen


def _until(condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.05)
    return condition()


def _flush(unit: zenoh.Session, service_seen: list[str], serial: str) -> None:
    """Put one allowed ack after the attack and wait for it: the attack's puts, sent before, had their chance."""
    before = len(service_seen)
    put_reliable(unit, keys.model_ack(serial), ModelAck(serial=serial, version=1, sha256="0" * 64,
                                                        installed=False, reason="flush"))
    assert _until(lambda: len(service_seen) > before), "the unit's own allowed put never arrived"


def test_a_unit_cannot_write_under_another_serials_key_space(plant: Plant, tmp_path: Path) -> None:
    service = plant.session("service-fleet-service")
    seen = _counter(service, f"{keys.PREFIX}/**")
    home = tmp_path / "service"
    with Intake(service, home) as intake:
        unit_a = plant.session(unit_username(UNIT_A))
        own = random_file(tmp_path / "own.parquet", 3 * CHUNK + 17, seed=1)
        result = upload_file(unit_a, own, serial=UNIT_A, session_id="s1", robot_model="ur5", chunk_size=CHUNK,
                             timeout_s=30, query_timeout_s=1.0)
        assert result.verdict.accepted, result.verdict
        assert (home / "uploads" / UNIT_A / "s1" / "own.parquet").read_bytes() == own.read_bytes()

        forged = random_file(tmp_path / "forged.parquet", N * CHUNK, seed=2)
        manifest = plan_upload(forged, serial=UNIT_B, session="s1", robot_model="ur5", chunk_size=CHUNK)
        put_reliable(unit_a, keys.upload_manifest(UNIT_B, "s1"), manifest)
        for index in range(N):
            put_reliable(unit_a, keys.upload_chunk(UNIT_B, "s1", index), read_chunk(forged, manifest, index))
        put_reliable(unit_a, keys.upload_commit(UNIT_B, "s1"), manifest)
        answers = list(unit_a.get(keys.upload_status(UNIT_B, "s1"), timeout=1.0))
        _flush(unit_a, seen, UNIT_A)
        arrived = [k for k in seen if f"/units/{UNIT_B}/" in k]
        stored = list((home / "uploads").glob(f"{UNIT_B}/**/*"))
        print(f"forged under {UNIT_B}: {N + 2} puts sent, {len(arrived)} arrived, {len(stored)} files stored, "
              f"{sum(a.ok is not None for a in answers)} status answers")
        assert (arrived, stored, intake.store.get(UNIT_B, "s1")) == ([], [], None)
        assert not any(a.ok is not None for a in answers)


def test_a_router_restart_mid_upload_resumes_byte_identical(plant: Plant, tmp_path: Path) -> None:
    """Applying a provision or a revocation restarts the router: uploads in flight must survive it."""
    service = plant.session("service-fleet-service")
    home = tmp_path / "service"
    src = random_file(tmp_path / "free.parquet", 24 * CHUNK, seed=4)
    manifest = plan_upload(src, serial=UNIT_A, session="s1", robot_model="ur5", chunk_size=CHUNK)
    restarted: list[threading.Thread] = []

    def on_event(kind: str, info: dict) -> None:
        if kind == "chunk" and info["sent"] == 8 and not restarted:
            restarted.append(threading.Thread(target=plant.restart_router))
            restarted[0].start()

    with Intake(service, home):
        unit = plant.session(unit_username(UNIT_A))
        result = Uploader(unit, src, manifest, query_timeout_s=1.0, backoff=Backoff(0.2, 1.0),
                          on_event=on_event).run(timeout_s=60)
    restarted[0].join(10)
    print(f"router restarted after 8 of 24 chunks: {result.verdict.code}, {result.chunks_sent} sent, "
          f"{result.chunks_resent} resent")
    assert result.verdict.accepted
    assert (home / "uploads" / UNIT_A / "s1" / "free.parquet").read_bytes() == src.read_bytes()


def _acks_of(agent: UnitAgent, n: int, timeout_s: float = 10.0) -> list[ModelAck]:
    _until(lambda: len(agent.listener.acks) >= n, timeout_s)
    return list(agent.listener.acks)


def test_a_unit_cannot_offer_a_model_answer_for_the_service_or_forge_progress(plant: Plant, models,
                                                                              tmp_path: Path) -> None:
    service = plant.session("service-fleet-service")
    desk = OfferDesk(service)
    service_offers = _counter(service, keys.ALL_MODEL_OFFERS)
    unit_b = plant.session(unit_username(UNIT_B))
    agent_b = UnitAgent(unit_b, UNIT_B, tmp_path / "b", models.trusted)
    progress_b = _counter(unit_b, keys.job_progress("j1"))
    unit_a = plant.session(unit_username(UNIT_A))
    try:
        artifact, manifest_json = models.offer(UNIT_B, 1)  # a genuinely signed model: only the sender is wrong
        offer = build_offer(UNIT_B, artifact, manifest_json)
        for _ in range(N):
            put_reliable(unit_a, keys.model_offer(UNIT_B), offer)
            put_reliable(unit_a, keys.model_offer(UNIT_A), offer)
            put_reliable(unit_a, keys.job_progress("j1"), JobProgress(job_id="j1", state="published",
                                                                      step="done", fraction=1.0))
        fake_desk = unit_a.declare_queryable(keys.model_offer(UNIT_B),
                                             lambda q: q.reply(keys.model_offer(UNIT_B), offer.to_bytes()))
        fetched = agent_b.listener.fetch(timeout_s=1.0)
        put_reliable(unit_a, keys.model_ack(UNIT_A), ModelAck(serial=UNIT_B, version=1, sha256=offer.sha256,
                                                              installed=True, reason="forged"))
        fake_desk.undeclare()
        _flush(unit_a, _counter(service, keys.ALL_MODEL_ACKS), UNIT_A)
        print(f"unit A: {3 * N} offer/progress puts and 1 fake offer queryable; arrived at the service "
              f"{len(service_offers)}, unit B acks {len(agent_b.listener.acks)}, progress seen by B "
              f"{len(progress_b)}, forged acks recorded {int(desk.last_ack(UNIT_B) is not None)}")
        assert (fetched, agent_b.installer.current(), agent_b.listener.acks) == (None, None, [])
        assert (service_offers, progress_b, desk.last_ack(UNIT_B)) == ([], [], None)

        desk.offer(UNIT_B, artifact, manifest_json)  # the service's own offer arrives and installs
        assert agent_b.wait_for_install(1, 10.0).installed
        assert agent_b.installer.current().version == 1
    finally:
        agent_b.close()
        desk.close()


def _refused(config: zenoh.Config, attempts: int = 3) -> int:
    refused = 0
    for _ in range(attempts):
        try:
            zenoh.open(config).close()
        except zenoh.ZError:
            refused += 1
    return refused


def _with_login(plant: Plant, username: str, user: str, password: str) -> zenoh.Config:
    config = build_config(plant.store.client_config_path(username), connect=[plant.endpoint])
    config.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    config.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return config


def test_wrong_unknown_and_revoked_passwords_are_refused(plant: Plant) -> None:
    user_a = unit_username(UNIT_A)
    password_a = plant.store.get(user_a).password
    wrong = _refused(_with_login(plant, user_a, user_a, password_a[::-1]))
    unknown = _refused(_with_login(plant, user_a, "unit-UR5-Z999", password_a))
    no_login = build_config("client", connect=[plant.endpoint])
    anonymous = _refused(no_login)

    plant.store.provision_unit(UNIT_C, [plant.endpoint])
    plant.restart_router()
    user_c = unit_username(UNIT_C)
    revoked_config = build_config(plant.store.client_config_path(user_c), connect=[plant.endpoint])
    zenoh.open(revoked_config).close()  # provisioned and applied: accepted
    plant.store.revoke_unit(UNIT_C)
    before_restart = 3 - _refused(revoked_config)
    plant.restart_router()
    revoked = _refused(revoked_config)
    print(f"sessions refused of 3 each: wrong password {wrong}, unknown user {unknown}, no credentials "
          f"{anonymous}, revoked {revoked} (accepted until the router restarted: {before_restart})")
    assert (wrong, unknown, anonymous, revoked) == (3, 3, 3, 3)
    assert before_restart == 3, "the router applies a revocation on restart, not before"
    assert not plant.store.client_config_path(user_c).exists()
    assert plant.session(user_a) is not None  # units still provisioned sign in as before


def test_unsigned_or_foreign_signed_offers_are_refused_and_the_model_stays(plant: Plant, models,
                                                                           tmp_path: Path) -> None:
    service = plant.session("service-fleet-service")
    desk = OfferDesk(service)
    agent = UnitAgent(plant.session(unit_username(UNIT_A)), UNIT_A, tmp_path / "a", models.trusted)
    try:
        desk.offer(UNIT_A, *models.offer(UNIT_A, 1))
        assert agent.wait_for_install(1, 10.0).installed
        installed = agent.installer.current()
        artifact, manifest_json = models.offer(UNIT_A, 2)
        unsigned = json.loads(manifest_json)
        unsigned["signature"] = None
        desk.offer(UNIT_A, artifact, json.dumps(unsigned))
        desk.offer(UNIT_A, *models.foreign_offer(UNIT_A, 2))
        acks = _acks_of(agent, 3)
        refusals = [a.reason.split(":")[0] for a in acks[1:]]
        print(f"offers: 1 signed installed, 2 refused ({', '.join(refusals)}); current version "
              f"{agent.installer.current().version}")
        assert [a.installed for a in acks] == [True, False, False]
        assert refusals == ["unsigned", "untrusted_key"]
        assert agent.installer.current() == installed
        assert installed.model_path.read_bytes() == models.offer(UNIT_A, 1)[0]
    finally:
        agent.close()
        desk.close()


def test_fleet_router_run_serves_what_the_station_provisioned(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv("FLEET_ZENOH_ENDPOINT", raising=False)
    endpoint, home = free_endpoint(), tmp_path / "home"
    env = {**os.environ, "PYTHONPATH": str(REPO), "FLEET_HOME": str(home)}

    def fleet(*args: str) -> None:
        subprocess.run([sys.executable, "-m", "fleet.cli", *args], env=env, cwd=REPO, check=True, timeout=60,
                       capture_output=True)

    fleet("station", "provision", "--serial", UNIT_A, "--router", endpoint)
    fleet("router", "provision-service", "--router", endpoint)
    router = subprocess.Popen([sys.executable, "-m", "fleet.cli", "router", "run", "--listen", endpoint], env=env,
                              cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert "ready" in (ready := router.stdout.readline()), ready  # type: ignore[union-attr]
        store = CredentialStore(home / "credentials")
        with open_service_session(None, store.client_config_path("service-fleet-service")) as service, \
                Intake(service, tmp_path / "service"), \
                open_unit_session(None, store.client_config_path(unit_username(UNIT_A))) as unit:
            src = random_file(tmp_path / "free.parquet", 2 * CHUNK + 5, seed=3)
            result = upload_file(unit, src, serial=UNIT_A, session_id="s1", robot_model="ur5", chunk_size=CHUNK,
                                 timeout_s=30, query_timeout_s=1.0)
        assert result.verdict.accepted, result.verdict
        print(f"fleet router run: {ready.strip()}; {UNIT_A} upload {result.verdict.code}")
    finally:
        router.terminate()
        code = router.wait(10)
        router.stdout.close()  # type: ignore[union-attr]
    assert code == 0, "SIGTERM closes the router's session and exits 0"


@pytest.mark.timeout(400)
def test_a_station_run_through_the_plant_router_installs_the_units_model(tiny_fleet, fleet_home,
                                                                         tmp_path: Path) -> None:
    """The whole flow (upload, job progress, offer, ack) fits the rules: service and unit sign in as clients."""
    store, endpoint, serial = CredentialStore(tmp_path / "credentials"), free_endpoint(), "UR5-SEC-1"
    store.provision_service("fleet-service", [endpoint])
    unit = store.provision_unit(serial, [endpoint])
    router = open_router(store, [endpoint])
    config = write_service_config(tiny_fleet, fleet_home,
                                  zenoh_config=str(store.client_config_path("service-fleet-service")))
    service = ServiceProcess(fleet_home, endpoint, "--config", str(config))
    try:
        service.start()
        run = StationRun(unit=TwinUnit(serial, fleet_seed=FLEET_SEED), home=fleet_home, minutes=1.5,
                         verify_minutes=0.3, probe_minutes=0.3, endpoint=endpoint, job_timeout_s=300,
                         zenoh_config=str(store.client_config_path(unit.username)))
        verdict = run_station(run)
    finally:
        service.stop()
        router.close()
    print(f"station through the router: {verdict.outcome} {verdict.reasons}; timings {verdict.timings_s}")
    assert verdict.model is not None and verdict.install is not None, verdict.reasons
    assert (verdict.model.name, verdict.install.version) == (f"unit/{serial}", 1)


def test_over_tls_units_sign_in_and_the_rules_hold(tmp_path: Path) -> None:
    tls, stranger_ca = make_certificates(tmp_path / "plant"), make_certificates(tmp_path / "stranger").root_ca
    endpoint = free_endpoint().replace("tcp/", "tls/")
    store = CredentialStore(tmp_path / "credentials")
    store.provision_service("fleet-service", [endpoint], tls.root_ca)
    cred = store.provision_unit(UNIT_A, [endpoint], tls.root_ca)
    router = open_router(store, [endpoint], tls)
    try:
        with open_unit_session(endpoint, store.client_config_path("service-fleet-service")) as service, \
                open_unit_session(endpoint, store.client_config_path(cred.username)) as unit:
            seen = _counter(service, f"{keys.PREFIX}/**")
            for index in range(N):
                put_reliable(unit, keys.upload_chunk(UNIT_B, "s1", index), b"forged")
            _flush(unit, seen, UNIT_A)
            assert [k for k in seen if UNIT_B in k] == []
        untrusting = build_config(store.client_config_path(cred.username), connect=[endpoint])
        untrusting.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(stranger_ca)))
        refused = _refused(untrusting, attempts=1)
        print(f"tls: {N} forged puts, 0 arrived; a client that does not trust the router's CA refused: {refused}")
        assert refused == 1
    finally:
        router.close()


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> Iterator[Models]:
    made = Models(tmp_path_factory.mktemp("security_models"))
    yield made
    made.registry.close()
    made.foreign.close()
