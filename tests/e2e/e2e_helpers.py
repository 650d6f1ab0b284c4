"""Helpers of the e2e tests: free loopback endpoints, seeded files, a service subprocess to kill."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def free_endpoint() -> str:
    """A tcp/127.0.0.1 endpoint on a port that was free a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def random_file(path: Path, size: int, seed: int) -> Path:
    """Write `size` seeded random bytes to `path`."""
    path.write_bytes(np.random.default_rng(seed).bytes(size))
    return path


class ServiceProcess:
    """`python -m fleet.service.app` in a subprocess that a test can kill (SIGKILL) and start again."""

    def __init__(self, home: Path, endpoint: str, *args: str) -> None:
        self.home, self.endpoint, self.args = home, endpoint, args
        self.proc: subprocess.Popen[str] | None = None
        self.log = home / "service.log"

    def start(self, timeout_s: float = 30.0) -> ServiceProcess:
        env = {**os.environ, "PYTHONPATH": str(REPO), "FLEET_HOME": str(self.home)}
        self.home.mkdir(parents=True, exist_ok=True)
        out = open(self.log, "a")
        self.proc = subprocess.Popen([sys.executable, "-m", "fleet.service.app", "--home", str(self.home),
                                      "--endpoint", self.endpoint, *self.args], cwd=REPO, env=env,
                                     stdout=out, stderr=subprocess.STDOUT, text=True)
        out.close()
        deadline = time.monotonic() + timeout_s
        while "ready" not in self.log.read_text():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"service did not start:\n{self.log.read_text()[-3000:]}")
            time.sleep(0.05)
        return self

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)

    def restart_later(self, delay_s: float) -> threading.Thread:
        thread = threading.Thread(target=lambda: (time.sleep(delay_s), self.start()), daemon=True)
        thread.start()
        return thread


# --- the tiny twin fleet's types and a FLEET_HOME with its baseline --------------------------------
LENIENT_GATES = (Path(__file__).resolve().parents[1] / "lenient_gates.toml").read_text().replace(
    "min_free_motion_minutes = 0.5", "min_free_motion_minutes = 0.4").replace("test-lenient", "e2e-lenient")
FLEET_SEED = 6


@dataclass
class TinyFleet:
    """A baseline detector folder and its ONNX, source collisions it never saw, lenient gates."""

    root: Path
    baseline_dir: Path
    baseline_onnx: Path
    source_collisions: list[Path]
    gates: Path


def make_home(tiny: TinyFleet, home: Path) -> Path:
    from fleet.publish import publish_baseline
    from registry.api import Registry

    with Registry.open_home(home) as reg:
        reg.keygen(actor="test")
        publish_baseline(reg, tiny.baseline_onnx, tiny.baseline_dir, name="mnn-ur5", actor="test",
                         training_data_sha256=[], model_version="baseline", threshold=0.99, alias="production",
                         reason="e2e baseline")
    return home


def write_service_config(tiny: TinyFleet, home: Path, **overrides: object) -> Path:
    """A service config for the tiny fleet: one worker, 1-epoch jobs, a 30 s lease."""
    import tomli_w

    config = {"schema_version": 1, "name": "e2e", "home": str(home), "robot_model": "ur5",
              "baseline_ref": "mnn-ur5@production", "baseline_dir": str(tiny.baseline_dir),
              "source_collisions": [str(p) for p in tiny.source_collisions], "gates": str(tiny.gates),
              "workers": 1, "lease_s": 30.0, "max_attempts": 3,
              "job": {"holdout_minutes": 0.5, "select_minutes": 0.3, "min_train_minutes": 0.5, "max_epochs": 1,
                      "batch_size": 512, "threads": 1, "collision_ratio": 0.025}, **overrides}
    path = home / "service.toml"
    path.write_text(tomli_w.dumps(config))
    return path


# --- a Zenoh router in its own process (deploy/zenoh/router.json5), to kill and start again -----------
_ROUTER = """
import sys, time, zenoh
from fleet.transport.session import build_config
session = zenoh.open(build_config("router", listen=[sys.argv[1]]))
print("router ready", flush=True)
time.sleep(float(sys.argv[2]))
"""


class RouterProcess:
    """A router-mode zenoh session (deploy/zenoh/router.json5) listening on `endpoint`, in a subprocess."""

    def __init__(self, endpoint: str, lifetime_s: float = 300.0) -> None:
        self.endpoint, self.lifetime_s = endpoint, lifetime_s
        self.proc: subprocess.Popen[str] | None = None

    def start(self, timeout_s: float = 20.0) -> RouterProcess:
        self.proc = subprocess.Popen([sys.executable, "-c", _ROUTER, self.endpoint, str(self.lifetime_s)], cwd=REPO,
                                     env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, text=True)
        ready = threading.Event()
        threading.Thread(target=lambda: self.proc.stdout.readline() and ready.set(), daemon=True).start()
        if not ready.wait(timeout_s):
            self.kill()
            raise RuntimeError(f"router on {self.endpoint} did not start in {timeout_s:.0f} s")
        return self

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
