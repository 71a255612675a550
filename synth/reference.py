"""Naive per-step STL semantics, straight from the definitions: the test oracle.

:func:`robustness_naive` is Eq. robust_STL (plus Until) evaluated recursively at one step with
Python loops; :func:`satisfied_naive` is the Boolean semantics. A trace of Python floats (or
numpy values) is evaluated in floats, in the vectorized code's order; a predicate whose
signals all hold Fractions at that step is evaluated exactly (the exact checks' oracle). Both
are deliberately simple and slow (``G[0,100] F[0,100] p`` costs ~10^4 predicate evaluations
per step); use :func:`synth.robustness.robustness_trace` for real work. The only validation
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
    read_times,
)

__all__ = ["robustness_naive", "satisfied_naive"]

INF = float("inf")


def _check(phi: Formula, trace: Mapping, t: int) -> None:
    for p, ts in read_times(phi, t).items():
        last = max(ts)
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
        return sum((c * v for (_, c), v in zip(p.terms, vals, strict=True)),
                   Fraction(0)) - p.const
    total = 0.0
    for (_, c), v in zip(p.terms, vals, strict=True):
        total += float(c) * float(v)
    return total - float(p.const)


def robustness_naive(phi: Formula, trace: Mapping, t: int) -> float:
    """``rho(phi, trace, t)`` by direct recursion on the definitions (slow; the oracle)."""
    _check(phi, trace, t)
    return _rho(phi, trace, t)


def _rho(phi: Formula, tr: Mapping, t: int) -> float:
    if isinstance(phi, BoolConst):
        return INF if phi.value else -INF
    if isinstance(phi, Pred):
        d = _lhs(phi, tr, t)
        return d if phi.sign > 0 else -d
    if isinstance(phi, Not):
        return -_rho(phi.arg, tr, t)
    if isinstance(phi, And):
        return min(_rho(c, tr, t) for c in phi.args)
    if isinstance(phi, Or):
        return max(_rho(c, tr, t) for c in phi.args)
    if isinstance(phi, Implies):
        return max(-_rho(phi.lhs, tr, t), _rho(phi.rhs, tr, t))
    if isinstance(phi, Always):
        return min(_rho(phi.arg, tr, s) for s in range(t + phi.a, t + phi.b + 1))
    if isinstance(phi, Eventually):
        return max(_rho(phi.arg, tr, s) for s in range(t + phi.a, t + phi.b + 1))
    if isinstance(phi, Until):
        best = -INF
        for s in range(t + phi.a, t + phi.b + 1):
            before = min((_rho(phi.lhs, tr, u) for u in range(t, s)), default=INF)
            best = max(best, min(_rho(phi.rhs, tr, s), before))
        return best
    raise TypeError(f"unknown formula node {type(phi).__name__}")


def satisfied_naive(phi: Formula, trace: Mapping, t: int) -> bool:
    """``(trace, t) |= phi`` in the Boolean semantics (``>=`` holds iff ``lhs - k >= 0``, ...)."""
    _check(phi, trace, t)
    return _sat(phi, trace, t)


def _sat(phi: Formula, tr: Mapping, t: int) -> bool:
    if isinstance(phi, BoolConst):
        return phi.value
    if isinstance(phi, Pred):
        d = _lhs(phi, tr, t)
        if phi.op == ">=":
            return d >= 0
        if phi.op == ">":
            return d > 0
        if phi.op == "<=":
            return -d >= 0
        return -d > 0
    if isinstance(phi, Not):
        return not _sat(phi.arg, tr, t)
    if isinstance(phi, And):
        return all(_sat(c, tr, t) for c in phi.args)
    if isinstance(phi, Or):
        return any(_sat(c, tr, t) for c in phi.args)
    if isinstance(phi, Implies):
        return (not _sat(phi.lhs, tr, t)) or _sat(phi.rhs, tr, t)
    if isinstance(phi, Always):
        return all(_sat(phi.arg, tr, s) for s in range(t + phi.a, t + phi.b + 1))
    if isinstance(phi, Eventually):
        return any(_sat(phi.arg, tr, s) for s in range(t + phi.a, t + phi.b + 1))
    if isinstance(phi, Until):
        return any(
            _sat(phi.rhs, tr, s) and all(_sat(phi.lhs, tr, u) for u in range(t, s))
            for s in range(t + phi.a, t + phi.b + 1)
        )
    raise TypeError(f"unknown formula node {type(phi).__name__}")
