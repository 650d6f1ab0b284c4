"""Joint friction of a geared arm: Coulomb, static (Stribeck), viscous, ripple, load and warm-up drift.

Per joint, the friction *magnitude* opposing a joint velocity q̇ (rad/s) is

    f(q̇) = (1 + ρ(q)) · [ s_c(θ) · (F_c + μ|τ_l| + (F_s − F_c) · exp(−(q̇/v_s)²)) · tanh(q̇/ε)
                          + s_v(θ) · F_v · q̇ ]

with F_c Coulomb, F_s static (breakaway), v_s the Stribeck velocity, ε a smoothing velocity (the
tanh stands in for sign(q̇)), F_v viscous, μ the load dependence on the joint torque τ_l,
ρ(q) = a_1 sin(n_1 q + φ_1) + a_2 sin(n_2 q + φ_2) the position-dependent ripple of a harmonic drive,
and s_c, s_v = 1 + excess · (1 − θ) the warm-up drift: a cold joint (warmth θ = 0) has more friction
than a warm one (θ = 1). The friction *torque* on the joint is τ_f = −f (DESIGN.md §3.1 convention
M q̈ + C q̇ + g = τ_m + τ_f + τ_ext).

The numpy functions broadcast over [n, 6] arrays; `friction_kernel` is the same formula for one
joint, compiled with numba for the twin's 1 kHz loop, and also returns ∂f/∂q̇ for the semi-implicit
step. All parameters are per joint arrays of length 6.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

import numba
import numpy as np
import platformdirs

N_JOINTS = 6
#: Packages whose compiled kernels call each other (their sources key the kernel cache).
_KERNEL_PACKAGES = ("dynamics", "sim")


def kernel_cache_root() -> Path:
    """Return the root of every compiled-kernel cache (NUMBA_CACHE_DIR, else the user cache folder)."""
    return Path(os.environ.get("NUMBA_CACHE_DIR") or platformdirs.user_cache_dir("cobot-fleet")) / "kernels"


def kernel_cache_folder() -> Path:
    """Return the folder of compiled-kernel caches, keyed by the sha256 of every kernel source file.

    numba's own cache only notices edits to the file of the cached function, not to the functions
    it calls in other files; keying the folder by all sources makes a stale kernel impossible.
    """
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256(numba.__version__.encode())
    for path in sorted(p for package in _KERNEL_PACKAGES for p in (root / package).glob("*.py")):
        digest.update(path.name.encode() + path.read_bytes())
    return kernel_cache_root() / digest.hexdigest()[:20]


def _configure_kernel_cache() -> None:
    folder = kernel_cache_folder()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        writable = os.access(folder, os.W_OK)
    except OSError:
        writable = False
    if not writable:
        folder = Path(tempfile.gettempdir()) / "cobot-fleet-kernels" / folder.name
        folder.mkdir(parents=True, exist_ok=True)
    numba.config.CACHE_DIR = str(folder)
    stale = time.time() - 7 * 86400  # caches of sources edited away a week ago
    for sibling in folder.parent.iterdir():
        if sibling != folder and sibling.is_dir() and sibling.stat().st_mtime < stale:
            shutil.rmtree(sibling, ignore_errors=True)


_configure_kernel_cache()


def compiled(fn: Callable) -> Callable:
    """Compile a numeric kernel with numba (nopython, no GIL), cached on disk by source content."""
    return numba.njit(cache=True, nogil=True)(fn)


@dataclass(frozen=True)
class FrictionParameters:
    """Per-joint friction parameters (arrays of 6); units in the field names."""

    coulomb_nm: np.ndarray
    static_nm: np.ndarray
    viscous_nms: np.ndarray
    stribeck_velocity: np.ndarray
    smoothing_velocity: np.ndarray
    load_coefficient: np.ndarray
    ripple_low_amplitude: np.ndarray
    ripple_low_cycles_per_rad: np.ndarray
    ripple_low_phase: np.ndarray
    ripple_high_amplitude: np.ndarray
    ripple_high_cycles_per_rad: np.ndarray
    ripple_high_phase: np.ndarray
    cold_coulomb_excess: np.ndarray
    cold_viscous_excess: np.ndarray

    def __post_init__(self) -> None:
        for f in fields(self):
            value = np.asarray(getattr(self, f.name), dtype=np.float64)
            if value.shape != (N_JOINTS,) or not np.all(np.isfinite(value)):
                raise ValueError(f"friction parameter {f.name} must be 6 finite values, got {value.tolist()}")
            object.__setattr__(self, f.name, value)
        positive = ("stribeck_velocity", "smoothing_velocity")
        for name in positive:
            if np.any(getattr(self, name) <= 0):
                raise ValueError(f"friction parameter {name} must be > 0, got {getattr(self, name).tolist()}")

    def as_matrix(self) -> np.ndarray:
        """Pack the parameters into a [14, 6] float64 array (row order = field order) for the kernel."""
        return np.ascontiguousarray(np.stack([getattr(self, f.name) for f in fields(self)]))

#: Row indices into FrictionParameters.as_matrix().
(_FC, _FS, _FV, _VS, _EPS, _MU, _A1, _N1, _P1, _A2, _N2, _P2, _DC, _DV) = range(14)


def zero_friction() -> FrictionParameters:
    """Return parameters of a frictionless arm (for observer checks with a perfect model)."""
    z, one = np.zeros(N_JOINTS), np.ones(N_JOINTS)
    return FrictionParameters(z, z, z, 0.05 * one, 0.01 * one, z, z, one, z, z, one, z, z, z)


def warmup_warmth(t_s: np.ndarray | float, start_warmth: float, time_constant_s: float) -> np.ndarray:
    """Return the joint warmth θ(t) in [0, 1]: θ0 rising exponentially towards 1 (time constant in s)."""
    t = np.asarray(t_s, dtype=np.float64)
    return 1.0 - (1.0 - start_warmth) * np.exp(-t / time_constant_s)


def ripple_factor(params: FrictionParameters, q: np.ndarray) -> np.ndarray:
    """Return 1 + ρ(q), the harmonic-drive ripple multiplying friction, for positions q (rad)."""
    low = params.ripple_low_amplitude * np.sin(params.ripple_low_cycles_per_rad * q + params.ripple_low_phase)
    high = params.ripple_high_amplitude * np.sin(
        params.ripple_high_cycles_per_rad * q + params.ripple_high_phase
    )
    return 1.0 + low + high


def friction_magnitude(
    params: FrictionParameters,
    qdot: np.ndarray,
    q: np.ndarray | None = None,
    load_nm: np.ndarray | None = None,
    warmth: np.ndarray | float = 1.0,
) -> np.ndarray:
    """Return f(q̇) in Nm, the friction opposing the joint velocity q̇ (rad/s); broadcasts over [n, 6].

    `q` (rad) adds the position ripple, `load_nm` the load-dependent Coulomb part, `warmth` θ the drift
    (a scalar, [n] or [n, 1] array).
    """
    v = np.asarray(qdot, dtype=np.float64)
    theta = np.asarray(warmth, dtype=np.float64)
    if theta.ndim == 1 and v.ndim == 2:
        theta = theta[:, None]
    s_c = 1.0 + params.cold_coulomb_excess * (1.0 - theta)
    s_v = 1.0 + params.cold_viscous_excess * (1.0 - theta)
    coulomb = params.coulomb_nm + (0.0 if load_nm is None else params.load_coefficient * np.abs(load_nm))
    stribeck = (params.static_nm - params.coulomb_nm) * np.exp(-((v / params.stribeck_velocity) ** 2))
    f = s_c * (coulomb + stribeck) * np.tanh(v / params.smoothing_velocity) + s_v * params.viscous_nms * v
    return f if q is None else ripple_factor(params, np.asarray(q, dtype=np.float64)) * f


def friction_torque(
    params: FrictionParameters,
    qdot: np.ndarray,
    q: np.ndarray | None = None,
    load_nm: np.ndarray | None = None,
    warmth: np.ndarray | float = 1.0,
) -> np.ndarray:
    """Return the friction torque τ_f = −f(q̇) in Nm acting on the joints (DESIGN.md §3.1 sign)."""
    return -friction_magnitude(params, qdot, q, load_nm, warmth)


@compiled
def friction_kernel(
    prm: np.ndarray, j: int, v: float, q: float, load: float, warmth: float
) -> tuple[float, float]:
    """Return (f, ∂f/∂q̇) for joint j at velocity v (rad/s), position q, load torque and warmth.

    `prm` is FrictionParameters.as_matrix(); the formula is the one of `friction_magnitude`.
    """
    cold = 1.0 - warmth
    s_c = 1.0 + prm[_DC, j] * cold
    s_v = 1.0 + prm[_DV, j] * cold
    ripple = (
        1.0
        + prm[_A1, j] * np.sin(prm[_N1, j] * q + prm[_P1, j])
        + prm[_A2, j] * np.sin(prm[_N2, j] * q + prm[_P2, j])
    )
    x = v / prm[_VS, j]
    e = np.exp(-x * x)
    delta = prm[_FS, j] - prm[_FC, j]
    level = prm[_FC, j] + prm[_MU, j] * abs(load) + delta * e
    th = np.tanh(v / prm[_EPS, j])
    f = s_c * level * th + s_v * prm[_FV, j] * v
    d_level = delta * e * (-2.0 * x / prm[_VS, j])
    slope = s_c * (level * (1.0 - th * th) / prm[_EPS, j] + d_level * th) + s_v * prm[_FV, j]
    return ripple * f, ripple * slope


@compiled
def friction_kernel_batch(
    prm: np.ndarray, v: np.ndarray, q: np.ndarray, load: np.ndarray, warmth: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Apply `friction_kernel` over [n, 6] arrays (warmth [n]); returns (f, ∂f/∂q̇) [n, 6]."""
    n = v.shape[0]
    f = np.empty((n, N_JOINTS))
    slope = np.empty((n, N_JOINTS))
    for k in range(n):
        for j in range(N_JOINTS):
            f[k, j], slope[k, j] = friction_kernel(prm, j, v[k, j], q[k, j], load[k, j], warmth[k])
    return f, slope


