"""The unit's detector tick: momentum observer + window buffer + ONNX call (DESIGN §6: p50 ≤ 30, p99 ≤ 100 µs).

Simulates a few seconds of twin free motion (UR5, 2 kg tool), exports an MNN (Ver4, folded Gemm
graph, scaling inside) and replays the samples through `fleet.agent.runtime.RuntimeDetector.tick`
on one thread. In interleaved rounds (so machine load hits every line alike) it times, per sample:
- the whole tick (what the unit pays every 1 ms),
- its parts: the streaming observer update, and inside it the three pinocchio calls (crba,
  Coriolis matrix, gravity); the feature push + window gather; the ONNX call alone (bound buffers),
- and, as the side-by-side baseline, a plain tick: the observer in numpy (M symmetrized, p = M q̇,
  β = g − Cᵀ q̇, the recursion in numpy), the window stacked with numpy, `session.run` with a feed dict.
The ONNX call is printed beside the paper's 33 µs inference on an Intel N4200 (reference/003).
Wall-clock on a shared machine: the load average is printed; compare ratios from the same run.

    .venv/bin/python benchmarks/bench_tick.py [--ticks 20000] [--rounds 4]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pinocchio as pin
import torch

from fleet.agent.runtime import RuntimeDetector
from pipelines.data.recording import Recording
from pipelines.dynamics.robot import Tool
from pipelines.export import INPUT_NAME, OUTPUT_NAME, ScoringGraph, export_onnx
from pipelines.models.networks import build_network
from pipelines.sim import Session, simulate, twin_config
from pipelines.sim.runner import nominal_model

BUDGET_P50_US, BUDGET_P99_US = 30.0, 100.0
PAPER_INFERENCE_US = 33.0  # reference/003: MNN inference on an Intel N4200
META = {"model_version": "bench", "threshold": "0.99", "cf_ms": "3", "input_layout": "bench",
        "feature_version": "ver4", "training_data_sha256": "[]", "detector": "mnn"}


def setup(seconds: float, tmp: Path) -> tuple[Recording, RuntimeDetector]:
    """A twin free-motion recording and a runtime detector with an exported (untrained) MNN."""
    twin = twin_config("ur5")
    rec = simulate(twin, Session("BENCH-1", 3, "free_motion", 2.0, seconds, session="tick"))
    net = build_network("mnn", 4, seed=0).eval()
    rng = np.random.default_rng(0)
    graph = ScoringGraph(net, rng.uniform(0.1, 2, (6, 20)), rng.uniform(-1, 1, (6, 20))).eval()
    path = export_onnx(graph, META, tmp / "model.onnx", rng.normal(size=(512, 6, 20)).astype(np.float32))
    robot = nominal_model(twin, Tool(2.0, twin.robot.tool_com_m))
    return rec, RuntimeDetector.from_installed(path, robot)


def plain_tick(runtime: RuntimeDetector) -> Callable[[int, dict[str, np.ndarray]], float]:
    """The baseline: numpy observer, numpy-stacked window, `session.run` with a feed dict."""
    observer = runtime.observer
    history: list[np.ndarray] = []
    state = {"p0": None, "integral": np.zeros(6), "r": np.zeros(6)}
    session = runtime.detector.session

    def tick(k: int, s: dict[str, np.ndarray]) -> float:
        q, dq = s["q"][k].astype(np.float64), s["dq"][k].astype(np.float64)
        p, beta = observer.momentum_and_beta(q, dq)
        if state["p0"] is None:
            state["p0"] = p
        else:
            state["integral"] += observer.dt_s * (s["tau_m"][k] - beta + state["r"])
            state["r"] = observer.k0 * (p - state["p0"] - state["integral"])
        history.append(np.stack([state["r"], s["dq"][k], s["q_d"][k] - s["q"][k], s["dq_d"][k] - s["dq"][k]], 1))
        del history[:-41]
        if len(history) < 41:
            return 0.0
        window = np.concatenate(history[::10], axis=1).astype(np.float32)[None]
        return float(session.run([OUTPUT_NAME], {INPUT_NAME: window})[0][0])

    return tick


def parts(runtime: RuntimeDetector, robot_data: pin.Data) -> dict[str, Callable[[int, dict[str, np.ndarray]], object]]:
    """The calls to time, each given the sample index and the recording's signals."""
    model = runtime.robot.model
    windows = runtime.windows
    tau_mob = np.zeros(6)

    def pinocchio_calls(k: int, s: dict[str, np.ndarray]) -> None:
        q, dq = s["q"][k].astype(np.float64), s["dq"][k].astype(np.float64)
        pin.crba(model, robot_data, q)
        pin.computeCoriolisMatrix(model, robot_data, q, dq)
        pin.computeGeneralizedGravity(model, robot_data, q)

    def window(k: int, s: dict[str, np.ndarray]) -> None:
        windows.stage(s["q"][k], s["dq"][k], s["q_d"][k], s["dq_d"][k], s["tau_m"][k])
        windows.push(tau_mob)

    return {
        "whole tick (RuntimeDetector.tick)": lambda k, s: runtime.tick(s["q"][k], s["dq"][k], s["q_d"][k],
                                                                       s["dq_d"][k], s["tau_m"][k]),
        "  observer update (MomentumObserver)": lambda k, s: runtime.observer.update(s["q"][k], s["dq"][k],
                                                                                     s["tau_m"][k]),
        "    of which pinocchio crba+Coriolis+gravity": pinocchio_calls,
        "  features + window (StreamingWindow)": window,
        "  ONNX call alone (bound buffers)": lambda k, s: runtime.scorer.score_bound(),
        "baseline: plain numpy tick + session.run": plain_tick(runtime),
    }


