"""Many small LPs over one matrix, re-solved from their last optimal bases (issue 18, latency).

The worst-case LPs of a window (:class:`synth.linear._Blocks`) are ``B`` LPs

    min  c_b . w   s.t.   lo <= w <= hi,   A w >= beta          (b = 1..B)

with one matrix ``A`` (``m x n``), one box and one ``beta``, and a cost per block. From one
loop step to the next only ``beta`` moves. A basis optimal for the last ``beta`` stays *dual*
feasible (its reduced costs read the costs, ``A`` and the basis, not ``beta``), so the dual
simplex method restarts from it: usually none or one pivot per block. HiGHS pays a fixed cost
of 1-2.5 ms per run on the 1600-row block model and ~0.18 ms per run on a one-block model
(measured, BENCHMARKS.md); :class:`BlockLPs` does those few pivots for all blocks at once in
numpy, with the basis inverses kept from step to step and updated by one rank-one product
per pivot (the product form of the inverse).

*What is returned is checked, not trusted.* :meth:`BlockLPs.solve` returns a point and duals
only when they pass the optimality conditions computed afresh from ``A``, the box and
``beta`` -- every point within the box and every row (to ``_TOL`` relative to the bounds),
every active row at its bound, every reduced cost of the right sign and the basic ones zero
(to ``_DTOL``) -- or ``None`` (an iteration cap, a pivot too small, a check failed), and the
caller asks HiGHS. Either way the numbers are a candidate's: the exact certificate re-proves
every bound it uses (:mod:`synth.linear`, module docstring).

Standard form: the variables are ``x = (w, r)`` with ``[A, -I] x = 0``, ``w`` in the box and
``r >= beta`` (a row is *active* when its ``r`` is nonbasic, at ``beta``). A basis names
``m`` basic variables per block; a nonbasic ``w_j`` sits at ``lo_j`` or ``hi_j``. The dual
simplex step (Koberstein, *The dual simplex method, techniques for a fast and stable
implementation*, 2005, Alg. 2, without bound flipping): the basic variable most outside its
bounds leaves to the bound it violates, the entering variable is the nonbasic one whose
reduced cost first reaches zero along the dual ray (the textbook ratio test, ties to the
largest pivot), and the duals move by a multiple of that row of the inverse.
"""

from __future__ import annotations

import numpy as np

_TOL = 1e-10  # primal feasibility, relative to 1 + |bound| (HiGHS's, synth.linear._LPData)
_DTOL = 1e-9  # dual feasibility of the reduced costs (costs and rows are scaled to <= 1)
_PIVOT = 1e-9  # the smallest pivot taken
MAX_PIVOTS = 12  # pivot rounds per solve; beyond, HiGHS (a window whose worst cases moved far)

#: HiGHS's basis statuses (``highspy.HighsBasisStatus``) as integers
LOWER, BASIC, UPPER = 0, 1, 2


