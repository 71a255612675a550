"""Per-step STL semantics, straight from the definitions: the test oracle and the exact
robustness the box radii rest on.

:func:`robustness_naive` is Eq. robust_STL (plus Until) evaluated recursively at one step with
Python loops (memoized per node and step); :func:`robustness_exact` is the same semantics with
every predicate in Fractions (:meth:`synth.arena.Arena.rho_exact`, Lemma 2);
:func:`satisfied_naive` is the Boolean semantics. A trace of Python floats (or
numpy values) is evaluated in floats, in the vectorized code's order; a predicate whose
signals all hold Fractions at that step is evaluated exactly (the exact checks' oracle). They
are deliberately simple and slow (Python numbers, one step at a time; the robustness memoizes
each node at each step, the Boolean semantics nothing); use
:func:`synth.robustness.robustness_trace` for real work. The only validation
is the range check: every signal must reach the last step at which the formula reads it (so
that a negative index never silently wraps around; a signal read only early, such as an
input, may be shorter than the states).
"""

from __future__ import annotations

from collections.abc import Mapping
from fractions import Fraction

from .errors import TraceError
from .stl import (
    Always,
    And,
    BoolConst,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Pred,
    Until,
    last_reads,
)
from .visitor import FormulaVisitor

__all__ = ["robustness_exact", "robustness_naive", "satisfied_naive"]

INF = float("inf")


def _check(phi: Formula, trace: Mapping, t: int) -> None:
    for p, last in last_reads(phi, t).items():
        for name, _ in p.terms:
            T = len(trace[name])
            if t < 0 or last >= T:
                raise TraceError(f"t={t}: the formula reads signal {name!r} at step {last}, "
                                 f"but the signal has T={T} steps (and t must be >= 0)")


def _lhs(p: Pred, trace: Mapping, t: int):
    """``sum c_i * s_i[t] - k``: exactly when every value is a Fraction, else in floats in the
    same order as the vectorized code."""
    vals = [trace[name][t] for name, _ in p.terms]
    if vals and all(isinstance(v, Fraction) for v in vals):
        return _exact_lhs(p, trace, t)
    total = 0.0
    for (_, c), v in zip(p.terms, vals, strict=True):
        total += float(c) * float(v)
    return total - float(p.const)


def _exact_lhs(p: Pred, trace: Mapping, t: int) -> Fraction:
    """``sum c_i * s_i[t] - k`` in Fractions."""
    return sum((c * trace[name][t] for name, c in p.terms), Fraction(0)) - p.const


def robustness_naive(phi: Formula, trace: Mapping, t: int):
    """``rho(phi, trace, t)`` by direct recursion on the definitions (slow; the oracle): a
    float, or a Fraction where the predicates it reads see only Fractions."""
    _check(phi, trace, t)
    return _Robustness(trace, exact=False).at(phi, t)


def robustness_exact(phi: Formula, trace: Mapping, t: int = 0) -> Fraction | float:
    """``rho(phi, trace, t)`` in exact arithmetic over a trace of Fractions (ints): every
    predicate is a Fraction, so the value is exact; ``+-inf`` (floats) only for subformulas
    of constant truth."""
    _check(phi, trace, t)
    return _Robustness(trace, exact=True).at(phi, t)


class _Robustness(FormulaVisitor):
    """Eq. robust_STL plus Until at one step: ``at(phi, t)``, memoized per (node, step)."""

    __slots__ = ("trace", "lhs", "memo")

    def __init__(self, trace: Mapping, exact: bool):
        self.trace, self.lhs = trace, _exact_lhs if exact else _lhs
        self.memo: dict[tuple[int, int], tuple[Formula, object]] = {}

    def at(self, phi: Formula, t: int):
        key = (id(phi), t)
        hit = self.memo.get(key)
        if hit is not None:
            return hit[1]
        r = self.visit(phi, t)
        self.memo[key] = (phi, r)  # keep phi alive so that its id is not reused
        return r

    def visit_bool_const(self, phi: BoolConst, t: int):
        return INF if phi.value else -INF

    def visit_pred(self, phi: Pred, t: int):
        d = self.lhs(phi, self.trace, t)
        return d if phi.sign > 0 else -d

    def visit_not(self, phi: Not, t: int):
        return -self.at(phi.arg, t)

    def visit_and(self, phi: And, t: int):
        return min(self.at(c, t) for c in phi.args)

    def visit_or(self, phi: Or, t: int):
        return max(self.at(c, t) for c in phi.args)

    def visit_implies(self, phi: Implies, t: int):
        return max(-self.at(phi.lhs, t), self.at(phi.rhs, t))

    def visit_always(self, phi: Always, t: int):
        return min(self.at(phi.arg, s) for s in range(t + phi.a, t + phi.b + 1))

    def visit_eventually(self, phi: Eventually, t: int):
        return max(self.at(phi.arg, s) for s in range(t + phi.a, t + phi.b + 1))

    def visit_until(self, phi: Until, t: int):
        # max over s in t+a..t+b of min(rho(rhs, s), min of rho(lhs) over t..s-1); the inner
        # min ("before", +inf while empty) runs along s
        best, before = -INF, INF
        for s in range(t, t + phi.b + 1):
            if s >= t + phi.a:
                best = max(best, min(self.at(phi.rhs, s), before))
            if s < t + phi.b:
                before = min(before, self.at(phi.lhs, s))
        return best


def satisfied_naive(phi: Formula, trace: Mapping, t: int) -> bool:
    """``(trace, t) |= phi`` in the Boolean semantics (``>=`` holds iff ``lhs - k >= 0``, ...)."""
    _check(phi, trace, t)
    return _Satisfied(trace).visit(phi, t)


class _Satisfied(FormulaVisitor):
    """The Boolean semantics at one step: ``visit(phi, t)``."""

    __slots__ = ("trace",)

    def __init__(self, trace: Mapping):
        self.trace = trace

    def visit_bool_const(self, phi: BoolConst, t: int) -> bool:
        return phi.value

    def visit_pred(self, phi: Pred, t: int) -> bool:
        d = _lhs(phi, self.trace, t)
        if phi.op == ">=":
            return d >= 0
        if phi.op == ">":
            return d > 0
        if phi.op == "<=":
            return -d >= 0
        return -d > 0

    def visit_not(self, phi: Not, t: int) -> bool:
        return not self.visit(phi.arg, t)

    def visit_and(self, phi: And, t: int) -> bool:
        return all(self.visit(c, t) for c in phi.args)

    def visit_or(self, phi: Or, t: int) -> bool:
        return any(self.visit(c, t) for c in phi.args)

    def visit_implies(self, phi: Implies, t: int) -> bool:
        return (not self.visit(phi.lhs, t)) or self.visit(phi.rhs, t)

    def visit_always(self, phi: Always, t: int) -> bool:
        return all(self.visit(phi.arg, s) for s in range(t + phi.a, t + phi.b + 1))

    def visit_eventually(self, phi: Eventually, t: int) -> bool:
        return any(self.visit(phi.arg, s) for s in range(t + phi.a, t + phi.b + 1))

    def visit_until(self, phi: Until, t: int) -> bool:
        return any(
            self.visit(phi.rhs, s) and all(self.visit(phi.lhs, u) for u in range(t, s))
            for s in range(t + phi.a, t + phi.b + 1)
        )
