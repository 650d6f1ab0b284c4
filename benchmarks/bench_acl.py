"""What the plant router's sign-in and access rules cost the upload intake (loopback, one process).

    python benchmarks/bench_acl.py [--units 20] [--mib 4]

Two runs in the same process, each over a router-mode session on 127.0.0.1 with the service's intake as
a client and every unit as a client uploading its own file at once: (1) the baseline, a router without
authentication or access control; (2) the plant router rendered by `fleet.transport.access` (user/password
for every unit, per-unit rules, default deny). Prints MB/s of each and their ratio; every file is checked
byte-identical (sha256) at the service.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from fleet.agent.uploader import upload_file
from fleet.service.intake import Intake
from fleet.transport.access import CredentialStore, open_router, unit_username
from fleet.transport.session import build_config, open_unit_session

CHUNK = 1024 * 1024


def free_endpoint() -> str:
    """A tcp/127.0.0.1 endpoint on a port that was free a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def plain_router(endpoint: str) -> zenoh.Session:
    """A router-mode session with no authentication and no access control (the baseline)."""
    config = build_config("router", listen=[endpoint])
    return zenoh.open(config)


def run(root: Path, files: list[Path], serials: list[str], *, secured: bool) -> float:
    """Upload every file at once through a router; return MB/s over the whole batch (sha256 checked)."""
    endpoint = free_endpoint()
    store = CredentialStore(root / "credentials")
    if secured:
        store.provision_service("bench", [endpoint])
        for serial in serials:
            store.provision_unit(serial, [endpoint])
    router = open_router(store, [endpoint]) if secured else plain_router(endpoint)

    def config(user: str) -> str | Path:
        return store.client_config_path(user) if secured else "client"

    home = root / "service"
    sessions = [open_unit_session(endpoint, config(unit_username(s))) for s in serials]
    try:
        with open_unit_session(endpoint, config("service-bench")) as service, Intake(service, home):
            time.sleep(0.5)
            started = time.perf_counter()
            threads = [threading.Thread(target=upload_file, args=(sess, f), kwargs={
                "serial": s, "session_id": "b", "robot_model": "ur5", "chunk_size": CHUNK, "timeout_s": 300})
                for sess, f, s in zip(sessions, files, serials, strict=True)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            elapsed = time.perf_counter() - started
    finally:
        for sess in sessions:
            sess.close()
        router.close()
    for f, s in zip(files, serials, strict=True):
        held = home / "uploads" / s / "b" / f.name
        assert hashlib.sha256(held.read_bytes()).digest() == hashlib.sha256(f.read_bytes()).digest(), s
    return sum(f.stat().st_size for f in files) / elapsed / 1e6


def main() -> None:
    """Run the baseline router and the plant router on the same files; print both and their ratio."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--units", type=int, default=20)
    parser.add_argument("--mib", type=int, default=4, help="MiB per unit")
    args = parser.parse_args()
    serials = [f"UR5-B{i:03d}" for i in range(args.units)]
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        files = []
        for s in serials:
            files.append(root / f"{s}.parquet")
            files[-1].write_bytes(rng.bytes(args.mib * 1024 * 1024))
        base = run(root / "plain", files, serials, secured=False)
        secured = run(root / "secured", files, serials, secured=True)
    print(json.dumps({"units": args.units, "mib_per_unit": args.mib}))
    print(f"router, no auth / no ACL, {args.units} units x {args.mib} MiB at once: {base:7.1f} MB/s (baseline)")
    print(f"plant router, user/password + per-unit rules:      {secured:7.1f} MB/s "
          f"({secured / base:.2f}x the baseline), all byte-identical")


if __name__ == "__main__":
    main()
