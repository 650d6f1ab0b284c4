"""A local S3-compatible server for tests: moto's standalone server on 127.0.0.1 at a free port.

`S3Server.start(workdir)` runs `moto_server` as a child process, waits (bounded) until it answers,
creates one bucket and writes an owner-only credentials file, so the registry and the service reach
it through their ordinary configuration (`s3://…?endpoint_override=127.0.0.1:PORT&scheme=http`).
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

BUCKET = "cobot-fleet-test"
REGION = "us-east-1"
START_TIMEOUT_S = 30.0


def moto_server_command() -> str | None:
    """Return the `moto_server` executable beside this Python, or on PATH; None when moto[server] is missing."""
    beside = Path(sys.executable).with_name("moto_server")
    return str(beside) if beside.is_file() else shutil.which("moto_server")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _wait_until_listening(port: int, process: subprocess.Popen[bytes], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"moto_server exited with code {process.returncode} before listening on {port}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"moto_server did not listen on 127.0.0.1:{port} within {timeout_s:.0f} s")


@dataclass
class S3Server:
    """A running moto S3 server: its endpoint, its bucket and a credentials file (mode 0600) for it."""

    process: subprocess.Popen[bytes]
    port: int
    credentials_file: Path
    bucket: str = BUCKET

    @classmethod
    def start(cls, workdir: Path) -> S3Server:
        """Start moto_server on 127.0.0.1 at a free port and create the test bucket."""
        command = moto_server_command()
        if command is None:
            raise RuntimeError("moto_server not found: pip install 'moto[server]'")
        port = _free_port()
        process = subprocess.Popen([command, "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)
        try:
            _wait_until_listening(port, process, START_TIMEOUT_S)
            creds = workdir / "s3-credentials.toml"
            creds.write_text('access_key = "fleet-test"\nsecret_key = "fleet-test-secret"\n')
            creds.chmod(0o600)
            server = cls(process, port, creds)
            server._create_bucket()
        except BaseException:
            process.kill()
            process.wait(timeout=10)
            raise
        return server

    @property
    def endpoint(self) -> str:
        """host:port of the server."""
        return f"127.0.0.1:{self.port}"

    def uri(self, prefix: str) -> str:
        """Return an `s3://` URI for `prefix` in the test bucket, with this server as its endpoint."""
        return (f"s3://{self.bucket}/{prefix}?endpoint_override={self.endpoint}&scheme=http&region={REGION}"
                f"&credentials_file={self.credentials_file}")

    def fresh_prefix(self, label: str) -> str:
        """Return a prefix no other test uses (the bucket is shared by the whole test session)."""
        return f"{label}-{uuid.uuid4().hex[:12]}"

    def filesystem(self):  # -> pyarrow.fs.S3FileSystem
        """A pyarrow S3 file system on this server (to look at what the code under test stored)."""
        import pyarrow.fs as pafs

        return pafs.S3FileSystem(access_key="fleet-test", secret_key="fleet-test-secret", region=REGION,
                                 endpoint_override=self.endpoint, scheme="http", allow_bucket_creation=True)

    def _create_bucket(self) -> None:
        self.filesystem().create_dir(self.bucket)

    def stop(self) -> None:
        """Stop the server (terminate, then kill after 10 s)."""
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)


def skip_reason() -> str | None:
    """Why S3 tests cannot run here (None: they can)."""
    if moto_server_command() is None:
        return "moto[server] is not installed (pip install 'moto[server]>=5.0'): no local S3 server to test against"
    return None
