"""The guards of the affine search's candidate query: ``rho(phi, u(theta, w*), w*) >= m`` over
a folded trace (exact numbers where the run is fixed, linear terms in theta elsewhere), for a
margin variable or a number ``m`` (:class:`synth.smt.Threshold` semantics; a test checks it
against :func:`synth.smt.at_least` and the numeric robustness).

It is :func:`synth.smt.at_least` specialised to the candidate query: min/max commute with
thresholds and negation flips the sense, and a predicate ``k (S + c0) >= m`` (``S`` its
symbolic terms) becomes one comparison of ``S`` (plus ``-+m`` for a variable ``m``) with one
constant, built by :data:`synth.smt.CACHED`. The terms differ from ``at_least``'s (which
keeps ``rho`` and the threshold on two sides); Z3's models, and so the strategies the
receding-horizon loop plays, depend on them, so this encoding is kept as it was measured.
"""

from __future__ import annotations

from fractions import Fraction

import z3

from ..errors import InputError
from ..smt import CACHED, Threshold, add, conjunction, disjunction
from ..stl import Always, And, BoolConst, Eventually, Formula, Implies, Not, Or, Pred, Until

__all__ = ["guard"]


def guard(phi: Formula, trace: dict, m: z3.ArithRef | Fraction, memo: dict) -> z3.BoolRef:
    """``rho(phi, 0) >= m`` on ``trace`` for a Z3 variable (a :class:`~synth.smt.Threshold`'s
    ``var``) or an exact number ``m``. ``memo`` is the caller's memo of this guard (per node,
    step and sense); its entry ``"-m"`` (the term ``-m``, built once) may be carried from guard
    to guard of one query."""
    return _ge(phi, trace, 0, m, 1, memo)


def _ge(phi: Formula, tr: dict, t: int, m, sense: int, memo: dict) -> z3.BoolRef:
    """``sense * rho(phi, t) >= m`` (memoized per node, step and sense)."""
    key = (id(phi), t, sense)
    hit = memo.get(key)
    if hit is not None:
        return hit[1]

    def rec(f, k, sg=sense):
        return _ge(f, tr, k, m, sg, memo)

    def both(xs, conj):
        xs = list(xs)
        return conjunction(xs) if conj else disjunction(xs)

    if isinstance(phi, BoolConst):
        out = z3.BoolVal(phi.value == (sense > 0))
    elif isinstance(phi, Pred):
        out = _pred_ge(phi, tr, t, m, sense * phi.sign, memo)
    elif isinstance(phi, Not):
        out = rec(phi.arg, t, -sense)
    elif isinstance(phi, (And, Or)):
        out = both((rec(c, t) for c in phi.args), isinstance(phi, And) == (sense > 0))
    elif isinstance(phi, Implies):
        out = both([rec(phi.lhs, t, -sense), rec(phi.rhs, t)], sense < 0)
    elif isinstance(phi, (Always, Eventually)):
        out = both((rec(phi.arg, k) for k in range(t + phi.a, t + phi.b + 1)),
                   isinstance(phi, Always) == (sense > 0))
    elif isinstance(phi, Until):
        opts = [both([rec(phi.rhs, k)] + [rec(phi.lhs, j) for j in range(t, k)], sense > 0)
                for k in range(t + phi.a, t + phi.b + 1)]
        out = both(opts, sense < 0)
    else:
        raise InputError(f"unknown formula node {type(phi).__name__}")
    memo[key] = (phi, out)  # keep phi alive so that its id is not reused
    return out


def _pred_ge(p: Pred, tr: dict, t: int, m, k: int, memo: dict) -> z3.BoolRef:
    """``k (S + c0) >= m`` for the predicate ``S + c0 = sum c_i s_i(t) - const`` (``S`` its
    symbolic part) and ``k = +-1``: for a number ``m``, ``S >= m - c0`` (``k = 1``) or ``S <=
    -m - c0``; for a variable, ``S - m >= -c0`` or ``S + m <= -c0``."""
    terms: list[z3.ArithRef] = []
    c0 = -p.const
    for n, c in p.terms:
        x = tr[n][t]
        if isinstance(x, Fraction):
            c0 += c * x
        else:
            terms.append(CACHED.scaled(c, x))
    if isinstance(m, Fraction):
        if not terms:
            return z3.BoolVal(k * c0 >= m)
        rhs = k * m - c0
    else:
        if k > 0 and "-m" not in memo:
            memo["-m"] = (-Threshold(m)).term()
        terms.append(memo["-m"] if k > 0 else m)
        rhs = -c0
    lhs = terms[0] if len(terms) == 1 else add(terms)
    mk = z3.z3core.Z3_mk_ge if k > 0 else z3.z3core.Z3_mk_le
    return z3.BoolRef(mk(lhs.ctx.ref(), lhs.as_ast(), CACHED.const(rhs).as_ast()), lhs.ctx)
