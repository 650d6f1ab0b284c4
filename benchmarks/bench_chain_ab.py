"""A/B of the MNN's whole-step kernel (chain.c) between a git revision and the working tree, in one process.

Both libraries are built from their own batchnorm.c and chain.c with native's compiler and flags
(only the C sources come from the revision: its kernels must have the working tree's C interface),
and called alternately on the same batch and network, so that a change to the kernel is
measured against its baseline in the same minutes of this shared VM. Prints the best forward and
backward time of each, samples/s, the ratio, and whether logits and every gradient are the same bits.

    .venv/bin/python benchmarks/bench_chain_ab.py [--base HEAD] [--batch 1024 4096] [--threads 2] [--rounds 15]
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import torch

from pipelines.models import native
from pipelines.models.nn import build_network

ROOT = Path(__file__).resolve().parents[1]


def build_revision(revision: str, folder: Path) -> Path:
    """Build the kernel library of `revision` (its batchnorm.c and chain.c) into `folder`."""
    sources = []
    for source in native.SOURCES:
        relative = source.resolve().relative_to(ROOT)
        text = subprocess.run(["git", "show", f"{revision}:{relative}"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout
        copy = folder / source.name
        copy.write_text(text)
        sources.append(copy)
    return native.build(folder / "base.so", native._compiler(), sources)


def timed(library, network, batch: int, threads: int, rounds: int):
    """Return (best forward s, best backward s, logits, gradients) of the chain kernel in `library`."""
    workspace = native.ChainWorkspace()
    plan = workspace.plan(library, network.chain_modules())
    x = torch.rand(batch, 6, 20, generator=torch.Generator().manual_seed(0)) * 2 - 1
    grad = torch.randn(batch, 2, generator=torch.Generator().manual_seed(1)) / batch
    forward = backward = float("inf")
    logits, grads = None, None
    for _ in range(rounds):
        t0 = time.perf_counter()
        logits, step = native.chain_forward(library, workspace, plan, x)
        t1 = time.perf_counter()
        grads = native.chain_backward(step, grad)
        t2 = time.perf_counter()
        del step
        forward, backward = min(forward, t1 - t0), min(backward, t2 - t1)
    return forward, backward, logits, grads


def main() -> None:
    """Print the A/B of the two kernels for each batch."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--base", default="HEAD", help="git revision of the baseline kernel")
    parser.add_argument("--batch", type=int, nargs="+", default=[1024, 4096])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    variant = native.kernels()
    if variant is None:
        raise SystemExit("the working tree's kernels are unavailable (no compiler, or COBOT_FLEET_NATIVE=0)")
    with tempfile.TemporaryDirectory() as folder:
        base = native.load(build_revision(args.base, Path(folder)))
        print(f"chain kernel A/B: {args.base} (base) vs the working tree, {args.threads} thread(s)")
        for batch in args.batch:
            results = {"base": [], "tree": []}
            for _ in range(3):  # interleaved, so that both see the same minutes of the VM
                for name, library in (("base", base), ("tree", variant)):
                    results[name].append(timed(library, build_network("mnn", 4, seed=3), batch, args.threads,
                                               args.rounds))
            (bf, bb), (tf, tb) = ([min(r[i] for r in results[n]) for i in (0, 1)] for n in ("base", "tree"))
            b_out, t_out = results["base"][0], results["tree"][0]
            same = torch.equal(b_out[2], t_out[2]) and all(map(torch.equal, b_out[3], t_out[3]))
            print(f"batch {batch:>5}: base forward {bf * 1e3:.3f} ms, backward {bb * 1e3:.3f} ms "
                  f"({batch / (bf + bb):,.0f}/s) | tree forward {tf * 1e3:.3f} ms, backward {tb * 1e3:.3f} ms "
                  f"({batch / (tf + tb):,.0f}/s) | {(bf + bb) / (tf + tb):.3f}x, same bits: {same}")


if __name__ == "__main__":
    main()
