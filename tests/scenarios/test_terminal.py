"""The driving terminal condition is invariant under the safe action (scenarios.specs.GapSpec).

This is the premise of the recursive-feasibility claim in mpc.loop. Oracle: exact arithmetic
throughout -- states are Fractions, the next state is computed exactly from the model, and
membership in the terminal set (every lead behaviour the assumption allows keeps the braking
tail's requirements) is decided by the exact checker on a window with no planned steps. The
states are taken at the set's boundary (the smallest gap that is still terminal), where an
approximation error would show.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from mpc.loop import window_problem
from scenarios.library import get_scenario
from synth.exact import verify


def _in_terminal(sc, spec, sysm, x) -> bool:
    p = window_problem(sysm, spec, 0, None, x)
    return verify(p, [spec.tail] * p.horizon)


def _boundary_gap(sc, spec, sysm, v, vl) -> Fraction:
    lo, hi = Fraction(0), Fraction(400)
    for _ in range(48):  # to 1.4e-12 m: finer than the terms the proof accounts for
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if _in_terminal(sc, spec, sysm, (mid, v, vl)) else (mid, hi)
    return hi


@pytest.mark.parametrize("hz", [5, 10])
def test_terminal_set_is_invariant_under_the_safe_action(hz):
    sc = get_scenario("follow").with_settings({"policy_frequency": str(hz),
                                                "simulation_frequency": str(3 * hz)})
    spec, sysm = sc.spec(), sc.system()
    A, B, C = (np.array(M, dtype=object) for M in (sysm.A_exact, sysm.B_exact, sysm.C_exact))
    T = Fraction(1, hz)
    rng = np.random.default_rng(hz)
    speeds = [(Fraction(0), Fraction(0)), (Fraction(1, 2), Fraction(0)),
              (Fraction(35), Fraction(0)), (Fraction(30), Fraction(25))]
    speeds += [(Fraction(round(rng.uniform(0, 35), 2)), Fraction(round(rng.uniform(0, 35), 2)))]
    if hz == 10:  # twice the look-ahead: the stopping cases only
        speeds = speeds[:3]
    for v, vl in speeds:
        gap = _boundary_gap(sc, spec, sysm, v, vl)
        x = np.array([gap, v, vl], dtype=object)
        assert _in_terminal(sc, spec, sysm, tuple(x))
        s = Fraction(float(spec.safe_action(np.array([float(c) for c in x]))[0]))
        for al in (Fraction(-6), Fraction(0), Fraction(3), Fraction(-1, 3)):
            al = max(al, -vl / T)  # the assumption: the lead never reverses
            x1 = A.dot(x) + B[:, 0] * s + C[:, 0] * al
            assert x1[0] >= 5 and 0 <= x1[1] <= 40  # the guarantee at the next step
            assert _in_terminal(sc, spec, sysm, tuple(x1)), (hz, x, al, x1)
