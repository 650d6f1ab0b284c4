"""The networks' training kernels (batchnorm.c), compiled on first use and called through ctypes.

A training step of the MNN at the batch sizes we train with is bound by the number of torch calls
and memory passes rather than by arithmetic: the torch BatchNorm of `nn._LinearBatchNormTrain`
makes about ten elementwise passes per layer and direction, and torch.bmm is slow for dL/dW (a
product over the long batch axis). `batchnorm.c` does the BatchNorm forward in one call per layer
and the BatchNorm backward plus dL/dW in one more, each channel's row start to end in cache;
torch.bmm still does z = W h and dL/dh. Results do not depend on the number of threads.

The shared object is built with the C compiler Python was built with (`cc` otherwise), OpenMP
(resolving to the libgomp torch has already loaded), into the kernel cache folder under a name
keyed by the source, the compiler, the flags and the CPU's feature flags; it is written under a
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
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

from pipelines.dynamics.friction import kernel_cache_root

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("batchnorm.c")
FLAGS = ("-O3", "-march=native", "-ffp-contract=fast", "-fno-math-errno", "-fopenmp", "-fPIC", "-shared")
#: Environment switch: "0" forces the torch reference path.
ENV_SWITCH = "COBOT_FLEET_NATIVE"

_I64, _PTR, _F32, _INT = ctypes.c_int64, ctypes.c_void_p, ctypes.c_float, ctypes.c_int
_SIGNATURES = {
    "bn_forward": [_I64, _I64] + [_PTR] * 4 + [_INT, _F32, _F32] + [_PTR] * 6 + [_INT],
    "lbn_backward": [_I64] * 4 + [_PTR] + [_I64] * 3 + [_PTR] * 6 + [_INT] + [_PTR] * 6 + [_INT],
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
    digest = hashlib.sha256(SOURCE.read_bytes())
    for part in (compiler, *FLAGS):
        digest.update(part.encode() + b"\0")
    digest.update(_cpu_flags())
    return kernel_cache_root() / "native" / f"batchnorm-{digest.hexdigest()[:20]}.so"


def build(target: Path, compiler: str) -> Path:
    """Compile SOURCE into `target` (atomically: temporary name, then rename); return `target`."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as scratch:
        partial = Path(scratch) / target.name
        result = subprocess.run([compiler, *FLAGS, str(SOURCE), "-o", str(partial), "-lm"],
                                capture_output=True, text=True, timeout=120)
        if result.returncode != 0:
            raise NativeBuildError(f"{compiler} failed on {SOURCE.name}: {result.stderr.strip()[-2000:]}")
        os.replace(partial, target)
    return target


def _load(path: Path) -> ctypes.CDLL:
    library = ctypes.CDLL(str(path))
    for name, argtypes in _SIGNATURES.items():
        function = getattr(library, name)
        function.argtypes, function.restype = argtypes, None
    library.lbn_chunk.argtypes, library.lbn_chunk.restype = [], _I64
    library.chunk = int(library.lbn_chunk())  # windows per dL/dW chunk: sizes the scratch below
    return library


_disabled = 0


@contextmanager
def disabled() -> Iterator[None]:
    """Within the block, `kernels()` returns None: the networks train on the torch reference path."""
    global _disabled
    _disabled += 1
    try:
        yield
    finally:
        _disabled -= 1


def kernels() -> ctypes.CDLL | None:
    """Return the loaded kernel library (built on first use), or None for the torch path."""
    return None if _disabled else _library()


@functools.cache
def _library() -> ctypes.CDLL | None:
    if os.environ.get(ENV_SWITCH, "1") == "0":
        log.info("%s=0: networks use the torch BatchNorm path", ENV_SWITCH)
        return None
    torch.get_num_threads()  # torch (and its libgomp) are loaded before the library that links it
    try:
        compiler = _compiler()
        path = library_path(compiler)
        return _load(path if path.exists() else build(path, compiler))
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
