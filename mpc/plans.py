"""Plans along the model's nominal (``w = 0``) prediction, in exact arithmetic: the safe
maneuver, "a first input, then the safe maneuver" (the hints of the open-loop tier), and the
previous plan shifted by one step with the safe maneuver appended (the recursive-feasibility
candidate; proof: docs/design.md, section 'Recursive feasibility').

The prediction is exact (rationals from the observed floats): the safe action's stopping input
is matched to the speed it stops, and a float prediction's absolute error (1e-16 of the speed
it started from) would exceed the creep speed that the stopping input leaves after two steps,
reversing the car by 1e-17 m/s.
"""

from __future__ import annotations

import math
from fractions import Fraction
from functools import cached_property

import numpy as np

import synth
from synth.exact import exact_value
from synth.systems import LinearSystem, step_exact

from .spec import Spec


class Plans:
    """The plans of ``spec`` on ``system``: inputs clipped into U, ``tail`` the look-ahead's
    fixed inputs (M, n_u)."""

    def __init__(self, system: LinearSystem, spec: Spec) -> None:
        self.system, self.spec = system, spec
        sets = [synth.systems.make_set(spec.bounds[n]) for n in system.inputs]
        self._u_lim = (np.array([float(s.lo) for s in sets]),
                       np.array([float(s.hi) for s in sets]))
        M = spec.lookahead(system)
        self.tail = (np.tile(np.asarray(spec.tail, float), (M, 1)) if M
                     else np.zeros((0, system.n_u)))

    def clip(self, plan) -> np.ndarray:
        """An (H, n_u) plan clipped into the input sets."""
        return np.clip(np.array(plan, float, ndmin=2), *self._u_lim)

    def safe_action(self, x) -> np.ndarray:
        """``Spec.safe_action`` at ``x``, clipped into U."""
        return self.clip(np.asarray(self.spec.safe_action(x), float).reshape(1, -1))[0]

    def safe_plan(self, x, H: int) -> np.ndarray:
        """``spec.safe_action`` applied along the nominal prediction."""
        return self.then_safe(x, None, H)

    def then_safe(self, x, first, H: int) -> np.ndarray:
        """``first`` (or the safe action when ``None``), then ``spec.safe_action`` along the
        nominal prediction (exact, module docstring): an (H, n_u) plan.

        The prediction is :func:`synth.systems.step_exact` in integers: the state is
        ``X / den`` with integer ``X`` (no gcd at each operation), and the safe action reads
        the floats nearest to it (``X_i / den`` is correctly rounded, as ``float`` of the
        reduced Fraction is)."""
        DA, Ai, Bi, ci = self._ints
        n, m = self.system.n_x, self.system.n_u
        plan = np.zeros((H, m))
        xs = [exact_value(v) for v in x]
        den = math.lcm(1, *(v.denominator for v in xs))
        X = [v.numerator * (den // v.denominator) for v in xs]
        for t in range(H):
            if t == 0 and first is not None:
                plan[t] = self.clip(np.asarray(first, float).reshape(1, -1))[0]
            else:
                plan[t] = self.safe_action(np.array([v / den for v in X]))
            us = [Fraction(float(v)) for v in plan[t]]
            du = math.lcm(1, *(v.denominator for v in us))
            U = [v.numerator * (du // v.denominator) for v in us]
            # x' = A x + B u + c with x = X / den, u = U / du, A = Ai / DA (B, c likewise):
            # x' = (Ai X du + den Bi U + den du ci) / (DA den du)
            X = [sum(a * v for a, v in zip(Ai[r], X, strict=True) if a) * du
                 + den * sum(b * v for b, v in zip(Bi[r], U, strict=True) if b)
                 + den * du * ci[r] for r in range(n)]
            den *= DA * du
        return plan

    @cached_property
    def _ints(self) -> tuple:
        """``A``, ``B``, ``c`` over one common denominator ``DA``, as integers (made once)."""
        sysm = self.system
        A, B, c = sysm.A_exact, sysm.B_exact, sysm.c_exact
        DA = math.lcm(1, *(v.denominator for M in (A, B) for r in M for v in r),
                      *(v.denominator for v in c))

        def ints(row):
            return [v.numerator * (DA // v.denominator) for v in row]
        return DA, [ints(r) for r in A], [ints(r) for r in B], ints(c)

    def shifted(self, plan: list[tuple] | None, safe_from: int, x,
                H: int) -> tuple[list[tuple] | None, int]:
        """The previous ``plan`` (exact rows) without its executed first input, with the safe
        action appended, exact, and the row from which it follows the safe law (``None, 0``
        without a previous plan).

        The rows that followed the safe action (from ``safe_from`` on) are recomputed along
        the nominal prediction from ``x``: in a model-exact world that reproduces them
        exactly (the safe action depends only on what the disturbance cannot move), and in a
        world with float noise in the observation it keeps, e.g., a stopping input matched to
        the speed actually reached, where a stale one could reverse the car by 1e-16 m/s."""
        if plan is None:
            return None, 0
        keep = max(safe_from - 1, 0)
        rest = [tuple(r) for r in plan[1:1 + keep]]
        xk = [exact_value(v) for v in x]
        for row in rest:
            xk = step_exact(self.system, xk, row)
        rows = rest + [tuple(Fraction(float(v)) for v in r)
                       for r in self.then_safe(xk, None, H - len(rest))]
        return rows, keep


__all__ = ["Plans"]