class BlockLPs:
    """The ``B`` LPs of the module docstring at their last bases (module docstring)."""

    def __init__(self, A: np.ndarray, lo: np.ndarray, hi: np.ndarray, C: np.ndarray,
                 col_status: np.ndarray, row_status: np.ndarray):
        """``col_status`` (``B x n``) and ``row_status`` (``B x m``): HiGHS's statuses of an
        optimal basis per block (:data:`LOWER`, :data:`BASIC`, :data:`UPPER`). Raises
        ``ValueError`` when they do not name ``m`` basic variables per block or a nonbasic
        row is not at its lower bound, ``numpy.linalg.LinAlgError`` when a basis matrix is
        singular."""
        m, n = A.shape
        self.m, self.n = m, n
        self.A, self.lo, self.hi = A, lo, hi
        self.M = np.hstack([A, -np.eye(m)])  # [A, -I]: M x = 0
        B = C.shape[0]
        self.C = np.hstack([C, np.zeros((B, m))])
        status = np.hstack([np.asarray(col_status, int), np.asarray(row_status, int)])
        self.is_basic = status == BASIC
        if np.any(self.is_basic.sum(axis=1) != m) or np.any(
                status[:, n:][~self.is_basic[:, n:]] != LOWER) or np.any(
                ~np.isin(status[:, :n], (LOWER, BASIC, UPPER))):
            raise ValueError("not a basis of these LPs")
        self.at_up = status == UPPER
        self.basic = np.array([np.flatnonzero(row) for row in self.is_basic], dtype=int)
        self._rows = np.arange(B)[:, None]  # a block index per basic variable
        self._tol_w = _TOL * (1.0 + np.maximum(np.abs(lo), np.abs(hi)))
        self.refactor()

    @classmethod
    def from_highs(cls, A, lo, hi, C, col_status, row_status) -> BlockLPs | None:
        """From HiGHS's statuses of the block-diagonal model (blocks in order), or ``None``
        when they are not a usable basis."""
        B, (m, n) = C.shape[0], A.shape
        try:
            cols = np.array([int(s) for s in col_status]).reshape(B, n)
            rows = np.array([int(s) for s in row_status]).reshape(B, m)
            return cls(A, lo, hi, C, cols, rows)
        except (ValueError, np.linalg.LinAlgError):
            return None

    def statuses(self) -> tuple[list[int], list[int]]:
        """The basis as HiGHS's statuses of the block-diagonal model (to warm-start it)."""
        s = np.where(self.is_basic, BASIC, np.where(self.at_up, UPPER, LOWER))
        return s[:, :self.n].ravel().tolist(), s[:, self.n:].ravel().tolist()

    def refactor(self) -> None:
        """The basis inverses afresh (``numpy.linalg.inv`` per block)."""
        self.Binv = np.linalg.inv(self.M[:, self.basic].transpose(1, 0, 2))
        self._outer = np.empty_like(self.Binv)  # the rank-one updates' buffer
        self.Y = None  # the duals of these inverses: not yet computed and checked

    # ------------------------------------------------------------------ solving

    def _bounds(self, beta):
        """The variables' lower and upper bounds and feasibility tolerances at ``beta``."""
        return (np.concatenate([self.lo, beta]),
                np.concatenate([self.hi, np.full(self.m, np.inf)]),
                np.concatenate([self._tol_w, _TOL * (1.0 + np.abs(beta))]))

    def _point(self, lb, ub, blocks, Binv) -> np.ndarray:
        """``x`` of ``blocks`` (their inverses ``Binv``): the nonbasic variables at their
        bounds, the basic ones solved."""
        x = np.where(self.at_up[blocks], ub, lb)
        x[self.is_basic[blocks]] = 0.0
        xb = np.einsum("bij,bj->bi", Binv, -(x @ self.M.T))
        x[self._rows[blocks], self.basic[blocks]] = xb
        return x

    def _duals(self, blocks, Binv) -> tuple[np.ndarray, np.ndarray]:
        """The duals ``y`` (``B^T y = c_B``) and the reduced costs ``c - M^T y``."""
        cb = self.C[self._rows[blocks], self.basic[blocks]]
        y = np.einsum("bj,bji->bi", cb, Binv)
        return y, self.C[blocks] - y @ self.M

    def solve(self, beta: np.ndarray, max_pivots: int = MAX_PIVOTS
              ) -> tuple[np.ndarray, np.ndarray] | None:
        """The optimal points ``W`` (``B x n``) and row duals ``Y`` (``B x m``, ``>= 0``) at
        ``beta``, from the last bases, checked (module docstring); ``None`` when not found
        within ``max_pivots`` pivot rounds or not confirmed (then the bases are unusable
        and the caller replaces this object)."""
        lb, ub, tol = self._bounds(beta)
        everyone = slice(None)
        x = self._point(lb, ub, everyone, self.Binv)
        for _ in range(max_pivots + 1):
            act, worst, below, above = self._outside(x, lb, ub, tol)
            if not act.any():
                break
            if not self._pivot(act, worst.argmax(axis=1), below, above):
                return None
            x = self._point(lb, ub, everyone, self.Binv)
        else:
            return None
        got = self._confirmed(x, beta, tol)
        if got is None:  # rounding in the updated inverses: once more from a fresh one
            self.refactor()
            x = self._point(lb, ub, everyone, self.Binv)
            got = None if self._outside(x, lb, ub, tol)[0].any() else \
                self._confirmed(x, beta, tol)
        return got

    def _outside(self, x, lb, ub, tol):
        """Which blocks have a basic variable outside its bounds (beyond ``tol``), how far
        (``worst``, per basic variable), and by how much below / above."""
        xb = x[self._rows, self.basic]
        below = lb[self.basic] - xb
        above = xb - ub[self.basic]
        worst = np.maximum(below, above) - tol[self.basic]
        return (worst > 0).any(axis=1), worst, below, above

    def _pivot(self, act, p, below, above) -> bool:
        """One dual simplex pivot in each block where ``act``: the basic variable in its row
        ``p`` leaves (module docstring). The arrays of all blocks are updated whole, the
        others by an exact no-op (their own basic variable re-entering). False when an
        active block has no entering variable (dual unbounded: no point in the cut box) or
        only a pivot too small."""
        B = len(act)
        k = np.arange(B)
        s = np.where(below[k, p] > above[k, p], 1.0, -1.0)  # it leaves to lower / upper
        Binv = self.Binv
        _, d = self._duals(slice(None), Binv)
        a = s[:, None] * (Binv[k, p, :] @ self.M)  # the pivot rows, signed
        nb = ~self.is_basic
        up = self.at_up & nb
        cand = (nb & ~up & (a < -_PIVOT)) | (up & (a > _PIVOT))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(cand, np.abs(d) / np.abs(a), np.inf)
        best = ratio.min(axis=1)
        if not np.all(np.isfinite(best[act])):
            return False
        ties = cand & (ratio <= best[:, None] + 1e-12)
        q = self.basic[k, p]
        e = np.where(act, np.where(ties, np.abs(a), -1.0).argmax(axis=1), q)
        col = np.einsum("bij,bj->bi", Binv, self.M[:, e].T)
        col[~act] = 0.0
        col[~act, p[~act]] = 1.0
        piv = col[k, p]
        if np.any(np.abs(piv) < _PIVOT):
            return False
        i = np.flatnonzero(act)
        self.is_basic[i, q[i]] = False
        self.at_up[i, q[i]] = s[i] < 0
        self.is_basic[i, e[i]] = True
        self.at_up[i, e[i]] = False
        self.basic[i, p[i]] = e[i]
        rowp = Binv[k, p, :] / piv[:, None]
        Binv -= np.multiply(col[:, :, None], rowp[:, None, :], out=self._outer)
        Binv[k, p, :] = rowp
        self.Y = None  # the duals move with the basis
        return True

    def _confirmed(self, x, beta, tol) -> tuple[np.ndarray, np.ndarray] | None:
        """``(W, Y)`` when ``x`` and the bases' duals satisfy the optimality conditions,
        computed from ``A`` and the bounds (module docstring); else ``None``. ``x`` is in
        the box: its nonbasic coordinates sit on their bounds and :meth:`solve` checked the
        basic ones. The duals' conditions read the bases only: checked once per bases."""
        n = self.n
        W = x[:, :n]
        slack = W @ self.A.T - beta
        if np.any(slack < -tol[n:]):
            return None
        active = ~self.is_basic[:, n:]
        if np.any(np.abs(slack[active]) > np.broadcast_to(tol[n:], slack.shape)[active]):
            return None  # an active row off its bound: no complementary slackness
        if self.Y is None:
            y, d = self._duals(slice(None), self.Binv)
            nb = ~self.is_basic
            if np.any(np.abs(d[self.is_basic]) > _DTOL) or np.any(
                    d[nb & ~self.at_up] < -_DTOL) or np.any(d[nb & self.at_up] > _DTOL):
                return None
            self.Y = np.maximum(y, 0.0)
        return W.copy(), self.Y
