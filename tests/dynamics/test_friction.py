"""Friction models of the twin: the compiled kernel, the numpy formula and their physics."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from pipelines.dynamics.friction import (
    FrictionParameters,
    friction_kernel,
    friction_kernel_batch,
    friction_magnitude,
    friction_torque,
    kernel_cache_folder,
    ripple_factor,
    warmup_warmth,
    zero_friction,
)


def _params(**changes: float) -> FrictionParameters:
    six = np.ones(6)
    values = dict(
        coulomb_nm=10 * six,
        static_nm=14 * six,
        viscous_nms=20 * six,
        stribeck_velocity=0.03 * six,
        smoothing_velocity=0.004 * six,
        load_coefficient=0.02 * six,
        ripple_low_amplitude=0.06 * six,
        ripple_low_cycles_per_rad=2 * six,
        ripple_low_phase=0.3 * six,
        ripple_high_amplitude=0.03 * six,
        ripple_high_cycles_per_rad=240 * six,
        ripple_high_phase=1.1 * six,
        cold_coulomb_excess=0.1 * six,
        cold_viscous_excess=0.25 * six,
    )
    values.update({k: v * six for k, v in changes.items()})
    return FrictionParameters(**values)


def test_kernel_matches_numpy_formula() -> None:
    rng = np.random.default_rng(0)
    params = _params()
    v, q, load = rng.normal(0, 0.5, (500, 6)), rng.uniform(-3, 3, (500, 6)), rng.normal(0, 50, (500, 6))
    warmth = rng.uniform(0, 1, 500)
    f, _ = friction_kernel_batch(params.as_matrix(), v, q, load, warmth)
    np.testing.assert_allclose(f, friction_magnitude(params, v, q, load, warmth), rtol=1e-12, atol=1e-12)


def test_kernel_slope_is_the_velocity_derivative() -> None:
    params, prm = _params(), _params().as_matrix()
    for v in (-0.5, -0.04, -0.003, 0.0, 0.001, 0.02, 0.3, 1.5):
        h = 1e-7
        numeric = (
            friction_kernel(prm, 2, v + h, 0.4, 30.0, 0.5)[0]
            - friction_kernel(prm, 2, v - h, 0.4, 30.0, 0.5)[0]
        )
        _, slope = friction_kernel(prm, 2, v, 0.4, 30.0, 0.5)
        assert slope == pytest.approx(numeric / (2 * h), rel=1e-4, abs=1e-3), v
    assert (
        friction_kernel(prm, 0, 0.0, 0.0, 0.0, 1.0)[1] > 1000.0
    )  # stiff near rest: why the step is implicit
    assert params.coulomb_nm[0] == 10.0


def test_friction_opposes_motion_and_is_odd_without_ripple() -> None:
    params = _params(ripple_low_amplitude=0.0, ripple_high_amplitude=0.0)
    v = np.linspace(-2, 2, 401)[:, None] * np.ones(6)
    tau = friction_torque(params, v)
    assert np.all(tau[v > 0] < 0) and np.all(tau[v < 0] > 0)
    np.testing.assert_allclose(friction_magnitude(params, -v), -friction_magnitude(params, v), atol=1e-12)
    assert friction_magnitude(params, np.zeros(6)) == pytest.approx(np.zeros(6))


def test_coulomb_viscous_and_stribeck_levels() -> None:
    params = _params(ripple_low_amplitude=0.0, ripple_high_amplitude=0.0)
    fast = friction_magnitude(params, np.full(6, 1.0))
    np.testing.assert_allclose(fast, 10.0 + 20.0 * 1.0, rtol=1e-6)  # Coulomb + viscous well past v_s
    slow = friction_magnitude(params, np.linspace(0, 0.1, 2001)[:, None] * np.ones(6))
    assert slow.max() == pytest.approx(14.0, rel=0.05)  # the breakaway peak near rest is the static level
    assert slow.max() > friction_magnitude(params, np.full(6, 0.1))[0] - 20 * 0.1 + 2.0


def test_load_and_warmup_raise_friction() -> None:
    params = _params(ripple_low_amplitude=0.0, ripple_high_amplitude=0.0)
    v = np.full(6, 0.5)
    assert np.all(
        friction_magnitude(params, v, load_nm=np.full(6, 100.0)) > friction_magnitude(params, v) + 1.9
    )
    cold, warm = friction_magnitude(params, v, warmth=0.0), friction_magnitude(params, v, warmth=1.0)
    np.testing.assert_allclose(cold - warm, 0.1 * 10.0 + 0.25 * 20.0 * 0.5, rtol=1e-3)
    assert warmup_warmth(0.0, 0.3, 600.0) == pytest.approx(0.3)
    assert warmup_warmth(600.0, 0.3, 600.0) == pytest.approx(1 - 0.7 / np.e)
    assert warmup_warmth(1e6, 0.3, 600.0) == pytest.approx(1.0)


def test_ripple_depends_on_position() -> None:
    params = _params()
    q = np.linspace(0, 2 * np.pi, 1000)[:, None] * np.ones(6)
    factor = ripple_factor(params, q)
    assert factor.min() < 0.93 and factor.max() > 1.07
    assert abs(factor.mean() - 1.0) < 0.01


def test_zero_friction_is_zero() -> None:
    v = np.random.default_rng(1).normal(0, 1, (50, 6))
    assert np.all(friction_magnitude(zero_friction(), v, q=v, load_nm=v, warmth=0.0) == 0.0)


def test_bad_parameters_are_named() -> None:
    with pytest.raises(ValueError, match="coulomb_nm"):
        _params().__class__(**{**_params().__dict__, "coulomb_nm": np.ones(5)})
    with pytest.raises(ValueError, match="smoothing_velocity"):
        _params(smoothing_velocity=0.0)


def test_compiled_kernels_are_cached_by_source_content_without_changing_numbas_settings() -> None:
    import os
    import subprocess
    import sys

    folder = kernel_cache_folder()
    assert folder == kernel_cache_folder() and len(folder.name) == 20
    assert numba.config.CACHE_DIR == os.environ.get("NUMBA_CACHE_DIR", "")  # importing changed nothing
    friction_kernel(_params().as_matrix(), 0, 0.1, 0.0, 0.0, 1.0)
    assert any(folder.rglob("*friction_kernel*.nbi")), f"no cached kernel under {folder}"
    probe = ("import numba, pipelines.sim; print(repr(numba.config.CACHE_DIR))")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    shown = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, env=env)
    assert shown.stdout.strip() == "''"

