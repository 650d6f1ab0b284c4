"""The networks' training kernels (batchnorm.c, chain.c), compiled on first use and called through ctypes.

A training step of the MNN at the batch sizes we train with is bound by memory passes and the
number of torch calls rather than by arithmetic. Two kernel sets, one library:

- chain.c runs the MNN's whole training step, every Linear → BatchNorm (→ ReLU) layer and the
  logits, in one call per direction (`chain_forward`, `chain_backward`): one pass over the batch per
  layer and direction, in tasks of windows whose buffers stay in L1. Its buffers live in a
  `ChainWorkspace` kept by the network, because fresh multi-megabyte buffers cost a page fault per
  4 KiB every step; so does its `ChainPlan` (the layers, their tensors and the kernel's descriptors),
  rebuilt only when the network's `chain_signature` changes, because building it from nn.Module
  attributes took ~1 ms a step. Chains wider than its limits (`chain_fits`) go layer by layer.
- batchnorm.c does one layer at a time around torch.bmm (z = W h, dL/dh): the BatchNorm forward
  in one call and the BatchNorm backward plus dL/dW in another. The FC network and chains the
  chain kernel does not take train this way.

Results do not depend on the number of threads: every reduction is split into fixed tasks that
are merged in a fixed order.

The shared object is built with the C compiler Python was built with (`cc` otherwise), OpenMP
(resolving to the libgomp torch has already loaded), into the kernel cache folder under a name
keyed by the sources, the compiler, the flags and the CPU's feature flags; it is written under a
temporary name and renamed, so a half-written library is never loaded. Without a compiler, or
with COBOT_FLEET_NATIVE=0, `kernels()` returns None and the networks train on the torch reference
path (same function, slower); the reason is logged once.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import sysconfig
import tempfile
import weakref
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any

import torch

from pipelines.dynamics.friction import kernel_cache_root

log = logging.getLogger(__name__)

#: Kernel sources, compiled together into one library.
SOURCES = (Path(__file__).with_name("batchnorm.c"), Path(__file__).with_name("chain.c"))
FLAGS = ("-O3", "-march=native", "-ffp-contract=fast", "-fno-math-errno", "-fopenmp", "-fPIC", "-shared")
#: Environment switch: "0" forces the torch reference path.
ENV_SWITCH = "COBOT_FLEET_NATIVE"

_I64, _PTR, _F32, _INT = ctypes.c_int64, ctypes.c_void_p, ctypes.c_float, ctypes.c_int


class ChainLayer(ctypes.Structure):
    """chain.c's chain_layer: one Linear → BatchNorm (→ ReLU) layer of J joints and its buffers."""

    _fields_ = [(name, _I64) for name in ("joints", "n_in", "n_out", "relu")] + [
        (name, _PTR) for name in ("weight", "gamma", "beta", "bias", "weight_t", "running_mean", "running_var", "z",
                                  "mean", "rstd", "grad_weight", "grad_gamma", "grad_beta")]


class ChainHead(ctypes.Structure):
    """chain.c's chain_head: the final Linear layer (logits) and its gradients."""

    _fields_ = [("n_in", _I64), ("n_out", _I64)] + [
        (name, _PTR) for name in ("weight", "bias", "weight_t", "grad_weight", "grad_bias")]


class ChainInput(ctypes.Structure):
    """chain.c's chain_input: the windows [rows, joints, features] with their strides (in floats), and
    the rows of the batch's windows (int64 [batch]; NULL: the first batch rows)."""

    _fields_ = [("data", _PTR), ("sb", _I64), ("sj", _I64), ("si", _I64), ("rows", _PTR)]


