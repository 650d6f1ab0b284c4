"""Input windows built one sample at a time, as a unit's control tick builds them (DESIGN §3.2).

The same windows as `windows.window_view` / `windows_at` (5 steps spaced 10 ms, layout
[6 joints, step·F + feature], float32), from a ring buffer of one window span: each sample's signals
are rounded to float32 as a recording stores them, its features (Ver1–Ver4, q_err = q_d − q and
q̇_err = q̇_d − q̇ in float32) are written into the ring, and the window ending at that sample is
gathered into a caller's buffer (e.g. the input bound to an onnxruntime session). A window is full
once its segment holds span + 1 samples; `reset` starts a new segment. Both steps are compiled, so
a tick pays two calls, not a dozen small numpy operations.
"""

from __future__ import annotations

import numpy as np

from pipelines.data.recording import N_JOINTS, SIGNALS
from pipelines.dynamics.friction import compiled
from pipelines.features.inputs import FeatureError, feature_names
from pipelines.features.windows import N_STEPS, window_spacing, window_span

_DIFFERENCES = {"q_err": ("q_d", "q"), "dq_err": ("dq_d", "dq")}


def feature_sources(version: str) -> tuple[np.ndarray, np.ndarray]:
    """Return, per feature of `version`, the signal index (SIGNALS order) and the one subtracted (−1: none)."""
    first, second = [], []
    for name in feature_names(version):
        a, b = _DIFFERENCES.get(name, (name, None))
        first.append(SIGNALS.index(a))
        second.append(-1 if b is None else SIGNALS.index(b))
    return np.asarray(first, dtype=np.int64), np.asarray(second, dtype=np.int64)


@compiled
def _stage(q: np.ndarray, dq: np.ndarray, q_d: np.ndarray, dq_d: np.ndarray, tau_m: np.ndarray,
           staged: np.ndarray) -> None:
    for j in range(staged.shape[1]):
        staged[0, j] = np.float32(q[j])
        staged[1, j] = np.float32(dq[j])
        staged[2, j] = np.float32(q_d[j])
        staged[3, j] = np.float32(dq_d[j])
        staged[4, j] = np.float32(tau_m[j])


@compiled
def _push_and_gather(staged: np.ndarray, tau_mob: np.ndarray, first: np.ndarray, second: np.ndarray,
                     ring: np.ndarray, slot: int, gather: np.ndarray, window: np.ndarray, full: bool) -> None:
    joints, n_features = ring.shape[0], ring.shape[2]
    for j in range(joints):
        staged[5, j] = np.float32(tau_mob[j])
    for f in range(n_features):
        a, b = first[f], second[f]
        for j in range(joints):
            ring[j, slot, f] = staged[a, j] if b < 0 else staged[a, j] - staged[b, j]
    if not full:
        return
    for s in range(gather.shape[0]):
        src = gather[s]
        for j in range(joints):
            for f in range(n_features):
                window[j, s * n_features + f] = ring[j, src, f]


class StreamingWindow:
    """One sample in, the window ending at it out: `stage(...)`, then `push(tau_mob) -> full`.

    `out`: float32 [6, 5F] buffer the window is written into (allocated when not given).
    """

    def __init__(self, version: str, rate_hz: float, out: np.ndarray | None = None) -> None:
        self.version = version
        self.first, self.second = feature_sources(version)
        self.spacing = window_spacing(rate_hz)
        self.span = window_span(self.spacing)
        width = N_STEPS * len(self.first)
        if out is None:
            out = np.zeros((N_JOINTS, width), dtype=np.float32)
        if out.shape != (N_JOINTS, width) or out.dtype != np.float32 or not out.flags.c_contiguous:
            raise FeatureError(f"window buffer must be contiguous float32 [{N_JOINTS}, {width}], "
                               f"got {out.dtype} {list(out.shape)}")
        self.window = out
        length = self.span + 1
        self.ring = np.zeros((N_JOINTS, length, len(self.first)), dtype=np.float32)
        offsets = np.arange(-self.span, 1, self.spacing)  # oldest step first
        self._gather = (np.arange(length)[:, None] + offsets[None, :]) % length  # [slot, steps]
        self.staged = np.zeros((len(SIGNALS), N_JOINTS), dtype=np.float32)
        self.reset()

    def reset(self) -> None:
        """Start a new segment: the next window is full only after span + 1 samples."""
        self.samples = 0

    def stage(self, q: np.ndarray, dq: np.ndarray, q_d: np.ndarray, dq_d: np.ndarray, tau_m: np.ndarray) -> None:
        """Take one sample's q, q_d (rad), q̇, q̇_d (rad/s), τ_m (Nm), rounded to float32 into `staged`."""
        _stage(q, dq, q_d, dq_d, tau_m, self.staged)

    def push(self, tau_mob: np.ndarray) -> bool:
        """Add the staged sample with its τ_MOB (Nm); return whether `window` now holds a full window."""
        slot = self.samples % (self.span + 1)
        self.samples += 1
        full = self.samples > self.span
        _push_and_gather(self.staged, tau_mob, self.first, self.second, self.ring, slot, self._gather[slot],
                         self.window, full)
        return full
