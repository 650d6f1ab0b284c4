"""The networked half of `make demo`: a running fleet service and three EOL stations at once against it.

Each station is its own `fleet station run` process, the service a `fleet service run` process; they meet
over Zenoh on a loopback port. Durations scale with `scale` (1.0 = a 60-minute upload per unit).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from rich.console import Console

REPO = Path(__file__).resolve().parents[1]
FULL_UPLOAD_MIN = 60.0
#: The demo's units: serial, tool (kg), defect (joint:factor) or None.
UNITS = (("UR5-DEMO-0101", 0.0, None), ("UR5-DEMO-0102", 2.0, None), ("UR5-DEMO-0103", 0.0, "2:3.0"))
FLEET_SEED = 11


def durations(scale: float) -> dict[str, float]:
    """Minutes of each station program at `scale`: upload, verification free motion, probe."""
    return {"upload": FULL_UPLOAD_MIN * scale, "verify": max(1.0, 3.0 * scale), "probe": max(0.5, 1.0 * scale)}


def seed_fleet_health(home: Path, free_motion: list[Path]) -> None:
    """Identify the friction of the fleet's existing units from their free motion (the health reference)."""
    from fleet.service.health_store import HealthStore
    from pipelines.acceptance.health import identify_joint_friction
    from pipelines.data.recording import read_recording

    store = HealthStore(home / "service" / "service.sqlite")
    try:
        for path in free_motion:
            store.save(identify_joint_friction(read_recording(path)), None)
    finally:
        store.close()


def write_config(root: Path, home: Path, baseline_dir: Path, source_collisions: list[Path], gates: Path,
                 scale: float) -> Path:
    """Write the demo's service config: holdout and training minutes sized to the scaled upload."""
    import tomli_w

    upload = durations(scale)["upload"]
    holdout = min(15.0, max(4.0, upload / 4))
    config = {"schema_version": 1, "name": "demo", "home": str(home.absolute()), "robot_model": "ur5",
              "baseline_ref": "mnn-ur5@production", "baseline_dir": str(baseline_dir.absolute()),
              "source_collisions": [str(p.absolute()) for p in source_collisions], "gates": str(gates.absolute()),
              "known_serials": [u[0] for u in UNITS], "workers": 2, "lease_s": 60.0,
              "job": {"holdout_minutes": holdout, "select_minutes": min(10.0, holdout),
                      "min_train_minutes": max(1.0, upload - holdout - 1.0), "collision_ratio": "auto",
                      "threads": 1}}
    path = root / "service.toml"
    path.write_text(tomli_w.dumps(config))
    return path


def _free_endpoint() -> str:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def _fleet(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet.cli", *args]


def start_service(root: Path, config: Path, timeout_s: float = 120.0) -> tuple[subprocess.Popen, str]:
    """Start `fleet service run` on a free loopback port; return the process once it is ready, and the port."""
    endpoint, log = _free_endpoint(), root / "service.log"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(_fleet("service", "run", "--config", str(config), "--endpoint", endpoint),
                            stdout=open(log, "w"), stderr=subprocess.STDOUT, env=env)
    deadline = time.monotonic() + timeout_s
    while "ready" not in log.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"fleet service did not start:\n{log.read_text()[-2000:]}")
        time.sleep(0.2)
    return proc, endpoint