_LAYERS, _HEAD, _INPUT = ctypes.POINTER(ChainLayer), ctypes.POINTER(ChainHead), ctypes.POINTER(ChainInput)
_SIGNATURES = {
    "bn_forward": [_I64, _I64] + [_PTR] * 4 + [_INT, _F32, _F32] + [_PTR] * 6 + [_INT],
    "lbn_backward": [_I64] * 4 + [_PTR] + [_I64] * 3 + [_PTR] * 6 + [_INT] + [_PTR] * 6 + [_INT],
    "chain_forward": [_I64, _LAYERS, _HEAD, _INPUT, _PTR, _I64, _F32, _F32, _PTR, _PTR, _INT],
    "chain_backward": [_I64, _LAYERS, _HEAD, _PTR, _I64] + [_PTR] * 5 + [_INT],
}


class NativeBuildError(RuntimeError):
    """The kernel library could not be compiled or loaded (the torch path is used instead)."""


def _compiler() -> str:
    for name in ((sysconfig.get_config_var("CC") or "").split()[:1] + ["cc", "gcc"]):
        path = shutil.which(name)
        if path:
            return path
    raise NativeBuildError("no C compiler found (looked for Python's CC, cc and gcc)")


def _cpu_flags() -> bytes:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line.encode()
    except OSError:
        pass
    return platform.processor().encode()


def library_path(compiler: str) -> Path:
    """Return where the library for this source, compiler, flags and CPU lives in the kernel cache."""
    digest = hashlib.sha256(b"".join(source.read_bytes() for source in SOURCES))
    for part in (compiler, *FLAGS):
        digest.update(part.encode() + b"\0")
    digest.update(_cpu_flags())
    return kernel_cache_root() / "native" / f"training-kernels-{digest.hexdigest()[:20]}.so"


def build(target: Path, compiler: str, sources: Sequence[Path] | None = None) -> Path:
    """Compile `sources` (default SOURCES; another revision's in benchmarks/bench_chain_ab.py) into
    `target` (atomically: temporary name, then rename); return `target`."""
    sources = SOURCES if sources is None else sources
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as scratch:
        partial = Path(scratch) / target.name
        result = subprocess.run([compiler, *FLAGS, *map(str, sources), "-o", str(partial), "-lm"],
                                capture_output=True, text=True, timeout=120)
        if result.returncode != 0:
            names = " and ".join(source.name for source in sources)
            raise NativeBuildError(f"{compiler} failed on {names}: {result.stderr.strip()[-2000:]}")
        os.replace(partial, target)
    return target


def load(path: Path) -> ctypes.CDLL:
    """Load a library `build` made and declare its functions."""
    library = ctypes.CDLL(str(path))
    for name, argtypes in _SIGNATURES.items():
        function = getattr(library, name)
        function.argtypes, function.restype = argtypes, None
    library.lbn_chunk.argtypes, library.lbn_chunk.restype = [], _I64
    library.chunk = int(library.lbn_chunk())  # windows per dL/dW chunk: sizes the scratch below
    for name in ("task", "ld", "slack", "max_in", "max_out"):  # chain.c's sizes: they size the buffers here
        getter = getattr(library, f"chain_{name}")
        getter.argtypes, getter.restype = [], _I64
        setattr(library, name, int(getter()))
    return library


#: Nesting depth of each switch's `with` blocks (see `disabled` and `layer_by_layer`).
_switches = {"disabled": 0, "layer_by_layer": 0}


@contextmanager
def _switched_on(name: str) -> Iterator[None]:
    _switches[name] += 1
    try:
        yield
    finally:
        _switches[name] -= 1


def disabled() -> AbstractContextManager[None]:
    """Within the block, `kernels()` returns None: the networks train on the torch reference path."""
    return _switched_on("disabled")


def layer_by_layer() -> AbstractContextManager[None]:
    """Within the block, `ChainWorkspace.plan` says no: the MNN trains one layer call at a time (benchmarks, tests)."""
    return _switched_on("layer_by_layer")


def kernels() -> ctypes.CDLL | None:
    """Return the loaded kernel library (built on first use), or None for the torch path."""
    return None if _switches["disabled"] else _library()


