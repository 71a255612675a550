"""synth.linear._Blocks and synth.blocklp.BlockLPs (the worst-case LPs of many gains over one
matrix, re-solved from their last optimal bases across windows) against HiGHS solving each
gain's LP from scratch.

Oracle: a fresh HiGHS LP per gain and per set of constants ``beta``. On sequences of
constants that keep and that change the optimal bases, every optimum value must be the fresh
LP's (to 1e-9), every point feasible, and the duals must prove the value by weak duality
(``min over the box of (c - A^T y) . w + y . beta`` equals the optimum): the bound the exact
certificate builds from them. The paths -- no pivot, pivots, HiGHS when the dual simplex
gives up -- must all be taken.
"""

from __future__ import annotations

import highspy
import numpy as np
import pytest

import synth.blocklp as BL
import synth.linear as L


class _Data:
    """The parts of ``_LPData`` the block LP reads: rows ``A w >= beta`` over a box."""

    def __init__(self, A, beta, lo, hi):
        self.A, self.beta, self.lo, self.hi = A, beta, lo, hi
        self.free = list(range(A.shape[1]))
        self.key = ("test", A.tobytes())

    cost = L._LPData.cost
    model = L._LPData.model


def _fresh(A, beta, lo, hi, c):
    """HiGHS's optimum value and optimal basis statuses of one LP, or None if infeasible."""
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    n, m = A.shape[1], A.shape[0]
    h.addVars(n, lo, hi)
    r, cc = np.nonzero(A)
    starts = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=m))[:-1]]).astype(np.int32)
    h.addRows(m, beta, np.full(m, np.inf), len(cc), starts, cc.astype(np.int32), A[r, cc])
    h.changeColsCost(n, np.arange(n, dtype=np.int32), c)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None
    b = h.getBasis()
    return float(h.getInfo().objective_function_value), list(b.col_status), list(b.row_status)


def _dual_bound(A, beta, lo, hi, c, y) -> float:
    """Weak duality: for ``y >= 0`` a lower bound of ``min c . w`` over the cut box."""
    g = c - A.T @ y
    return float(np.where(g > 0, g * lo, g * hi).sum() + y @ beta)


def _check(A, beta, lo, hi, C, vals, Y, W):
    for c, v, y, w in zip(C, vals, Y, W, strict=True):
        ref = _fresh(A, beta, lo, hi, c)
        assert ref is not None
        assert abs(v - ref[0]) <= 1e-9, (v, ref[0])
        assert np.all(A @ w >= beta - 1e-8) and np.all(w >= lo - 1e-9) and np.all(w <= hi + 1e-9)
        assert np.all(y >= 0) and abs(_dual_bound(A, beta, lo, hi, c, y) - ref[0]) <= 1e-8


def _family(rng, n=6, m=5, dense=False):
    """Rows like a lead's speed bound, ``sum_{s<t} w_s >= beta_t`` (or random dense rows),
    over ``|w| <= 1``, and costs from small integer gains."""
    A = rng.normal(size=(m, n)) if dense else np.tril(np.ones((m, n)))[:, :n]
    if dense:
        A /= np.abs(A).max(axis=1, keepdims=True)
    keys = [tuple(int(x) for x in rng.integers(-3, 4, n)) for _ in range(4)]
    keys = [k if any(k) else (1,) + k[1:] for k in keys]
    return A, -np.ones(n), np.ones(n), keys


@pytest.mark.parametrize("dense", [False, True])
def test_the_block_lps_answer_as_fresh_lps_across_changing_constants(dense):
    rng = np.random.default_rng(4 + dense)
    calls = {"fast": 0, "pivots": 0, "highs": 0}
    orig = BL.BlockLPs.solve

    def counting(self, beta, max_pivots=BL.MAX_PIVOTS):
        before = self.basic.copy()
        got = orig(self, beta, max_pivots)
        calls["fast"] += got is not None
        calls["pivots"] += got is not None and bool(np.any(self.basic != before))
        return got

    h_run = highspy.Highs.run

    def run(h):
        calls["highs"] += h.getNumRow() > 5  # the block model, not the fresh single LPs
        return h_run(h)

    BL.BlockLPs.solve, highspy.Highs.run = counting, run
    try:
        for _ in range(5):
            A, lo, hi, keys = _family(rng, dense=dense)
            m = A.shape[0]
            beta = (-np.arange(1, m + 1) * 0.6) if not dense else -np.full(m, 0.8)
            L._Blocks.cache.clear()
            for step in range(10):
                jump = 0.6 if step == 6 else 0.05  # one step that moves every worst case far
                beta = beta + rng.normal(scale=jump, size=m) * (rng.random() < 0.7)
                d = _Data(A, beta, lo, hi)
                got = L._Blocks.solve(d, keys)
                if got is None:  # the cut box is empty: every fresh LP must agree
                    assert all(_fresh(A, beta, lo, hi, d.cost(k)) is None for k in keys)
                    L._Blocks.cache.clear()
                    continue
                vals, Y, W = got
                _check(A, beta, lo, hi, np.array([d.cost(k) for k in keys]), vals, Y, W)
    finally:
        BL.BlockLPs.solve, highspy.Highs.run = orig, h_run
        L._Blocks.cache.clear()
    assert calls["fast"] > 0 and calls["pivots"] > 0 and calls["highs"] > 0, calls


