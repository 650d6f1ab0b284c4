"""Start-up time of `fleet --help` and `fleet registry list`: the working tree against a git revision.

The revision is checked out in a temporary `git worktree` (the working tree is left alone), and
both trees run the same commands alternately, each in a fresh interpreter, so that both see the
same minutes of this shared machine. Prints the median wall time of each command per tree over
`--runs` runs and the ratio (revision / working tree).

    .venv/bin/python benchmarks/bench_cli_startup.py [--base b1060e6] [--runs 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {"fleet --help": ["--help"], "fleet registry list": ["registry", "list"]}


def wall_s(tree: Path, argv: list[str], home: Path) -> float:
    """Run `python -m fleet.cli ARGV` from `tree` in a fresh interpreter; return its wall time in s."""
    env = {**os.environ, "PYTHONPATH": str(tree), "FLEET_HOME": str(home)}
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "fleet.cli", *argv], cwd=tree, env=env, capture_output=True,
                          text=True, timeout=300, check=False)
    elapsed = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"{tree}: fleet {' '.join(argv)} exited {done.returncode}: {done.stderr[-500:]}")
    return elapsed


def measure(trees: dict[str, Path], runs: int, homes: Path) -> dict[tuple[str, str], list[float]]:
    """Time every command in every tree `runs` times, alternating trees within each round.

    Each tree gets its own FLEET_HOME (registry schemas differ between revisions), with a registry
    created by that tree's `fleet registry keygen` before timing.
    """
    home = {label: homes / f"home-{i}" for i, label in enumerate(trees)}
    for label, tree in trees.items():
        wall_s(tree, ["registry", "keygen"], home[label])
    times: dict[tuple[str, str], list[float]] = {(t, c): [] for t in trees for c in COMMANDS}
    for _ in range(runs):
        for command, argv in COMMANDS.items():
            for label, tree in trees.items():
                times[(label, command)].append(wall_s(tree, argv, home[label]))
    return times


def report(times: dict[tuple[str, str], list[float]], base: str, runs: int) -> None:
    """Print the median per command and tree, and the ratio revision / working tree."""
    print(f"median wall time of {runs} runs each, fresh interpreter, {os.cpu_count()} CPUs")
    print(f"{'command':24s} {base + ' (before)':>18s} {'working tree':>14s} {'ratio':>8s}")
    for command in COMMANDS:
        before = statistics.median(times[(base, command)])
        after = statistics.median(times[("working tree", command)])
        print(f"{command:24s} {before:16.2f} s {after:12.2f} s {before / after:7.1f}×")


def main() -> None:
    """Check out the base revision beside the working tree, time both, print the table, clean up."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="b1060e6", help="git revision for the 'before' column")
    parser.add_argument("--runs", type=int, default=3, help="runs per command and tree (the median is shown)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-cli-") as tmp:
        base_tree = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(base_tree), args.base], cwd=ROOT,
                       check=True)
        try:
            times = measure({args.base: base_tree, "working tree": ROOT}, args.runs, Path(tmp))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base_tree)], cwd=ROOT, check=False)
    report(times, args.base, args.runs)


if __name__ == "__main__":
    main()
