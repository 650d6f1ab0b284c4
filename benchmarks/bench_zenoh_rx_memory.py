"""The receiving process's memory under bare zenoh: N publisher sessions, one subscriber, no Cobot Fleet code.

Isolates the transport's share of the intake's peak memory (docs/benchmarks.md, "Intake with 1, 5 and
20 units at once"). A subscriber process (peer mode, listening on 127.0.0.1, a 16-sample FIFO it drains
at once and discards) receives the same 640 MiB each case: `units` publisher sessions in one process,
put to in turn, each its share in chunks (BLOCK congestion control, as the uploader does; a put
returns once queued, so the sessions' transfers overlap). Printed per case: the subscriber's resident
memory idle, at its peak (VmHWM) and 3 s after every publisher session closed. Memory flat in the
number of publishers would show the same peak in every row.

    .venv/bin/python benchmarks/bench_zenoh_rx_memory.py
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

CASES = [(1, 160, 4 << 20), (5, 32, 4 << 20), (20, 8, 4 << 20), (40, 4, 4 << 20), (20, 32, 1 << 20)]


def _config(mode: str, endpoint: str, role: str) -> object:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", f'"{mode}"')
    conf.insert_json5(f"{role}/endpoints", f'["{endpoint}"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def _memory_mib() -> tuple[float, float]:
    fields = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            fields[key] = int(value.split()[0]) / 1024
    return fields["VmRSS"], fields["VmHWM"]


def subscriber(endpoint: str, expected: int) -> None:
    """Receive `expected` samples, discarding each; print idle, peak and after-close memory."""
    import zenoh

    session = zenoh.open(_config("peer", endpoint, "listen"))
    sub = session.declare_subscriber("bench/**", zenoh.handlers.FifoChannel(16))
    print(f"idle {_memory_mib()[0]:.1f}", flush=True)
    for _ in range(expected):
        sub.recv().payload.to_bytes()
    time.sleep(3.0)  # the publishers close their sessions meanwhile
    rss, peak = _memory_mib()
    print(f"peak {peak:.1f} after {rss:.1f}", flush=True)
    session.close()


def publisher(endpoint: str, units: int, per_unit: int, size: int) -> None:
    """Open `units` sessions, then put `per_unit` chunks of `size` bytes from each in turn; close them."""
    import zenoh

    data = os.urandom(size)
    sessions = [zenoh.open(_config("peer", endpoint, "connect")) for _ in range(units)]
    time.sleep(1.0)
    for u, session in enumerate(sessions):
        for i in range(per_unit):
            session.put(f"bench/{u}/{i}", data, congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(1.0)
    for session in sessions:
        session.close()


def _free_endpoint() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def one_case(units: int, per_unit: int, size: int) -> dict[str, float]:
    """Run one subscriber and one publisher process; return the subscriber's memory figures (MiB)."""
    endpoint = _free_endpoint()
    me = [sys.executable, __file__]
    sub = subprocess.Popen([*me, "sub", endpoint, str(units * per_unit)], stdout=subprocess.PIPE, text=True)
    idle = float(sub.stdout.readline().split()[1])
    subprocess.run([*me, "pub", endpoint, str(units), str(per_unit), str(size)], check=True, timeout=300)
    words = sub.stdout.readline().split()
    sub.wait(30)
    return {"idle": idle, "peak": float(words[1]), "after": float(words[3])}


def main() -> None:
    results = [(case, one_case(*case)) for case in CASES]
    print(f"load average over the last minute: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared VM)")
    first = results[0][1]["peak"]
    for (units, per_unit, size), r in results:
        print(f"{units:2d} publisher sessions x {per_unit:3d} chunks of {size >> 20} MiB: subscriber memory idle "
              f"{r['idle']:6.1f} MiB, peak {r['peak']:6.1f} MiB ({r['peak'] / first:.2f}x the 1-session peak), "
              f"3 s after the publishers closed {r['after']:6.1f} MiB")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "sub":
        subscriber(sys.argv[2], int(sys.argv[3]))
    elif len(sys.argv) > 1 and sys.argv[1] == "pub":
        publisher(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]))
    else:
        main()