def _seeded_case(seed):
    """A family at ``beta0`` with each gain's own optimal single-LP basis (the loop's first
    block step), and constants ``beta`` where some block's optimal basis differs; ``None``
    when this seed gives no such case."""
    rng = np.random.default_rng(seed)
    dense = bool(seed % 2)
    A, lo, hi, keys = _family(rng, n=8, m=7, dense=dense)
    beta0 = -np.full(7, 0.9) if dense else -np.arange(1, 8) * 0.5
    C = np.array([_Data(A, beta0, lo, hi).cost(k) for k in keys])
    singles = [_fresh(A, beta0, lo, hi, c) for c in C]
    beta = beta0 + rng.normal(scale=0.3, size=7)
    fresh = [_fresh(A, beta, lo, hi, c) for c in C]
    if any(f is None for f in singles + fresh) or all(
            f[1:] == s[1:] for f, s in zip(fresh, singles, strict=True)):
        return None
    cols = [s for got in singles for s in got[1]]
    rows = [s for got in singles for s in got[2]]
    return A, lo, hi, C, cols, rows, beta


def test_the_dual_simplex_reaches_the_optima_from_single_bases():
    """From the single-LP bases at other constants, the pivots themselves must find the
    optima (not HiGHS behind them): confirmed answers in at least 90% of the cases that
    need a pivot (a wrong entering rule confirms about a third), every answer right."""
    cases = [c for c in map(_seeded_case, range(60)) if c is not None]
    assert len(cases) >= 20
    answered = 0
    for A, lo, hi, C, cols, rows, beta in cases:
        got = BL.BlockLPs.from_highs(A, lo, hi, C, cols, rows).solve(beta)
        if got is not None:
            answered += 1
            W, Y = got
            _check(A, beta, lo, hi, C, (C * W).sum(axis=1), Y, W)
    assert answered >= 0.9 * len(cases), (answered, len(cases))


def test_the_dual_simplex_gives_up_rather_than_answer_wrong():
    """With no pivot allowed where one is needed: ``None``; statuses that are not a basis
    are refused."""
    A, lo, hi, C, cols, rows, beta = next(
        c for c in map(_seeded_case, range(60)) if c is not None)
    assert BL.BlockLPs.from_highs(A, lo, hi, C, cols, rows).solve(beta, max_pivots=0) is None
    bad = [highspy.HighsBasisStatus.kBasic] * len(cols)
    assert BL.BlockLPs.from_highs(A, lo, hi, C, bad, rows) is None


def test_a_corrupted_inverse_is_caught_by_the_check():
    """The answer is checked, not trusted: with the kept inverses perturbed (as rounding in
    many rank-one updates would), the optimality check rejects the point and the inverses
    are made afresh; the answer is then the fresh LPs' again."""
    A, lo, hi, C, cols, rows, beta = next(
        c for c in map(_seeded_case, range(60)) if c is not None)
    lps = BL.BlockLPs.from_highs(A, lo, hi, C, cols, rows)
    refactored = []
    orig = lps.refactor

    def counting():
        refactored.append(1)
        orig()

    lps.refactor = counting
    lps.Binv *= 1 + 1e-4 * np.random.default_rng(0).normal(size=lps.Binv.shape)
    got = lps.solve(beta)
    assert refactored and got is not None
    W, Y = got
    _check(A, beta, lo, hi, C, (C * W).sum(axis=1), Y, W)
