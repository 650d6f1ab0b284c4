"""Digital-twin speed: µs per 1 kHz step, multiple of real time per core, batch observer throughput.

Usage: .venv/bin/python benchmarks/bench_sim.py [--seconds 60]

Prints figures, asserts nothing (DESIGN.md §6 budget: simulator >= 50x real time per core). Every
figure is measured in this process, next to the pinocchio primitives it is made of, so the ratios
hold on any machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pinocchio as pin

from pipelines.dynamics import MomentumObserver, momentum_observer
from pipelines.dynamics.robot import Tool
from pipelines.sim import Session, simulate, twin_config
from pipelines.sim.mob import batch_momentum_observer
from pipelines.sim.runner import nominal_model

CONTRACT = "per-sample pinocchio loop (pipelines.dynamics.momentum_observer)"


def per_call_us(fn, repeats: int = 20000) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e6


def primitives(robot) -> dict[str, float]:
    model, data = robot.model, robot.model.createData()
    q, v, tau = np.full(6, 0.3), np.full(6, 0.1), np.ones(6)
    a, b = np.ones(6), np.ones(6)
    return {
        "pin.aba": per_call_us(lambda: pin.aba(model, data, q, v, tau)),
        "pin.rnea": per_call_us(lambda: pin.rnea(model, data, q, v, tau)),
        "pin.crba": per_call_us(lambda: pin.crba(model, data, q)),
        "pin.computeCoriolisMatrix": per_call_us(lambda: pin.computeCoriolisMatrix(model, data, q, v)),
        "pin.computeGeneralizedGravity": per_call_us(lambda: pin.computeGeneralizedGravity(model, data, q)),
        "numpy a + b (6)": per_call_us(lambda: a + b),
    }


def timed_session(config, scenario: str, seconds: float) -> dict[str, float]:
    """Simulate one session; split wall time into setup, physics loop and observer + recording."""
    marks: dict[str, float] = {}

    def progress(phase: str, fraction: float) -> None:
        marks.setdefault(f"{phase}{fraction:.0f}" if fraction in (0.0, 1.0) else phase, time.perf_counter())

    start = time.perf_counter()
    simulate(config, Session("BENCH-1", 1, scenario, 2.0, seconds), progress=progress)
    end = time.perf_counter()
    steps = seconds * config.controller.rate_hz
    return {
        "setup": (marks["physics0"] - start) / steps * 1e6,
        "physics loop": (marks["observer0"] - marks["physics0"]) / steps * 1e6,
        "observer + recording": (end - marks["observer0"]) / steps * 1e6,
        "total": (end - start) / steps * 1e6,
    }


def observer_throughput(config, samples: int = 20000) -> dict[str, float]:
    rec = simulate(config, Session("BENCH-2", 1, "free_motion", 2.0, samples / 1000.0))
    nominal = nominal_model(config, Tool(2.0, config.robot.tool_com_m))
    q, v, tau = (np.asarray(x, dtype=np.float64) for x in (rec.q, rec.dq, rec.tau_m))
    out = {}
    start = time.perf_counter()
    batch_momentum_observer(nominal, q, v, tau, 1e-3, 20.0)
    out["batch (pipelines.sim.mob)"] = samples / (time.perf_counter() - start)
    start = time.perf_counter()
    momentum_observer(nominal, q, v, tau, 1e-3, 20.0)
    out[CONTRACT] = samples / (time.perf_counter() - start)
    observer = MomentumObserver(nominal, 1e-3, 20.0)
    start = time.perf_counter()
    for k in range(samples):
        observer.update(q[k], v[k], tau[k])
    out["streaming MomentumObserver.update"] = samples / (time.perf_counter() - start)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per scenario")
    args = parser.parse_args()
    config = twin_config("ur5")
    simulate(config, Session("WARM", 1, "collision_session", 2.0, 2.0))  # compile the numba kernels
    print("pinocchio / numpy primitives on the UR5 (µs per call):")
    for name, us in primitives(nominal_model(config, Tool(2.0))).items():
        print(f"  {name:32s} {us:6.2f}")
    for scenario in ("free_motion", "collision_session"):
        parts = timed_session(config, scenario, args.seconds)
        total = parts.pop("total")
        print(
            f"\nUR5 {scenario}, {args.seconds:g} s at 1 kHz: {total:.2f} µs per step, "
            f"{1e3 / total:.0f}x real time per core (budget >= 50x)"
        )
        for name, us in parts.items():
            print(f"  {name:24s} {us:6.2f} µs/step")
    print("\nmomentum observer over a recording (UR5 nominal model), samples/s:")
    rates = observer_throughput(config)
    base = rates[CONTRACT]
    for name, rate in rates.items():
        print(f"  {name:66s} {rate:10.0f}  ({rate / base:.2f}x)")


if __name__ == "__main__":
    main()
