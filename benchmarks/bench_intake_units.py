"""Intake throughput and the service's peak memory with 1, 5 and 20 units uploading at once (DESIGN §6).

For each number of units a fresh service process (`python -m fleet.service.app --intake-only`) takes
one upload of `--unit-mib` MiB from every unit at once (one zenoh session and thread per unit, 4 MiB
chunks). Printed per case: intake MB/s (first manifest to last verdict), chunks resent, every file
accepted byte-identical (whole-file sha256 at the service), and the service's peak resident memory
(VmHWM of its process) beside its resident memory when idle before the uploads. Peak memory should be
flat in the number of units: chunks go to disk as they come, at most a fixed number in memory. The
baseline, in the same run, is a plain zenoh put of the same chunks to a counting subscriber.

    .venv/bin/python benchmarks/bench_intake_units.py [--units 1 5 20] [--unit-mib 32]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_intake import free_endpoint, raw_put_mb_s, start_service, upload_many


def rss_mib(pid: int) -> tuple[float, float]:
    """Return (resident now, peak resident) of a process in MiB, from /proc/{pid}/status (VmRSS, VmHWM)."""
    fields = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            fields[key] = int(value.split()[0]) / 1024
    return fields["VmRSS"], fields["VmHWM"]


def one_case(root: Path, files: list[Path]) -> dict[str, float]:
    """Start a fresh service, upload `files` at once from one unit each; return MB/s and the memory figures."""
    home = root / f"home{len(files)}"
    home.mkdir()
    endpoint = free_endpoint()
    service = start_service(home, endpoint)
    try:
        time.sleep(1.0)  # the service's start-up allocations settle
        idle, _ = rss_mib(service.pid)
        mb_s, resent = upload_many(endpoint, files, f"n{len(files)}")
        _, peak = rss_mib(service.pid)
    finally:
        service.terminate()
        service.wait(20)
    for i, src in enumerate(files):  # byte-identical: compare with what the service assembled
        got = home / "service" / "uploads" / f"UR5-{i:04d}" / f"n{len(files)}" / src.name
        if got.read_bytes() != src.read_bytes():
            raise RuntimeError(f"{got} differs from {src}")
    return {"mb_s": mb_s, "resent": resent, "idle_mib": idle, "peak_mib": peak}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--units", type=int, nargs="+", default=[1, 5, 20], help="units uploading at once")
    parser.add_argument("--unit-mib", type=int, default=32, help="size of each unit's upload (MiB)")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(prefix="bench_intake_units_") as tmp:
        root = Path(tmp)
        files = [root / f"unit{i}.parquet" for i in range(max(args.units))]
        for path in files:
            path.write_bytes(rng.bytes(args.unit_mib << 20))
        raw = raw_put_mb_s(64 << 20)
        cases = {n: one_case(root, files[:n]) for n in args.units}
    print(f"load average over the last minute: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared VM)")
    print(f"raw zenoh put, 4 MiB chunks, 64 MiB: {raw:8.1f} MB/s (transport ceiling)")
    first = cases[args.units[0]]
    for n, c in cases.items():
        print(f"intake, {n:2d} units at once x {args.unit_mib} MiB ({n * args.unit_mib:4d} MiB): {c['mb_s']:7.1f} MB/s "
              f"({c['mb_s'] / raw:.2f}x raw, {c['resent']} chunks resent, all byte-identical)  "
              f"service memory idle {c['idle_mib']:6.1f} MiB, peak {c['peak_mib']:6.1f} MiB "
              f"({c['peak_mib'] / first['peak_mib']:.2f}x the {args.units[0]}-unit peak)  "
              f"budget >= 100 MB/s: {'ok' if c['mb_s'] >= 100 else 'MISSED'}")


if __name__ == "__main__":
    main()
