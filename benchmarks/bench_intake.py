"""Upload intake throughput over Zenoh on loopback (budget >= 100 MB/s, DESIGN §6), beside the raw transport.

The service runs in its own process (`python -m fleet.service.app`: intake writing every verified chunk to
disk, assembling, checking sha256). This process uploads seeded random files through `fleet.agent.uploader`,
first with one unit, then with several units at once (one zenoh session each). The baseline, in the same
run, is a plain zenoh put of the same chunks to a subscriber that only counts them: the transport's ceiling.

    .venv/bin/python benchmarks/bench_intake.py [--mib 64] [--units 20] [--unit-mib 8]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from fleet.agent.uploader import Uploader
from fleet.transport.chunks import plan_upload, put_reliable
from fleet.transport.messages import MAX_CHUNK_BYTES
from fleet.transport.session import open_service_session, open_unit_session

ROOT = Path(__file__).resolve().parents[1]


def free_endpoint() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def start_service(home: Path, endpoint: str) -> subprocess.Popen:
    log = home / "service.log"
    proc = subprocess.Popen([sys.executable, "-m", "fleet.service.app", "--home", str(home), "--endpoint", endpoint],
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=open(log, "w"),
                            stderr=subprocess.STDOUT)
    while "ready" not in log.read_text():
        if proc.poll() is not None:
            raise RuntimeError(log.read_text())
        time.sleep(0.05)
    return proc


def raw_put_mb_s(size: int) -> float:
    """Plain zenoh puts of 4 MiB chunks to a counting subscriber in another session of this process."""
    endpoint, chunk = free_endpoint(), np.random.default_rng(1).bytes(MAX_CHUNK_BYTES)
    n = max(1, size // MAX_CHUNK_BYTES)
    got, done = [0], threading.Event()

    def count(sample: zenoh.Sample) -> None:
        got[0] += 1
        if got[0] == n:
            done.set()

    with open_service_session(endpoint) as rx, open_unit_session(endpoint) as tx:
        rx.declare_subscriber("bench/raw/*", count)
        while not tx.info.peers_zid():
            time.sleep(0.05)
        time.sleep(0.3)
        started = time.perf_counter()
        for i in range(n):
            put_reliable(tx, f"bench/raw/{i}", chunk)
        if not done.wait(60):
            raise RuntimeError(f"raw puts: {got[0]} of {n} chunks arrived")
        return n * MAX_CHUNK_BYTES / (time.perf_counter() - started) / 1e6


def upload_many(endpoint: str, files: list[Path], tag: str) -> tuple[float, int]:
    """Upload `files` at once, one unit session and thread each; return (MB/s over all, chunks resent).

    The clock runs from the first manifest put to the last verdict; the units' manifests (sha256 of each
    chunk, computed by a unit as it records) and their sessions are made before it starts.
    """
    manifests = [plan_upload(f, serial=f"UR5-{i:04d}", session=tag, robot_model="ur5") for i, f in enumerate(files)]
    sessions = [open_unit_session(endpoint) for _ in files]
    while not all(s.info.peers_zid() for s in sessions):
        time.sleep(0.02)
    results: list = [None] * len(files)

    def one(i: int) -> None:
        results[i] = Uploader(sessions[i], files[i], manifests[i]).run(timeout_s=300)

    threads = [threading.Thread(target=one, args=(i,)) for i in range(len(files))]
    started = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    seconds = time.perf_counter() - started
    for session in sessions:
        session.close()
    bad = [r.verdict for r in results if r is None or not r.verdict.accepted]
    if bad:
        raise RuntimeError(f"uploads not accepted: {bad}")
    return sum(f.stat().st_size for f in files) / seconds / 1e6, sum(r.chunks_resent for r in results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--mib", type=int, default=64, help="size of the single upload (MiB)")
    parser.add_argument("--units", type=int, default=20, help="units uploading at once")
    parser.add_argument("--unit-mib", type=int, default=8, help="size of each concurrent upload (MiB)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(prefix="bench_intake_") as tmp:
        root = Path(tmp)
        single = root / "single.bin"
        single.write_bytes(rng.bytes(args.mib << 20))
        many = [root / f"unit{i}.bin" for i in range(args.units)]
        for path in many:
            path.write_bytes(rng.bytes(args.unit_mib << 20))
        raw = raw_put_mb_s(args.mib << 20)
        endpoint = free_endpoint()
        (root / "home").mkdir()
        service = start_service(root / "home", endpoint)
        try:
            one, resent1 = upload_many(endpoint, [single], "single")
            several, resent_n = upload_many(endpoint, many, "many")
        finally:
            service.terminate()
            service.wait(20)
    print(f"load average over the last minute: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared VM)")
    print(f"raw zenoh put, 4 MiB chunks, {args.mib} MiB:         {raw:8.1f} MB/s (transport ceiling)")
    print(f"intake, 1 unit, {args.mib} MiB:                      {one:8.1f} MB/s  ({one / raw:.2f}x raw, "
          f"{resent1} chunks resent)  budget >= 100 MB/s: {'ok' if one >= 100 else 'MISSED'}")
    print(f"intake, {args.units} units at once x {args.unit_mib} MiB:          {several:8.1f} MB/s  "
          f"({several / raw:.2f}x raw, {resent_n} chunks resent, all accepted byte-identical by sha256)  "
          f"budget >= 100 MB/s: {'ok' if several >= 100 else 'MISSED'}")


if __name__ == "__main__":
    main()
