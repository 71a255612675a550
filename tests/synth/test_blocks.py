"""synth.linear._Blocks (the worst-case LPs of many gains as one block-diagonal LP, kept
across windows) against HiGHS solving each gain's LP from scratch.

Oracle: a fresh HiGHS LP per gain and per set of constants. When a loop step changes only
the constants ``beta``, the block LP may answer from its last basis without a simplex run
(``_LastBasis``): its optimum values must be the fresh LPs' (to 1e-9), on sequences of
constants that keep and that change the optimal basis, and both paths must be taken.
"""

from __future__ import annotations

import highspy
import numpy as np

import synth.linear as L


class _Data:
    """The parts of ``_LPData`` the block LP reads: rows ``A w >= beta`` over a box."""

    def __init__(self, A, beta, lo, hi):
        self.A, self.beta, self.lo, self.hi = A, beta, lo, hi
        self.free = list(range(A.shape[1]))
        self.key = ("test", A.tobytes())

    cost = L._LPData.cost
    model = L._LPData.model


def _fresh(A, beta, lo, hi, c) -> float:
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    n, m = A.shape[1], A.shape[0]
    h.addVars(n, lo, hi)
    r, cc = np.nonzero(A)
    starts = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=m))[:-1]]).astype(np.int32)
    h.addRows(m, beta, np.full(m, np.inf), len(cc), starts, cc.astype(np.int32), A[r, cc])
    h.changeColsCost(n, np.arange(n, dtype=np.int32), c)
    h.run()
    assert h.getModelStatus() == highspy.HighsModelStatus.kOptimal
    return float(h.getInfo().objective_function_value)


def test_the_block_lp_answers_as_fresh_lps_across_changing_constants():
    rng = np.random.default_rng(4)
    moved = ran = 0
    orig = L._LastBasis.moved

    def counting(self, h, d, beta):
        nonlocal moved
        got = orig(self, h, d, beta)
        moved += got is not None
        return got

    L._LastBasis.moved = counting
    try:
        for _ in range(6):
            n, m = 6, 5
            # cumulative-sum rows like a lead's speed bound: sum_{s<t} w_s >= beta_t
            A = np.tril(np.ones((m, n)))[:, :n]
            lo, hi = -np.ones(n), np.ones(n)
            keys = [tuple(int(x) for x in rng.integers(-3, 4, n)) for _ in range(4)]
            keys = [k if any(k) else (1,) + k[1:] for k in keys]
            beta = -np.arange(1, m + 1) * 0.6
            L._Blocks.cache.clear()
            for _ in range(8):
                beta = beta + rng.normal(scale=0.05, size=m) * (rng.random() < 0.7)
                d = _Data(A, beta, lo, hi)
                before = moved
                vals, Y, W = L._Blocks.solve(d, keys)
                ran += moved == before
                for k, v, w in zip(keys, vals, W, strict=True):
                    c = d.cost(k)
                    assert abs(v - _fresh(A, beta, lo, hi, c)) <= 1e-9, (k, beta)
                    assert np.all(A @ w >= beta - 1e-8) and np.all(np.abs(w) <= 1 + 1e-9)
    finally:
        L._LastBasis.moved = orig
        L._Blocks.cache.clear()
    assert moved > 0 and ran > 0, (moved, ran)