@functools.cache
def _library() -> ctypes.CDLL | None:
    if os.environ.get(ENV_SWITCH, "1") == "0":
        log.info("%s=0: networks use the torch BatchNorm path", ENV_SWITCH)
        return None
    torch.get_num_threads()  # torch (and its libgomp) are loaded before the library that links it
    try:
        compiler = _compiler()
        path = library_path(compiler)
        return load(path if path.exists() else build(path, compiler))
    except (NativeBuildError, OSError, subprocess.SubprocessError) as exc:
        log.warning("fused BatchNorm kernels unavailable, using the torch path: %s", exc)
        return None


def bn_forward(library: ctypes.CDLL, z: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor,
               bias: torch.Tensor, relu: bool, eps: float, momentum: float, running_mean: torch.Tensor,
               running_var: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Training-mode BatchNorm (→ ReLU) of z [C, B]; return y, mean, biased var, rstd [C].

    The running statistics are updated in place; `bias` (the Linear bias the product left out)
    enters only the running mean. float32 contiguous CPU tensors (the caller checks).
    """
    channels, batch = z.shape
    y = torch.empty_like(z)
    stats = torch.empty(3, channels)
    at, row = stats.data_ptr(), 4 * channels
    library.bn_forward(channels, batch, z.data_ptr(), gamma.data_ptr(), beta.data_ptr(), bias.data_ptr(), relu,
                       eps, momentum, y.data_ptr(), at, at + row, at + 2 * row, running_mean.data_ptr(),
                       running_var.data_ptr(), torch.get_num_threads())
    return y, stats[0], stats[1], stats[2]


def lbn_backward(library: ctypes.CDLL, h: torch.Tensor, z: torch.Tensor, y: torch.Tensor, mean: torch.Tensor,
                 rstd: torch.Tensor, gamma: torch.Tensor, grad_y: torch.Tensor,
                 relu: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Return dL/dz [J·out, B], dL/dW [J, out, in], dL/dγ, dL/dβ of the layer, given dL/dy (contiguous).

    h [J, in, B] is the layer's input (any strides), z and y what `bn_forward` saw and returned.
    """
    joints, n_in, batch = h.shape
    n_out = z.shape[0] // joints
    grad_z = torch.empty_like(z)
    grad_w = torch.empty(joints, n_out, n_in)
    grads = torch.empty(2, joints * n_out)
    scratch = torch.empty(joints * -(-batch // library.chunk) * n_out * n_in)
    threads = torch.get_num_threads()
    work = torch.empty(threads * (n_in + n_out) * library.chunk)
    at = grads.data_ptr()
    library.lbn_backward(joints, n_in, n_out, batch, h.data_ptr(), *h.stride(), z.data_ptr(), y.data_ptr(),
                         mean.data_ptr(), rstd.data_ptr(), gamma.data_ptr(), grad_y.data_ptr(), relu,
                         grad_z.data_ptr(), grad_w.data_ptr(), at, at + 4 * joints * n_out, scratch.data_ptr(),
                         work.data_ptr(), threads)
    return grad_z, grad_w, grads[0], grads[1]


def chain_fits(library: ctypes.CDLL, layers: Sequence[Any], head_weight: torch.Tensor) -> bool:
    """Return whether `chain_forward` takes this chain: widths within the kernel's limits, each
    layer's joints reading the previous layer's rows, one BatchNorm eps and momentum."""
    head_out, head_in = head_weight.shape[-2:]
    rows = None
    for layer in layers:
        joints, n_out, n_in = layer.weight.shape
        if n_in > library.max_in or n_out > library.max_out or (rows is not None and joints * n_in != rows):
            return False
        rows = joints * n_out
    same_norm = len({(layer.eps, layer.momentum) for layer in layers}) == 1
    return same_norm and head_in == rows and head_in <= library.max_in and head_out <= library.max_out


def chain_signature(modules: Sequence[torch.nn.Module]) -> tuple[Any, ...]:
    """Return what a `ChainPlan` of these modules (the layers, then the head) depends on: the modules,
    their BatchNorm settings, and every parameter's and buffer's address, shape, strides, dtype and
    device. Equal signatures: the plan built for one still describes the other.

    Reads the modules' parameter dicts directly: an nn.Module attribute lookup costs microseconds,
    and the plan exists to keep ~250 of them per step off the training loop.
    """
    key: list[Any] = []
    for module in modules:
        state = module.__dict__
        key += (id(module), state.get("eps"), state.get("momentum"), state.get("relu"))
        for tensor in (*module._parameters.values(), *module._buffers.values()):
            key += (tensor.data_ptr(), tensor.shape, tensor.stride(), tensor.dtype, tensor.is_cpu)
    return tuple(key)


def _plain_cpu_float32(tensor: torch.Tensor) -> bool:
    return tensor.dtype == torch.float32 and tensor.is_cpu and tensor.is_contiguous()


class ChainPlan:
    """One network's chain as the kernels see it, fixed while its `chain_signature` is: the layers
    and head, the parameters in the order their gradients come back, the sizes of every buffer,
    and the layout of the gradients in one flat tensor. The per-step path reads only this."""

    def __init__(self, layers: Sequence[Any], head: Any) -> None:
        self.layers, self.head = list(layers), head
        self.params: tuple[torch.Tensor, ...] = (head.weight, head.bias, *[
            p for layer in layers for p in (layer.weight, layer.bn_weight, layer.bn_bias)])
        self.counters = [layer.num_batches_tracked for layer in layers]
        self.eps, self.momentum = float(layers[0].eps), float(layers[0].momentum)
        self.channels = [layer.weight.shape[0] * layer.weight.shape[1] for layer in layers]
        self.first = layers[0].weight.shape[0] * layers[0].weight.shape[2]  # rows of the transposed windows
        self.head_out, self.head_in = head.weight.shape[-2:]
        self.widest = max(self.channels)
        self.largest = max([layer.weight.numel() for layer in layers] + [self.head_out * (self.head_in + 1)])
        self.weight_t = torch.empty(sum(layer.weight.numel() for layer in layers) + head.weight.numel())
        sizes = [p.numel() for p in self.params]
        self.grad_offsets = [4 * sum(sizes[:i]) for i in range(len(sizes))]  # in bytes
        self.grad_sizes = sizes
        # the shapes to view the flat gradient's parts as (None: 1-D already; a view costs ~7 µs here)
        self.grad_shapes = [p.shape if p.dim() != 1 else None for p in self.params]

    @staticmethod
    def build(library: ctypes.CDLL, layers: Sequence[Any], head: Any) -> ChainPlan | None:
        """Return the plan, or None where the kernel does not take the chain (see `chain_fits`) or a
        tensor it reads is not a contiguous CPU float32 one."""
        tensors = [head.weight, head.bias] + [t for layer in layers for t in (
            layer.weight, layer.bias, layer.bn_weight, layer.bn_bias, layer.running_mean, layer.running_var)]
        if not all(map(_plain_cpu_float32, tensors)) or not chain_fits(library, layers, head.weight):
            return None
        return ChainPlan(layers, head)

    def describe(self, state: Sequence[torch.Tensor]) -> tuple[ctypes.Array[ChainLayer], ChainHead]:
        """Return chain.c's descriptors of the layers and the head, reading `state` (see `new_state`)
        for the saved activations; the gradient pointers are set by `chain_backward`."""
        described = (ChainLayer * len(self.layers))()
        at = self.weight_t.data_ptr()
        for i, (slot, layer) in enumerate(zip(described, self.layers, strict=True)):
            joints, n_out, n_in = layer.weight.shape
            z, mean, rstd = state[1 + 3 * i: 4 + 3 * i]
            slot.joints, slot.n_in, slot.n_out, slot.relu = joints, n_in, n_out, int(layer.relu)
            slot.weight, slot.gamma, slot.beta = (t.data_ptr() for t in (layer.weight, layer.bn_weight, layer.bn_bias))
            slot.bias, slot.running_mean = layer.bias.data_ptr(), layer.running_mean.data_ptr()
            slot.running_var = layer.running_var.data_ptr()
            slot.z, slot.mean, slot.rstd = z.data_ptr(), mean.data_ptr(), rstd.data_ptr()
            slot.weight_t, at = at, at + 4 * layer.weight.numel()
        head = ChainHead(self.head_in, self.head_out, self.head.weight.data_ptr(), self.head.bias.data_ptr(), at)
        return described, head

    def new_state(self, library: ctypes.CDLL, tasks: int) -> list[torch.Tensor]:
        """Return fresh buffers for what one forward saves: the windows transposed into task blocks
        (with room past the last row, chain.c's SLACK, for whole blocks of rows), then each layer's
        z [tasks, channels, LD], batch mean and 1/σ."""
        saved = [torch.empty(tasks * self.first * library.ld + library.slack * library.ld)]
        saved[0][tasks * self.first * library.ld:].zero_()
        for channels in self.channels:
            saved += [torch.empty(tasks, channels, library.ld), torch.empty(channels), torch.empty(channels)]
        return saved


class _Lease:
    """Held by one forward's `ChainStep` while its saved activations live in a workspace."""


class ChainStep:
    """What one forward hands its backward: the library, workspace and plan it ran with, the batch
    and its number of tasks, the descriptors, the saved activations and the lease."""

    def __init__(self, library: ctypes.CDLL, workspace: ChainWorkspace, plan: ChainPlan, batch: int,
                 described: ctypes.Array[ChainLayer], head: ChainHead, state: list[torch.Tensor],
                 lease: _Lease | None) -> None:
        self.library, self.workspace, self.plan = library, workspace, plan
        self.batch, self.tasks = batch, -(-batch // library.task)
        self.described, self.head, self.state = described, head, state
        self.lease, self.from_workspace = lease, lease is not None


class ChainWorkspace:
    """A network's `ChainPlan` and the buffers of `chain_forward` / `chain_backward`, kept from one
    training step to the next.

    Fresh multi-megabyte buffers cost a page fault per 4 KiB on first touch, which took most of a
    step's time at batch 4096; rebuilding the plan and the descriptors took ~1 ms a step. The saved
    activations are lent to one forward at a time: while its lease lives (until its backward has
    run, or its graph is dropped), another forward gets fresh buffers and descriptors, so saved
    activations are never overwritten. Not copied with the network.
    """

    def __init__(self) -> None:
        self._signature: tuple[Any, ...] | None = None
        self._library: ctypes.CDLL | None = None
        self._plan: ChainPlan | None = None
        self._tasks = 0
        self._state: list[torch.Tensor] = []
        self._described: tuple[ctypes.Array[ChainLayer], ChainHead] | None = None
        self._lent: Callable[[], _Lease | None] = lambda: None
        self._scratch: dict[str, torch.Tensor] = {}

    def __deepcopy__(self, memo: dict[int, Any]) -> ChainWorkspace:
        return ChainWorkspace()

    def __getstate__(self) -> dict[str, Any]:
        return {}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__()  # type: ignore[misc]

    def plan(self, library: ctypes.CDLL, modules: Sequence[torch.nn.Module]) -> ChainPlan | None:
        """Return the plan of these modules (the layers, then the head), rebuilt only when their
        `chain_signature` changed; None where the kernel does not take them."""
        if _switches["layer_by_layer"]:
            return None
        signature = chain_signature(modules)
        if signature != self._signature or library is not self._library:  # a rebuilt library may size buffers anew
            self._plan = ChainPlan.build(library, modules[:-1], modules[-1])
            self._signature, self._library, self._tasks, self._state, self._described = signature, library, 0, [], None
        return self._plan

    def lend(self, library: ctypes.CDLL, plan: ChainPlan, batch: int) -> ChainStep:
        """Return a step over the workspace's saved-activation buffers and their descriptors, or
        over fresh ones while another forward still holds them."""
        tasks = -(-batch // library.task)
        if self._lent() is not None:
            state = plan.new_state(library, tasks)
            return ChainStep(library, self, plan, batch, *plan.describe(state), state, None)
        if tasks != self._tasks or self._described is None:
            self._state, self._tasks = plan.new_state(library, tasks), tasks
            self._described = plan.describe(self._state)
        lease = _Lease()
        self._lent = weakref.ref(lease)
        return ChainStep(library, self, plan, batch, *self._described, self._state, lease)

    def scratch(self, name: str, size: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Return a reusable buffer of `size` elements (contents undefined; only for one call)."""
        buffer = self._scratch.get(name)
        if buffer is None or buffer.numel() < size or buffer.dtype != dtype:
            buffer = self._scratch[name] = torch.empty(size, dtype=dtype)
        return buffer[:size]


def chain_forward(library: ctypes.CDLL, workspace: ChainWorkspace, plan: ChainPlan, x: torch.Tensor,
                  rows: torch.Tensor | None = None) -> tuple[torch.Tensor, ChainStep]:
    """Training-mode forward of the whole chain on windows x [B, J, in] (CPU float32, any strides),
    or on the windows x[rows] read where they lie (`rows` int64 [B], contiguous, every one a row of
    x: the caller checks); return logits [B, out] and the step `chain_backward` needs (hold it until
    the backward has run). Running statistics and the layers' num_batches_tracked are updated in place.
    """
    batch = x.shape[0] if rows is None else rows.shape[0]
    step = workspace.lend(library, plan, batch)
    logits = torch.empty(batch, plan.head_out)
    moments = workspace.scratch("moments", step.tasks * plan.widest * 3, torch.float64)
    windows = ChainInput(x.data_ptr(), *x.stride(), None if rows is None else rows.data_ptr())
    library.chain_forward(len(plan.layers), step.described, ctypes.byref(step.head), ctypes.byref(windows),
                          step.state[0].data_ptr(), batch, plan.eps, plan.momentum, logits.data_ptr(),
                          moments.data_ptr(), torch.get_num_threads())
    torch._foreach_add_(plan.counters, 1)
    return logits, step


def chain_backward(step: ChainStep, grad_logits: torch.Tensor) -> list[torch.Tensor]:
    """Return the gradients of `step.plan.params` (the head's W and b, then each layer's W, γ, β),
    views of one fresh flat tensor, from dL/dlogits [B, out]."""
    library, workspace, plan, batch, tasks = step.library, step.workspace, step.plan, step.batch, step.tasks
    flat = torch.empty(sum(plan.grad_sizes))
    at = [flat.data_ptr() + offset for offset in plan.grad_offsets]
    step.head.grad_weight, step.head.grad_bias = at[0], at[1]
    for i, slot in enumerate(step.described):
        slot.grad_weight, slot.grad_gamma, slot.grad_beta = at[2 + 3 * i: 5 + 3 * i]
    dy_a = workspace.scratch("dy_a", tasks * plan.widest * library.ld)
    dy_b = workspace.scratch("dy_b", tasks * plan.widest * library.ld)
    sums = workspace.scratch("sums", tasks * plan.widest * 2)
    parts = workspace.scratch("parts", tasks * plan.largest)
    grad_logits = grad_logits.contiguous()
    library.chain_backward(len(plan.layers), step.described, ctypes.byref(step.head), step.state[0].data_ptr(),
                           batch, grad_logits.data_ptr(), dy_a.data_ptr(), dy_b.data_ptr(), sums.data_ptr(),
                           parts.data_ptr(), torch.get_num_threads())
    return [part if shape is None else part.view(shape)
            for part, shape in zip(flat.split(plan.grad_sizes), plan.grad_shapes, strict=True)]
