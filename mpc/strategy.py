"""Affine causal strategies over a window, ``u_t = v_t + K_t . w_<t`` (Sec. 4's causal
strategies in the affine class of :mod:`synth.solvers.affine`), as the reactive tier builds
and checks them: the rows a window fixes, the feedback law's rows, the last strategy continued
one step later, and the exact check of the rounded strategy whose first move is the applied float.

``v`` is a list of rows (n_u exact rationals) and ``K`` a list of ``n_u`` gain rows per step
(``t * n_w`` rationals at step ``t``, over the window's disturbances flattened in time order).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from synth.errors import InputError
from synth.exact import certify_affine, exact_value
from synth.linear import certify_linear_affine
from synth.systems import AffineExpr, LinearSystem, constant, step_affine_exact

from .records import Failure

ROUND_BITS = 20  # a strategy's numbers are rounded to multiples of 2**-20


@dataclass(frozen=True)
class Played:
    """The strategy of the last reactive step: its window started at step ``start``."""

    start: int
    v: list
    K: list


def fixed_rows(system: LinearSystem, past_u, n_rows: int, tail) -> tuple[list, list]:
    """Rows of an ``n_rows``-step window strategy with the executed past and the look-ahead
    ``tail`` filled in (``None`` offsets where the plan goes) and zero gains."""
    n_u, n_w = system.n_u, system.n_w
    v: list = [[exact_value(x) for x in row] for row in past_u]
    v += [None] * (n_rows - len(past_u) - len(tail))
    v += [[exact_value(x) for x in row] for row in tail]
    K = [[[Fraction(0)] * (t * n_w) for _ in range(n_u)] for t in range(n_rows)]
    return v, K


def with_feedback(system: LinearSystem, feedback, v: list, K: list, x_start,
                  past_w) -> tuple[list, list]:
    """Fill the rows ``v[t] is None`` with the feedback law ``u_t = F x_t + f`` on the
    predicted state, an affine function of the free disturbances (those after the executed
    ``past_w``), exactly (:func:`synth.systems.step_affine_exact`)."""
    n_u, n_w, hp = system.n_u, system.n_w, len(past_w)
    x = [constant(c) for c in x_start]
    for t in range(len(v)):
        if v[t] is None:
            v[t], K[t] = _feedback_row(feedback, x, t * n_w)
        if t + 1 == len(v):
            break
        u = [(v[t][i], {j: g for j, g in enumerate(K[t][i]) if g}) for i in range(n_u)]
        w = ([constant(c) for c in past_w[t]] if t < hp else
             [(Fraction(0), {t * n_w + i: Fraction(1)}) for i in range(n_w)])
        x = step_affine_exact(system, x, u, w)
    return v, K


def _feedback_row(feedback, x: Sequence[AffineExpr], width: int) -> tuple[list, list]:
    """``F x + f`` on the affine state ``x``: the offsets and the dense gain rows (``width``
    columns)."""
    F, f = feedback
    row_v, row_K = [], []
    for i in range(len(f)):
        const = exact_value(f[i]) + sum((exact_value(F[i][r]) * c for r, (c, _) in enumerate(x)),
                                        Fraction(0))
        gains = [Fraction(0)] * width
        for r, (_, coef) in enumerate(x):
            Fi = exact_value(F[i][r])
            for j, g in coef.items():
                gains[j] += Fi * g
        row_v.append(const)
        row_K.append(gains)
    return row_v, row_K


def continuation(system: LinearSystem, played: Played | None, start: int, k: int, n_rows: int,
                 us, ws, tail, x_start, past_w, feedback) -> tuple[list, list] | None:
    """The last reactive step's strategy seen from the window starting at step ``start``
    with ``n_rows`` rows at the current step ``k``, its new planned rows playing the feedback
    law; ``None`` without one (a new run, or a window that moved back).

    Row ``t`` (absolute time ``a = start + t``) is the old planned row of the same time;
    gains on disturbances already observed (``ws``, before ``k``) fold into the offset;
    executed rows are the executed inputs ``us`` and the look-ahead rows the tail."""
    if played is None:
        return None
    s_old, v_old, K_old = played.start, played.v, played.K
    n_u, n_w = system.n_u, system.n_w
    if k <= s_old or start < s_old:
        return None
    v, K = fixed_rows(system, us[start:k], n_rows, tail)
    plan_end_old = len(v_old) - len(tail)  # old rows after this are the tail
    for t in range(len(past_w), n_rows - len(tail)):
        r = start + t - s_old
        if r >= plan_end_old:
            break  # rows from here on: the feedback law
        row_v = list(v_old[r])
        row_K = [[Fraction(0)] * (t * n_w) for _ in range(n_u)]
        for i in range(n_u):
            for j, g in enumerate(K_old[r][i]):
                if not g:
                    continue
                b = s_old + j // n_w  # the disturbance's absolute time
                if b < k:
                    row_v[i] += g * exact_value(ws[b][j % n_w])
                else:
                    row_K[i][(b - start) * n_w + j % n_w] = g
        v[t], K[t] = row_v, row_K
    return with_feedback(system, feedback, v, K, x_start, past_w)


def chain_rows(tree, n_w: int) -> tuple[list[list[Fraction]], list[list[list[Fraction]]]]:
    """``(v, K)`` of a depth-0 strategy (a chain of affine nodes): ``v[k]`` the offsets of
    step ``k``, ``K[k]`` its ``n_u`` gain rows over ``w_0 .. w_{k-1}`` (``k * n_w`` values;
    zeros for a node without gains)."""
    v, K, node, k = [], [], tree, 0
    while True:
        if len(node.branches) > 1:
            raise InputError("chain_rows takes a depth-0 strategy (a chain of affine "
                             "nodes); this tree branches")
        v.append(list(node.u))
        K.append([list(r) for r in node.gain] if node.gain is not None
                 else [[Fraction(0)] * (k * n_w) for _ in node.u])
        if not node.branches:
            return v, K
        node, k = node.branches[0].child, k + 1


@dataclass(frozen=True)
class Rejected:
    """Why a strategy was not certified: :class:`~mpc.tiers.base.Failure` and the text."""

    failure: Failure
    detail: str


def certify_strategy(problem, assumption, v, K, past_w, n_u: int,
                     clip: Callable[[np.ndarray], np.ndarray],
                     timeout: float) -> tuple[tuple[list, list], bool | None] | Rejected:
    """The strategy ``(v, K)`` whose first planned move is a float (``clip``-ed into U):
    rounded to multiples of ``2**-20`` elsewhere, else exact with only that move rounded,
    checked exactly -- by :func:`synth.linear.certify_linear_affine` where the window is in
    the linear fragment, else by :func:`synth.exact.certify_affine` (u in U and the window's
    formula for every disturbance sequence, and the assumption satisfiable).
    ``((v, K), satisfiable)`` or :class:`Rejected`; a timeout raises
    :class:`~synth.errors.SolverTimeout`."""
    hp = len(past_w)
    w_past = [exact_value(x) for row in past_w for x in row]
    move = [v[hp][i] + sum((g * x for g, x in zip(K[hp][i], w_past, strict=True)),
                           Fraction(0)) for i in range(n_u)]
    u0 = [exact_value(c) for c in clip(np.array([[float(c) for c in move]]))[0]]

    def with_move(vv, KK):  # the first planned move is the float u0, exactly
        vv = [list(r) for r in vv]
        KK = [[list(r) for r in Kk] for Kk in KK]
        vv[hp] = list(u0)
        KK[hp] = [[Fraction(0)] * len(r) for r in KK[hp]]
        return vv, KK

    rounded = ([[dyadic(c) for c in r] for r in v], [[[dyadic(g) for g in r] for r in Kk]
                                                    for Kk in K])
    failure, why = Failure.NOT_CERTIFIED, "fails the exact check"
    for cand in (with_move(*rounded), with_move(v, K)):
        won, sat = certify_linear_affine(problem, *cand, assumption) or \
            certify_affine(problem, *cand, assumption, timeout_s=timeout)
        if won and sat is not False:
            return cand, sat
        if won:
            failure, why = Failure.VACUOUS, "vacuous (the assumption cannot hold given the past)"
    return Rejected(failure, f"the strategy with the executed float {fmt(u0)} {why}")


def dyadic(c: Fraction, bits: int = ROUND_BITS) -> Fraction:
    """``c`` to the nearest multiple of ``2**-bits``: a binary float, with a short
    denominator (exact checks slow down on 53-bit ones: 100 ms instead of 5 ms per window)."""
    return Fraction(round(c * 2**bits), 2**bits)


def strategy_json(v, K) -> dict:
    """An affine strategy as JSON: exact rationals as strings (``str(Fraction)``)."""
    return {"v": [[str(c) for c in row] for row in v],
            "K": [[[str(g) for g in r] for r in Kk] for Kk in K]}


def fmt(row: Sequence[Fraction]) -> str:
    return "(" + ", ".join(str(v) for v in row) + ")"


__all__ = ["Played", "Rejected", "certify_strategy", "chain_rows", "continuation", "fixed_rows",
           "with_feedback"]
