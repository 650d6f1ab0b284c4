"""Unit-to-unit difference is real: units differ through the nominal model far more than sessions do."""

from __future__ import annotations

import numpy as np

from pipelines.sim import Session, simulate, twin_config
from pipelines.sim.statistics import friction_signature, unit_difference, unit_to_unit_ratio

SECONDS = 60.0


def _eol(serial: str, session: str):
    """A unit running the station's motion program 'eol-1' (the same moves on every unit)."""
    return simulate(
        twin_config("ur5"), Session(serial, 5, "free_motion", 2.0, SECONDS, session=session, program="eol-1")
    )


def test_units_differ_far_more_than_two_sessions_of_one_unit_on_the_same_program() -> None:
    a1, a2, b, c = (
        _eol("U2U-A", "day-1"),
        _eol("U2U-A", "day-2"),
        _eol("U2U-B", "day-1"),
        _eol("U2U-C", "day-1"),
    )
    np.testing.assert_array_equal(a1.q_d, b.q_d)
    assert a1.header.extra["start_warmth"] != a2.header.extra["start_warmth"]
    between, within, ratio = unit_to_unit_ratio([(a1, a2)], [(a1, b), (a1, c), (b, c)])
    print(
        f"\nsame program: friction seen in τ_MOB differs by {between:.3f} between units, "
        f"{within:.3f} between two sessions of one unit (relative RMS), ratio {ratio:.2f}"
    )
    assert ratio > 2.5
    assert unit_difference(a1, a1).max() == 0.0


def test_units_differ_more_than_sessions_even_with_different_moves(simulated) -> None:
    a1, a2 = (simulated("ur5", "U2U-A", "free_motion", 2.0, SECONDS, session=s) for s in ("s1", "s2"))
    b, c = (
        simulated("ur5", serial, "free_motion", 2.0, SECONDS, session="s1") for serial in ("U2U-B", "U2U-C")
    )
    between, within, ratio = unit_to_unit_ratio([(a1, a2)], [(a1, b), (a1, c), (b, c)])
    print(f"\nown random moves: between units {between:.3f}, within a unit {within:.3f}, ratio {ratio:.2f}")
    assert ratio > 1.5


def test_signature_recovers_the_friction_order_of_magnitude(simulated) -> None:
    rec = simulated("ur5", "U2U-A", "free_motion", 2.0, SECONDS, session="s1")
    signature = friction_signature(rec)
    coulomb, viscous = -signature[:, 0], -signature[:, 1]  # τ_f opposes q̇: negative coefficients
    assert np.all((coulomb > 0.5) & (coulomb < 15.0)) and np.all((viscous > 0.5) & (viscous < 20.0))
