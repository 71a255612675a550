"""An assumption that is a conjunction of linear predicate instances, as exact integer rows:
the fast, exact witness check behind :mod:`synth.admitted`.

Most assumptions the loop meets are conjunctions of linear predicates over the environment's
signals (the driving scenarios' lead-speed bounds ``vl >= 0``, ``vl >= 10 & vl <= 30`` over
a window, ``G[a,b]``): their robustness is ``min_i rho_i`` with every ``rho_i`` affine in the
run's initial state, inputs and disturbances (paper Sec. 3, "Lipschitz Bounds for Linear
Dynamics and STL Predicates": ``x_t = Phi_t x0 + G^u_t u + G^w_t w + d_t``). Such a formula
holds at a disturbance sequence ``w`` with ``rho >= theta`` exactly when every row does,

.. math:: D \\rho_i(x_0, u, w) = a_i \\cdot (x_0, u, w) + b_i \\ge D \\theta,

with integer ``a_i``, ``b_i`` and one common denominator ``D`` (:func:`rows`, computed once
per formula, system and horizon: a receding-horizon window repeats its layout every step
once the history is full, and only ``x0`` and the executed past change). A candidate
``w`` is then checked in integers (:meth:`Rows.holds`: no float decides), about 10x faster
than simulating the run in Fractions and walking the formula (BENCHMARKS.md, section "The
admitted checks and the window problem (issue 18, latency)"); :meth:`Rows.refutes` checks a
Farkas certificate that no ``w`` in a box meets every row, in integers too.

Which formulas qualify (:func:`rows` returns ``None`` for the others): predicates, ``And``
and ``G[a,b]`` in positive position; ``Or``, ``Implies`` and ``F[a,b]`` under a negation
(De Morgan: ``!(p | q) = !p & !q``); ``G``/``F`` over one step either way; ``true``. The
robustness of the flattening is that of the formula exactly (``min`` of the instances' signed
robustness, negation being -1 times and min/max dual, as in :func:`synth.stl.nnf`).
"""

from __future__ import annotations

import math
from fractions import Fraction
from operator import mul

from .stl import Always, And, BoolConst, Eventually, Formula, Implies, Not, Or, Pred

__all__ = ["Rows", "rows"]


class _NotConjunctive(Exception):
    """The formula's robustness is not a min of predicate instances."""


def _flatten(phi: Formula, t: int, positive: bool, out: dict) -> None:
    """Add the instances ``(pred, step, sign)`` whose min is ``rho(phi, t)`` (``positive``)
    or ``-rho(phi, t)`` (not ``positive``) to ``out``; raise :class:`_NotConjunctive`."""
    if isinstance(phi, Pred):
        out[(phi, t, phi.sign if positive else -phi.sign)] = None
    elif isinstance(phi, BoolConst):
        if phi.value != positive:  # robustness -inf: no sequence meets it
            raise _NotConjunctive
    elif isinstance(phi, Not):
        _flatten(phi.arg, t, not positive, out)
    elif isinstance(phi, And) and positive or isinstance(phi, Or) and not positive:
        for a in phi.args:
            _flatten(a, t, positive, out)
    elif isinstance(phi, Implies) and not positive:  # !(l -> r) = l & !r
        _flatten(phi.lhs, t, True, out)
        _flatten(phi.rhs, t, False, out)
    elif isinstance(phi, (Always, Eventually)) and (
            (isinstance(phi, Always) == positive) or phi.a == phi.b):
        for s in range(t + phi.a, t + phi.b + 1):
            _flatten(phi.arg, s, positive, out)
    else:
        raise _NotConjunctive