def run_stations(root: Path, home: Path, endpoint: str, scale: float, console: Console) -> list[dict[str, Any]]:
    """Run one `fleet station run` per demo unit, all at once; return each one's exit code and wall time."""
    minutes, env = durations(scale), {**os.environ, "PYTHONPATH": str(REPO), "COLUMNS": "100"}
    (root / "stations").mkdir(parents=True, exist_ok=True)
    running = []
    for i, (serial, tool, defect) in enumerate(UNITS):
        args = ["station", "run", "--serial", serial, "--minutes", f"{minutes['upload']:g}", "--tool-kg", f"{tool:g}",
                "--seed", str(FLEET_SEED), "--verify-minutes", f"{minutes['verify']:g}",
                "--probe-minutes", f"{minutes['probe']:g}", "--station", f"eol-{i + 1}", "--home", str(home),
                "--endpoint", endpoint, *(["--defect", defect] if defect else [])]
        log = root / "stations" / f"{serial}.log"
        running.append((serial, time.monotonic(), log,
                        subprocess.Popen(_fleet(*args), stdout=open(log, "w"), stderr=subprocess.STDOUT, env=env)))
        console.print(f"  station eol-{i + 1}: {serial} ({tool:g} kg tool"
                      f"{', defective joint ' + defect if defect else ''}) started", highlight=False)
    ended: dict[str, dict[str, Any]] = {}
    while len(ended) < len(running):  # each station's wall time ends when its own process does
        for serial, started, log, proc in running:
            if serial not in ended and proc.poll() is not None:
                ended[serial] = {"serial": serial, "exit": proc.returncode, "wall_s": time.monotonic() - started,
                                 "log": log}
        time.sleep(0.2)
    return [ended[serial] for serial, *_ in running]


def summarize(home: Path, results: list[dict[str, Any]], scale: float, elapsed_s: float, console: Console) -> None:
    """Print the registry listing, each unit's verdict and timings, and what full scale would take."""
    from registry.api import Registry

    with Registry.open_home(home, create=False) as reg:
        for row in reg.list_models():
            m = reg.resolve(f"{row.name}:{row.version}")
            parent = f", parent {m.parent.name}:{m.parent.version}" if m.parent else ""
            key = f"signed {m.signature.key_id}" if m.signature else "unsigned"
            aliases = f" @{', @'.join(row.aliases)}" if row.aliases else ""
            console.print(f"  {row.name}:{row.version}{aliases} ({row.kind}, {key}{parent}, "
                          f"sha256 {row.sha256[:12]})", highlight=False)
    for r in results:
        _print_verdict(home, r, scale, console)
    index = home / "units" / "index.html"
    if index.is_file():
        console.print(f"  acceptance reports: {index} (one page per unit; `fleet report index` rebuilds it)",
                      highlight=False)
    console.rule(f"done in {elapsed_s:.0f} s (scale {scale:g}); verdicts under {home / 'units'}")


def _print_verdict(home: Path, result: dict[str, Any], scale: float, console: Console) -> None:
    path = home / "units" / result["serial"] / "verdict.json"
    if not path.exists():
        console.print(f"  {result['serial']}: no verdict (exit {result['exit']}), see {result['log']}")
        return
    v = json.loads(path.read_text())
    ver = v.get("verification") or {}
    health = v.get("health") or {}
    flags = "; ".join(health.get("reasons") or []) or ("healthy" if health.get("assessed") else "not assessed")
    console.print(f"  {v['serial']}: [bold]{v['outcome']}[/] (exit {v['exit_code']}) "
                  f"model {(v.get('model') or {}).get('version', '-')} installed "
                  f"{(v.get('install') or {}).get('version', '-')}; on the unit: {ver.get('false_alarms', '-')} "
                  f"false alarms in {ver.get('free_motion_s', 0):.0f} s, probe {ver.get('probe_detected', '-')}/"
                  f"{ver.get('probe_impacts', '-')}; health: {flags}", highlight=False)
    if v["reasons"]:
        console.print(f"    reasons: {'; '.join(v['reasons'])}", highlight=False)
    t = v.get("timings_s", {})
    scalable = sum(t.get(k, 0.0) for k in ("free_motion", "upload", "job"))
    fixed = t.get("total", result["wall_s"]) - scalable
    console.print(f"    station wall time {result['wall_s']:.0f} s at scale {scale:g} "
                  f"({', '.join(f'{k} {x:.0f} s' for k, x in t.items())}); full scale (60 min upload): about "
                  f"{scalable / scale + fixed:.0f} s (free motion, upload and job grow with the upload)",
                  highlight=False)