def interleaved(calls: dict[str, Callable[[int, dict[str, np.ndarray]], object]], rec: Recording, ticks: int,
                rounds: int, clock: Callable[[], int] = time.perf_counter_ns) -> dict[str, np.ndarray]:
    """Time each call over the recording's samples in `rounds` interleaved rounds; return µs per call.

    `clock`: wall clock by default; `time.thread_time_ns` leaves out time the scheduler gave to
    other processes (it costs about 1–2 µs a read, included in its figures).
    """
    s, n = rec.signals, len(rec)
    out: dict[str, list[float]] = {name: [] for name in calls}
    for call in calls.values():  # warm-up (numba dispatch, onnxruntime arenas, a full window)
        for k in range(200):
            call(k, s)
    for r in range(rounds):
        for name, call in calls.items():
            times = out[name]
            for i in range(ticks // rounds):
                k = (r * ticks + i) % n
                t0 = clock()
                call(k, s)
                times.append((clock() - t0) / 1e3)
    return {name: np.asarray(times) for name, times in out.items()}


def report(latencies: dict[str, np.ndarray]) -> None:
    """Print p50 / p99 per line, budgets beside the whole tick, the paper beside the ONNX call."""
    baseline = np.median(latencies["baseline: plain numpy tick + session.run"])
    for name, us in latencies.items():
        p50, p99 = np.median(us), np.percentile(us, 99)
        note = ""
        if name.startswith("whole tick"):
            verdict = "met" if p50 <= BUDGET_P50_US and p99 <= BUDGET_P99_US else "NOT met"
            note = f"  budget p50 ≤ {BUDGET_P50_US:g} / p99 ≤ {BUDGET_P99_US:g} µs: {verdict}; " \
                   f"{baseline / p50:.1f}× faster than the baseline"
        elif name.strip().startswith("ONNX"):
            note = f"  (paper: {PAPER_INFERENCE_US:g} µs on an Intel N4200)"
        print(f"{name:<46} p50 {p50:6.1f} µs  p99 {p99:6.1f} µs{note}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20000, help="timed calls per line")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=5.0, help="twin free motion to replay")
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        rec, runtime = setup(args.seconds, Path(tmp))
        print(f"MNN Ver4 at {runtime.settings.rate_hz:g} Hz, window {list(runtime.detector.window_shape)}, "
              f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs, onnxruntime {ort.__version__}, "
              f"pinocchio {pin.__version__}, {args.ticks} calls per line")
        calls = parts(runtime, runtime.robot.model.createData())
        report(interleaved(calls, rec, args.ticks, args.rounds))
        whole = next(iter(calls))
        cpu = interleaved({whole: calls[whole]}, rec, args.ticks, 1, clock=time.thread_time_ns)[whole]
        print(f"{'whole tick, thread CPU time':<46} p50 {np.median(cpu):6.1f} µs  p99 {np.percentile(cpu, 99):6.1f} µs"
              f"  (wall-clock p99 on a shared VM is the scheduler's time slice; this leaves it out)")


if __name__ == "__main__":
    main()