#: The least-squares friction terms of the model-based detector (reference/003 eq. 18), in row order.
FRICTION_TERMS = ("tau_c", "tau_rest", "tau_s", "beta1", "beta2")


def holding_sign(q_err: np.ndarray, dq_d: np.ndarray, reference_eps: float) -> np.ndarray:
    """Return sgn(τ_h): sign of q̇_d where the reference moves, else of the position error q_d − q."""
    return np.where(np.abs(dq_d) >= reference_eps, np.sign(dq_d), np.sign(q_err))


def friction_regressors(dq: np.ndarray, dq_d: np.ndarray, q_err: np.ndarray, velocity_eps: float,
                        reference_eps: float) -> np.ndarray:
    """Return eq. 18's regressors [n, 6, 5]: τ_f = X @ (τ_c, τ_rest, τ_s, β1, β2) per joint.

    The three regimes are disjoint, so one least-squares fit of this design fits each regime on
    its own samples: motion (τ_c, β1, β2), rest (τ_rest, the level held at q̇_d = 0, which eq. 18
    sets to τ_c) and breaking away (τ_s).
    """
    moving = np.abs(dq) >= velocity_eps
    at_rest = ~moving & (np.abs(dq_d) < reference_eps)
    breaking_away = ~moving & ~at_rest
    hold = holding_sign(q_err, dq_d, reference_eps)
    return np.stack([moving * np.sign(dq), at_rest * hold, breaking_away * hold, moving * dq**2, moving * dq],
                    axis=-1)


def fit_friction(tau_mob: np.ndarray, regressors: np.ndarray, rest_level: str = "coulomb") -> np.ndarray:
    """Least-squares fit of (τ_c, τ_rest, τ_s, β1, β2) per joint to τ_MOB on free motion; return [5, 6].

    `rest_level='coulomb'` is eq. 18 as printed (τ_rest = τ_c); 'fitted' keeps the rest level's own fit.
    """
    params = np.zeros((len(FRICTION_TERMS), N_JOINTS))
    for j in range(N_JOINTS):
        params[:, j] = np.linalg.lstsq(regressors[:, j, :], tau_mob[:, j], rcond=None)[0]
    if rest_level == "coulomb":
        params[1] = params[0]
    return params