class Rows:
    """``rho(phi, 0) = min_i (a_i . z + b_i) / D`` over ``z = (x0, u_flat, w_flat)`` of an
    ``N``-step run (time-major flattening, as :class:`synth.systems.AffineForm`); ``a_i``
    stored sparse (``idx[i]``, ``coef[i]``), all integers."""

    __slots__ = ("N", "n_x", "n_u", "n_w", "D", "idx", "coef", "const", "strict", "reads_u",
                 "_dense")

    def __init__(self, N, n_x, n_u, n_w, D, idx, coef, const, strict):
        self.N, self.n_x, self.n_u, self.n_w, self.D = N, n_x, n_u, n_w, D
        self.idx, self.coef, self.const = idx, coef, const
        self.strict = strict  # per row: the instance as written holds iff rho_i > 0 (else >=)
        lo_u, hi_u = n_x, n_x + N * n_u
        self.reads_u = any(lo_u <= j < hi_u for ix in idx for j in ix)
        self._dense = None

    def __len__(self) -> int:
        return len(self.const)

    def holds(self, z: list[Fraction], threshold: Fraction, strict: bool | None) -> bool:
        """Whether ``rho(phi, 0) >= threshold`` (``>`` when ``strict``) at ``z``, exactly:
        ``a_i . (Dz z) + b_i Dz >= theta D Dz`` in integers, ``Dz`` the common denominator
        of ``z``. ``strict=None``: each row as its predicate is written (``phi`` holds, for
        ``threshold`` 0: ``x > c`` strict, ``x >= c`` not, ``!(x >= c)`` strict)."""
        Dz = math.lcm(1, *(v.denominator for v in z))
        return self.holds_scaled([v.numerator * (Dz // v.denominator) for v in z], Dz,
                                 threshold, strict)

    def holds_scaled(self, Z: list[int], Dz: int, threshold: Fraction,
                     strict: bool | None) -> bool:
        """:meth:`holds` at ``z = Z / Dz`` (integers ``Z``, ``Dz > 0``)."""
        tn, td = threshold.numerator, threshold.denominator
        bar = tn * self.D * Dz
        get = Z.__getitem__
        rows = zip(self.idx, self.coef, self.const, self.strict, strict=True)
        for ix, cf, b, written in rows:
            lhs = (sum(map(mul, cf, map(get, ix))) + b * Dz) * td
            if lhs < bar or lhs == bar and (written if strict is None else strict):
                return False
        return True

    def refutes(self, y, Z_lo: list[int], Z_hi: list[int], Dz: int, threshold: Fraction,
                strict: bool | None) -> bool:
        """Whether the multipliers ``y`` (floats, taken as the exact binary numbers they are;
        negative ones as 0) prove that no ``z`` in the box ``[Z_lo, Z_hi] / Dz`` has every
        row ``>= threshold`` (``>`` when ``strict``; ``None``: each row as written, as in
        :meth:`holds`): with ``f_i(z) = rho_i(z) - threshold`` and ``y >= 0``, a ``z``
        meeting every row has ``sum_i y_i f_i(z) >= 0``, ``> 0`` when some ``y_i > 0`` is on
        a strict row, so a maximum of that linear function over the box below 0 (at most 0
        in the second case) excludes every ``z`` (Farkas). The maximum is exact: each
        coordinate at the end of its interval that its coefficient's sign picks, in
        integers."""
        Y = [Fraction(float(v)) if v > 0 else Fraction(0) for v in y]
        Dy = math.lcm(1, *(v.denominator for v in Y))
        Y = [v.numerator * (Dy // v.denominator) for v in Y]
        if not any(Y):
            return False
        G: dict[int, int] = {}
        B = S = 0
        for yi, ix, cf, b in zip(Y, self.idx, self.coef, self.const, strict=True):
            if yi:
                for j, c in zip(ix, cf, strict=True):
                    G[j] = G.get(j, 0) + yi * c
                B += yi * b
                S += yi
        top = sum(g * (Z_hi[j] if g > 0 else Z_lo[j]) for j, g in G.items())
        # Dz * max_z sum_i Y_i * D * f_i(z) * td
        val = (top + B * Dz) * threshold.denominator - threshold.numerator * self.D * S * Dz
        if val < 0:
            return True
        on_strict = any(yi and (w if strict is None else strict)
                        for yi, w in zip(Y, self.strict, strict=True))
        return val == 0 and on_strict

    def lipschitz_w(self, free_from: int) -> Fraction | None:
        """The largest 1-norm of a row's coefficients on the disturbances of steps
        ``>= free_from``, over ``D`` (:func:`synth.admitted.env_lipschitz` for this
        formula: the rows are its predicate instances, signed); ``None`` when a row reads an
        input of a step ``>= free_from`` (the caller then asks ``env_lipschitz``, which
        refuses it)."""
        lo_u, lo_w = self.n_x + free_from * self.n_u, self.n_x + self.N * self.n_u
        lo_w_free = lo_w + free_from * self.n_w
        best = 0
        for ix, cf in zip(self.idx, self.coef, strict=True):
            total = 0
            for j, v in zip(ix, cf, strict=True):
                if j >= lo_w_free:
                    total += abs(v)
                elif lo_u <= j < lo_w:
                    return None
            best = max(best, total)
        return Fraction(best, self.D)

    def dense(self):
        """The rows as a float matrix ``(m, len(z))`` and vector (``a / D``, ``b / D``): only
        to *search* for a candidate, which :meth:`holds` then checks exactly."""
        if self._dense is None:
            import numpy as np

            nz = self.n_x + self.N * (self.n_u + self.n_w)
            A = np.zeros((len(self.const), nz))
            for i, (ix, cf) in enumerate(zip(self.idx, self.coef, strict=True)):
                for j, c in zip(ix, cf, strict=True):
                    A[i, j] = float(Fraction(c, self.D))
            b = np.array([float(Fraction(c, self.D)) for c in self.const])
            self._dense = (A, b)
        return self._dense


_CACHE: dict = {}
_CACHE_MAX = 256


def rows(phi: Formula, system, N: int) -> Rows | None:
    """The exact rows of ``phi`` evaluated at ``t = 0`` of an ``N``-step run of ``system``
    (module docstring), or ``None`` when its robustness is not a min of predicate instances
    or it reads outside the run (the callers then take their general path). Cached per
    ``(phi, system, N)``."""
    key = (phi, system, N)
    try:
        return _CACHE[key]
    except KeyError:
        pass
    got = _compile(phi, system, N)
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = got
    return got


def _compile(phi: Formula, system, N: int) -> Rows | None:
    inst: dict = {}
    try:
        _flatten(phi, 0, True, inst)
    except _NotConjunctive:
        return None
    n_x, n_u, n_w = len(system.states), len(system.inputs), len(system.disturbances)
    ou, ow = n_x, n_x + N * n_u
    A, B, C, c = system.A_exact, system.B_exact, system.C_exact, system.c_exact
    zero = Fraction(0)

    def dot(v, M, k):
        return sum((v[i] * M[i][k] for i in range(n_x) if v[i]), zero)

    # each instance: its signed state row g (the robustness reads g . x_t), its signed
    # direct terms (an input or disturbance at t), its signed constant
    parts = []
    for p, t, sign in inst:
        g = [zero] * n_x
        direct: dict[int, Fraction] = {}
        for name, coef in p.terms:
            if name in system.states:
                if not 0 <= t <= N:
                    return None
                g[system.states.index(name)] += sign * coef
            elif name in system.inputs or name in system.disturbances:
                if not 0 <= t < N:
                    return None
                j = (ou + t * n_u + system.inputs.index(name) if name in system.inputs
                     else ow + t * n_w + system.disturbances.index(name))
                direct[j] = direct.get(j, zero) + sign * coef
            else:
                return None
        parts.append((t, tuple(g) if any(g) else None, direct, -sign * p.const,
                      p.strict if sign == p.sign else not p.strict))
    # x_t = A^t x0 + sum_{j<t} A^(t-1-j) (B u_j + C w_j + c): the row g . x_t reads x0 by
    # g A^t, u_j by g A^(t-1-j) B, w_j by g A^(t-1-j) C, plus sum_{m<t} g A^m c. The tables
    # are made once per row g (not per instance), for m = 0..N.
    tables = {}
    for _, g, _, _, _ in parts:
        if g is None or g in tables:
            continue
        P, Q, R, S = [], [], [], [zero]
        v = list(g)
        for _m in range(N + 1):
            P.append(v)
            Q.append([dot(v, B, k) for k in range(n_u)])
            R.append([dot(v, C, k) for k in range(n_w)])
            S.append(S[-1] + sum((v[i] * c[i] for i in range(n_x) if v[i]), zero))
            v = [dot(v, A, k) for k in range(n_x)]
        tables[g] = (P, Q, R, S)
    dens = {b.denominator for _, _, _, b, _ in parts}
    dens.update(v.denominator for _, _, d, _, _ in parts for v in d.values())
    for P, Q, R, S in tables.values():
        for T in (P, Q, R):
            dens.update(v.denominator for row in T for v in row)
        dens.update(v.denominator for v in S)
    D = math.lcm(1, *dens)

    def ints(row):
        return [v.numerator * (D // v.denominator) for v in row]

    itables = {g: ([ints(r) for r in P], [ints(r) for r in Q], [ints(r) for r in R], ints(S))
               for g, (P, Q, R, S) in tables.items()}
    idx, coef, const = [], [], []
    for t, g, direct, b, _ in parts:
        acc = {j: v.numerator * (D // v.denominator) for j, v in direct.items()}
        b = b.numerator * (D // b.denominator)
        if g is not None:
            P, Q, R, S = itables[g]
            for m, v in enumerate(P[t]):
                if v:
                    acc[m] = acc.get(m, 0) + v
            for j in range(t):  # step j is read through A^(t-1-j)
                for k, v in enumerate(Q[t - 1 - j]):
                    if v:
                        acc[ou + j * n_u + k] = acc.get(ou + j * n_u + k, 0) + v
                for k, v in enumerate(R[t - 1 - j]):
                    if v:
                        acc[ow + j * n_w + k] = acc.get(ow + j * n_w + k, 0) + v
            b += S[t]
        row = sorted((j, v) for j, v in acc.items() if v)
        idx.append(tuple(j for j, _ in row))
        coef.append(tuple(v for _, v in row))
        const.append(b)
    return Rows(N, n_x, n_u, n_w, D, tuple(idx), tuple(coef), tuple(const),
                tuple(st for *_, st in parts))
