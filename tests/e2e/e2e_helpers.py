"""Helpers of the e2e tests: free loopback endpoints, seeded files, a service subprocess to kill."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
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
