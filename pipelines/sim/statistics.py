"""How different two units look through the nominal model: the friction seen in the observer residual.

During free motion τ_MOB ≈ τ_f + model mismatch. Per joint we fit the residual with
c₁ tanh(q̇/0.02) + c₂ q̇ + c₃ (Coulomb, viscous, offset: the fit of ../shared/tools/twin_vs_real.py)
and compare two recordings by the relative RMS difference of their fitted curves over the velocities
both used. `unit_difference` of two sessions of one unit is small (warm-up drift, other moves);
of two units it is large (manufacturing spread): later transfer-learning work relies on that gap.
"""

from __future__ import annotations

import numpy as np

from pipelines.data.recording import Recording

N_JOINTS = 6
SMOOTHING_RAD_S = 0.02


def _basis(v: np.ndarray) -> np.ndarray:
    return np.column_stack([np.tanh(v / SMOOTHING_RAD_S), v, np.ones_like(v)])


def friction_signature(recording: Recording) -> np.ndarray:
    """Return [6, 3] per-joint (Coulomb Nm, viscous Nm·s/rad, offset Nm) fitted to τ_MOB on free samples."""
    free = ~np.asarray(recording.collision, dtype=bool)
    v = np.asarray(recording.dq, dtype=np.float64)[free]
    r = np.asarray(recording.tau_mob, dtype=np.float64)[free]
    return np.array([np.linalg.lstsq(_basis(v[:, j]), r[:, j], rcond=None)[0] for j in range(N_JOINTS)])


def friction_fit_residual(recording: Recording) -> np.ndarray:
    """Return τ_MOB minus its per-joint Coulomb + viscous + offset fit on free motion, [n, 6] Nm."""
    v = np.asarray(recording.dq, dtype=np.float64)
    signature = friction_signature(recording)
    fit = np.column_stack([_basis(v[:, j]) @ signature[j] for j in range(N_JOINTS)])
    return np.asarray(recording.tau_mob, dtype=np.float64) - fit


def velocity_grid(a: Recording, b: Recording, points: int = 41) -> np.ndarray:
    """Return [points, 6] joint velocities (rad/s) spanning the 2nd–98th percentile both recordings used."""
    both = np.concatenate([np.asarray(a.dq, dtype=np.float64), np.asarray(b.dq, dtype=np.float64)])
    low, high = np.percentile(both, 2, axis=0), np.percentile(both, 98, axis=0)
    return np.linspace(low, high, points)


def unit_difference(a: Recording, b: Recording) -> np.ndarray:
    """Return per joint the relative RMS difference of the two fitted friction curves (0 = same).

    Difference RMS over the common velocity grid divided by the RMS of the mean curve; the offset
    (gravity mismatch at rest) is part of the curve.
    """
    grid = velocity_grid(a, b)
    sig_a, sig_b = friction_signature(a), friction_signature(b)
    out = np.empty(N_JOINTS)
    for j in range(N_JOINTS):
        basis = _basis(grid[:, j])
        fa, fb = basis @ sig_a[j], basis @ sig_b[j]
        out[j] = np.sqrt(np.mean((fa - fb) ** 2)) / max(np.sqrt(np.mean((0.5 * (fa + fb)) ** 2)), 1e-9)
    return out


def unit_to_unit_ratio(
    same_unit: list[tuple[Recording, Recording]], other_units: list[tuple[Recording, Recording]]
) -> tuple[float, float, float]:
    """Return (between-unit, within-unit difference, their ratio); means over joints and pairs."""
    within = float(np.mean([unit_difference(a, b).mean() for a, b in same_unit]))
    between = float(np.mean([unit_difference(a, b).mean() for a, b in other_units]))
    return between, within, between / max(within, 1e-12)
