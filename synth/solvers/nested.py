"""The baseline of the affine solvers: Z3's nested-quantifier query ``exists u_0 forall w_0
exists u_1 ... rho(phi) >= eps`` in one formula (the paper's Sec. 4 question asked directly of
Z3; a yes/no answer, no strategy comes back)."""

from __future__ import annotations

import math
from fractions import Fraction

import z3

from ..errors import InputError
from ..problem import Problem
from ..smt import CACHED, at_least, holds, set_bounds, symbolic_trace
from ..stl import to_fraction
from ..systems import single_value
from .open_loop import DEFAULT_EPS

__all__ = ["nested_query"]


def nested_query(problem: Problem, eps=None, timeout_s: float | None = None) -> bool | None:
    """Z3's nested-quantifier yes/no query ``exists u_0 forall w_0 exists u_1 forall w_1 ...
    rho(phi) >= eps`` in one formula (``eps = 0``: the Boolean ``phi``): True iff a causal
    strategy (any, not only affine) wins with margin ``eps``. None when Z3 gives up or
    ``timeout_s`` runs out. ``eps=None`` takes the problem's eps (else
    :data:`~synth.solvers.open_loop.DEFAULT_EPS`)."""
    if eps is None:
        eps = problem.eps if problem.eps is not None else DEFAULT_EPS
    eps = to_fraction(eps)
    if eps < 0:
        raise InputError(f"eps must be >= 0, got {eps}")
    H, n_w = problem.horizon, problem.n_w
    sysm = problem.system
    u, udom = _inputs(problem)
    W = [problem.set_at(n, t) for t in range(H) for n in sysm.disturbances]
    w_point = [single_value(s) for s in W]
    w: list = [p if p is not None else z3.Real(f"nw!{j}") for j, p in enumerate(w_point)]
    tr = symbolic_trace(sysm, problem.x0, u, [w[t * n_w:(t + 1) * n_w] for t in range(H)],
                        numbers=True, terms=CACHED)
    body = holds(problem.formula, tr) if eps == 0 else at_least(problem.formula, tr, eps)
    # the quantifiers from the inside out (the terms in the order the baseline was measured)
    for t in reversed(range(H)):
        wv = [x for x in w[t * n_w:(t + 1) * n_w] if not isinstance(x, Fraction)]
        if wv:
            wdom = [c for j in range(t * n_w, (t + 1) * n_w) if w_point[j] is None
                    for c in set_bounds(w[j], W[j], CACHED)]
            body = z3.ForAll(wv, z3.Implies(z3.And(wdom), body))
        uv = [x for x in u[t] if not isinstance(x, Fraction)]
        if uv and t > 0:
            body = z3.Exists(uv, z3.And(*udom[t], body))
        elif t == 0:
            body = z3.And(*udom[0], body) if udom[0] else body
    s = z3.Solver()
    if timeout_s is not None:
        s.set("timeout", max(1, math.ceil(timeout_s * 1000)))
    s.add(body)
    r = s.check()
    return None if r == z3.unknown else r == z3.sat


def _inputs(problem: Problem) -> tuple[list[list], list[list]]:
    """The inputs per step (a point set's value, else a fresh variable) and the set
    constraints of the variables per step."""
    vals, doms = [], []
    for t in range(problem.horizon):
        row, dom = [], []
        for i, n in enumerate(problem.system.inputs):
            s = problem.set_at(n, t)
            p = single_value(s)
            if p is not None:
                row.append(p)
            else:
                x = z3.Real(f"nu!{t}!{i}")
                row.append(x)
                dom += set_bounds(x, s, CACHED)
        vals.append(row)
        doms.append(dom)
    return vals, doms
