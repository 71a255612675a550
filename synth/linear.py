"""The linear fragment: exact certificates of plans and affine strategies without a solver.

Once the controls are fixed -- an open-loop plan, or an affine causal strategy
``u = v + K w`` -- every linear predicate instance of a window is an affine function of the
disturbance sequence ``w``: ``g . w + f >= 0`` (``> 0`` for a strict comparison). An instance
no disturbance moves is decided on the spot, so implications whose premise reads only what
the controls fix (the braking-tail terminal's ``v >= 0 -> gap >= ...``) reduce to one side.
A window formula ``[A ->] G`` is in the *linear fragment* when ``A`` and ``G`` reduce to
conjunctions of such rows (no disjunction of two undecided parts); the driving windows and
the platoon's band are.

"The plan wins" is then: every row of ``G`` holds for every ``w`` in the box ``W = [lo, hi]``
meeting the rows ``a_i . w + b_i >= 0`` of ``A``. Weak LP duality proves a row for any
multipliers ``y >= 0``:

.. math:: g \\cdot w + f \\;\\ge\\; \\min_{w \\in W}\\,(g - \\textstyle\\sum_i y_i a_i) \\cdot w
          \\; + \\; f - \\textstyle\\sum_i y_i b_i

and the minimum over a box is closed form (each coordinate at the end of its interval that
the sign of its coefficient picks). ``y = 0`` is the plain box worst case (a robust MPC's
constraint tightening); otherwise ``y`` is suggested by HiGHS's dual solution of the float LP
(or the multipliers that proved the previous row), rounded to a rational ``>= 0``, and the
inequality is evaluated in exact integer arithmetic: the float solver only *suggests*, the
proof is exact. Non-vacuity (some ``w`` in ``W`` meets ``A``) is shown by an exact witness.

The answer is one-sided: ``(True, satisfiable)`` only with a proof, and ``None`` when the
formula is outside the fragment or no proof was found -- the caller then asks Z3
(:func:`synth.exact.certify`). It shares no encoding with the search (it reads the system's
exact unrolling, :meth:`synth.systems.LinearSystem.affine`).
"""

from __future__ import annotations

import functools
import itertools
import math
from fractions import Fraction
from typing import Any

import numpy as np

from .blocklp import BlockLPs
from .compiled import Alternatives, Compiled, plain
from .stl import Always, And, BoolConst, Formula, Implies, Not, Pred
from .systems import Box, Choices

__all__ = ["certify_linear", "certify_linear_affine", "forget", "robust_affine", "robust_plan"]


def forget() -> None:
    """Drop the warm LPs and windows kept across calls (:class:`_AffineLP` and
    :class:`_PlanLP`, whose HiGHS basis decides which of several optimal vertices a
    degenerate LP returns, :class:`_Blocks` and :class:`_Window`): a run that calls this
    first chooses the same plans whatever ran before it in the process (the
    receding-horizon loop does, at each reset)."""
    _AffineLP._last.clear()
    _Window._recent.clear()
    _GAINS.clear()
    _GAIN_PARTS.clear()
    _LAYOUT_GAINS.clear()
    _LAYOUT_FIXED.clear()
    _LAYOUT_BOX.clear()
    _REDUCED.clear()
    _BASES.clear()
    _BOX_PARTS.clear()
    _LAYOUTS.clear()
    _Blocks.cache.clear()
    _PlanLP.cache.clear()
    _LPData._parts.clear()

# the gains asked of each worst-case LP matrix (_LPData.key), kept across windows: the next
# loop step asks the same ones of the same matrix with other constants (_Prover._batch)
_GAINS: dict[tuple, dict[tuple, None]] = {}
# a gain's box minimum over the free disturbances (real units), by (id(gain), layout number)
_BOX_PARTS: dict[tuple, tuple] = {}
_LAYOUTS: dict[tuple, int] = {}  # a window's free steps and their box -> its number
_LAYOUT_NUMBERS = itertools.count()
# a gain's single LP's optimal basis, by (matrix key, gain): the block LP's first basis
_BASES: dict[tuple, tuple[list, list]] = {}
# a gain reduced by multipliers of the assumption rows (_Prover._reduced), kept across windows
_REDUCED: dict[tuple, tuple] = {}
_UNSOLVED = object()  # a gain whose LP this window has not asked yet (_Prover._lp)
# the gains met under each layout number, in the order first met, as _GAIN_PARTS keeps them,
# and their fixed parts stacked: a window's float bounds all at once (_Prover._prefill)
_LAYOUT_GAINS: dict[int, list] = {}
_LAYOUT_FIXED: dict[int, tuple[int, np.ndarray]] = {}
_LAYOUT_BOX: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # a layout's free box in floats
# a gain's split into free and fixed disturbances, by (id(gain), layout number), kept across
# windows (the instances' gains are cached objects of synth.linear._Lin)
_GAIN_PARTS: dict[tuple, tuple] = {}

_DUAL_BITS = 24  # LP multipliers are rounded to multiples of 2**-24 (any y >= 0 is valid)
_SNAP_DEN = 10**6  # or read as rationals of at most this denominator (Prover.tighten)
_SELECT_TOL = 1e-7  # relative slack of a warm start's rows in floats (robust_plan)
_PLAN_MARGIN = 1e-8  # relative margin of the optimal plan's rows (robust_plan)


def certify_linear(problem, controls: Any, assumption: Formula | None = None, *,
                   satisfiable: bool = False) -> tuple[bool, bool | None] | None:
    """An exact certificate of a plan, like :func:`synth.exact.certify`, without Z3:
    ``(True, satisfiable)`` when ``controls`` (H rows of n_u exact numbers, in U) provably
    win ``problem.formula`` at ``t = 0`` against every disturbance sequence in ``W`` and --
    with an ``assumption`` -- some sequence provably meets it (``satisfiable`` True; ``None``
    without an assumption). ``None`` when the formula is outside the linear fragment or no
    proof was found (ask :func:`synth.exact.certify`). Never ``False``. ``satisfiable``:
    the caller has already shown exactly that ``assumption`` (which reads no input) is
    satisfiable in ``W`` -- the loop's width check does -- so no witness is sought."""
    win = _Window.of(problem)
    if win is None:
        return None
    u = _fractions(controls)
    if len(u) != win.lin.H * win.lin.n_u or not _inputs_in_sets(problem, u):
        return None
    return win.certify(win.plan(u), assumption, satisfiable)


def certify_linear_affine(problem, v: Any, K: Any, assumption: Formula | None = None
                          ) -> tuple[bool, bool | None] | None:
    """:func:`certify_linear` for an affine causal strategy ``u_t = v_t + K_t . w_<t`` (the
    shapes of :func:`synth.exact.certify_affine`): ``u`` in U for every ``w`` in ``W``
    (interval arithmetic, exact), then the window with ``u`` substituted (still affine in
    ``w``). ``None`` when no proof was found."""
    win = _Window.of(problem)
    if win is None:
        return None
    strategy = win.strategy(v, K)
    if strategy is None or not win.inputs_in_sets(problem, strategy):
        return None
    return win.certify(strategy, assumption)


# --------------------------------------------------------------------------- exact forms


def _fractions(rows) -> list[Fraction]:
    """The entries of ``rows`` as exact Fractions, flat (those already Fractions as they are)."""
    return [v if type(v) is Fraction else Fraction(v) for row in rows for v in row]


def _lcm_den(values) -> int:
    d = 1
    for x in values:
        q = x.denominator if isinstance(x, (Fraction, int)) else Fraction(x).denominator
        if d % q:
            d = math.lcm(d, q)
    return d


def _ints(values, scale: int) -> np.ndarray:
    """``values * scale`` as an object array of Python ints (exact: scale clears every
    denominator)."""
    out = np.empty(len(values), dtype=object)
    for j, x in enumerate(values):
        x = x if isinstance(x, Fraction) else Fraction(x)
        k, r = divmod(scale, x.denominator)
        assert r == 0, "the scale must clear every denominator"
        out[j] = x.numerator * k
    return out


class _Lin:
    """A system's exact unrolling over ``H`` steps as integers over one denominator ``D``,
    and each predicate instance as an integer affine form (cached: the windows of a run
    share the system and the horizon)."""

    _cache: dict = {}

    @classmethod
    def of(cls, system, H: int) -> _Lin:
        key = (system, H)
        if key not in cls._cache:
            if len(cls._cache) > 16:
                cls._cache.clear()
            cls._cache[key] = cls(system, H)
        return cls._cache[key]

    def __init__(self, system, H: int):
        aff = system.affine(H, exact=True)
        self.H, self.n_x, self.n_u, self.n_w = H, system.n_x, system.n_u, system.n_w
        D = _lcm_den([*aff.Phi.ravel(), *aff.Gu.ravel(), *aff.Gw.ravel(), *aff.d.ravel()])
        self.D = D
        def conv1(x):  # x D, an integer: D is a multiple of x's denominator
            x = x if isinstance(x, Fraction) else Fraction(x)
            return x.numerator * (D // x.denominator)

        conv = np.vectorize(conv1, otypes=[object])
        self.Phi, self.Gu, self.Gw, self.d = (conv(a) if a.size else a.astype(object)
                                              for a in (aff.Phi, aff.Gu, aff.Gw, aff.d))
        self.kind = {n: ("x", i) for i, n in enumerate(system.states)}
        self.kind.update({n: ("u", i) for i, n in enumerate(system.inputs)})
        self.kind.update({n: ("w", i) for i, n in enumerate(system.disturbances)})
        self._inst: dict = {}
        self._neg: dict = {}

    def negated(self, p: Pred) -> Pred:
        """``p.negated()``, one object per ``p`` (instances are cached by identity: a fresh
        negation per walk would rebuild them, and grow the cache, at every step)."""
        got = self._neg.get(id(p))
        if got is None or got[0] is not p:
            got = self._neg[id(p)] = (p, p.negated())
        return got[1]

    def instance(self, p: Pred, t: int):
        """``(gx, gu, gw, c, strict)``: the instance's value times a positive integer scale is
        ``gx . x0 + gu . u + gw . w + c`` (integer vectors and an integer ``c``), or
        ``None`` when it reads outside the run."""
        key = (id(p), t)  # by identity: hashing a Pred's Fractions costs more than the lookup
        got = self._inst.get(key)
        if got is None or got[0] is not p:  # the Pred kept in the value keeps its id unique
            got = self._inst[key] = (p, self._build(p, t))
        return got[1]

    def instance_float(self, p: Pred, t: int):
        """The instance of :meth:`instance` in floats, divided by its largest coefficient:
        ``(gx, gu, c, n)`` with ``n`` that divisor (the disturbance part stays the exact
        ``gw``, the key of the worst-case bound). Only the plan search reads it."""
        key = (id(p), t, "f")
        got = self._inst.get(key)
        if got is None or got[0] is not p:
            inst = self.instance(p, t)
            val = None
            if inst is not None:
                gx, gu, gw, c, _ = inst
                n = float(max([1, abs(c), *(abs(x) for x in (*gx, *gu, *gw))]))
                val = (np.array([float(x) / n for x in gx]),
                       np.array([float(x) / n for x in gu]), float(c) / n, n)
            got = self._inst[key] = (p, val)
        return got[1]

    def _build(self, p: Pred, t: int):
        H, D = self.H, self.D
        Dp = _lcm_den([p.const, *(k for _, k in p.terms)])  # c below is then an integer
        gx = np.zeros(self.n_x, dtype=object)
        gu = np.zeros(H * self.n_u, dtype=object)
        gw = np.zeros(H * self.n_w, dtype=object)
        c = -(p.const * Dp).numerator * D
        for name, k in p.terms:
            what, i = self.kind[name]
            kk = (k * Dp).numerator  # an integer: Dp clears the coefficients' denominators
            if what == "x":
                if not 0 <= t <= H:
                    return None
                gx += kk * self.Phi[t, i]
                gu += kk * self.Gu[t, i]
                gw += kk * self.Gw[t, i]
                c += kk * self.d[t, i]
            elif not 0 <= t < H:
                return None
            elif what == "u":
                gu[t * self.n_u + i] += kk * D
            else:
                gw[t * self.n_w + i] += kk * D
        if p.sign < 0:
            gx, gu, gw, c = -gx, -gu, -gw, -c
        return gx, gu, gw, c, p.strict


class _Controls:
    """Fixed controls in a window's integer units: the u-part of every instance as
    ``gu . u`` (a plan) or ``(gu . v, K^T gu)`` (an affine strategy), both over the scale
    ``V`` of the window's values."""

    def __init__(self, u_int: np.ndarray, K_int: np.ndarray | None, scale_k: int):
        self.u, self.K, self.k = u_int, K_int, scale_k


class _Window:
    """One problem's numbers in integer units: ``V`` clears the denominators of ``x0``,
    the disturbance bounds and the controls."""

    def __init__(self, problem, lin: _Lin, lo, hi):
        self.problem, self.lin = problem, lin
        self.x0 = [Fraction(v) for v in problem.x0]
        self.lo, self.hi = lo, hi
        self.sets = problem.flat_sets("w")
        self.prover: _Prover | None = None  # robust_plan's, kept across its rounds
        self.no_prover = False  # the assumption has no rows a prover takes
        self.objective = None  # robust_plan's float objective (_objective_float), once
        self._lay = None  # (key, free, fixed): box_min's layout

    _recent: dict[int, tuple[Any, _Window | None]] = {}

    @classmethod
    def of(cls, problem) -> _Window | None:
        """The window of ``problem``, shared by the calls on the same problem object (a
        loop step's plan search and its certificate reuse one prover's exact bounds)."""
        got = cls._recent.get(id(problem))
        if got is not None and got[0] is problem:  # the problem kept in the value: id unique
            return got[1]
        win = cls._build(problem)
        if len(cls._recent) >= 8:
            cls._recent.clear()
        cls._recent[id(problem)] = (problem, win)
        return win

    @classmethod
    def _build(cls, problem) -> _Window | None:
        lo, hi = [], []
        for st in problem.flat_sets("w"):
            if not isinstance(st, (Box, Choices)):
                return None
            lo.append(st.lo)  # a finite set's hull: a lower bound over it holds on the set
            hi.append(st.hi)
        return cls(problem, _Lin.of(problem.system, problem.horizon), lo, hi)

    # the controls, in integer units ------------------------------------------------------

    def _scale(self, extra) -> None:
        self.V = _lcm_den([*self.x0, *self.lo, *self.hi, *extra])
        self.x0_i = _ints(self.x0, self.V)
        self.lo_i, self.hi_i = _ints(self.lo, self.V), _ints(self.hi, self.V)

    def plan(self, u: list[Fraction]) -> _Controls:
        self._scale(u)
        return _Controls(_ints(u, self.V), None, 1)

    def strategy(self, v, K) -> _Controls | None:
        lin = self.lin
        n_u, n_w, H = lin.n_u, lin.n_w, lin.H
        flat_v = [Fraction(x) for row in v for x in row]
        rows = [[Fraction(g) for g in K[t][i]] for t in range(len(K)) for i in range(n_u)]
        if len(flat_v) != H * n_u or len(rows) != H * n_u:
            return None
        for idx, r in enumerate(rows):
            if len(r) != (idx // n_u) * n_w:  # causal: u_t reads w_0 .. w_{t-1}
                return None
        self._scale(flat_v)
        dk = _lcm_den(g for r in rows for g in r)
        K_int = np.zeros((H * n_u, H * n_w), dtype=object)
        for idx, r in enumerate(rows):
            for j, g in enumerate(r):
                if g:
                    K_int[idx, j] = (g * dk).numerator
        return _Controls(_ints(flat_v, self.V * dk), K_int, dk)

    def inputs_in_sets(self, problem, c: _Controls) -> bool:
        """Each ``u_t = v_t + K_t w`` stays in its (box) set for every ``w`` in the box."""
        lin = self.lin
        for idx in range(lin.H * lin.n_u):
            t, i = divmod(idx, lin.n_u)
            st = problem.set_at(problem.system.inputs[i], t)
            if not isinstance(st, Box):
                return False
            g = c.K[idx]
            base = c.u[idx]
            low = base + _box_min(g, self.lo_i, self.hi_i)
            high = base - _box_min(-g, self.lo_i, self.hi_i)
            scale = self.V * c.k
            if low < st.lo * scale or high > st.hi * scale:
                return False
        return True

    def box_min(self, g) -> int:
        """``_box_min(g, lo_i, hi_i)`` (``min g . w_V`` over the box, exact): the free
        disturbances' part kept per gain (by identity) and layout across windows, in real
        units -- the free steps' box is the same from one window to the next -- times ``V``,
        plus the fixed ones' values."""
        layout = self._layout()
        key = (id(g), layout[0])
        got = _BOX_PARTS.get(key)
        if got is None or got[0] is not g:
            free, fixed = layout[1], layout[2]
            part = sum((Fraction(int(g[j])) * (self.lo[j] if g[j] > 0 else self.hi[j])
                        for j in free if g[j]), Fraction(0))
            if len(_BOX_PARTS) > 100_000:
                _BOX_PARTS.clear()
            got = _BOX_PARTS[key] = (g, part, [j for j in fixed if g[j]])
        _, part, fixed = got
        out = part.numerator * (self.V // part.denominator)
        for j in fixed:
            out += int(g[j]) * int(self.lo_i[j])
        return out

    def _layout(self):
        """Which disturbances the window leaves free: (a key, the free, the fixed)."""
        if self._lay is None:
            free = tuple(j for j in range(len(self.lo)) if self.lo[j] != self.hi[j])
            fixed = [j for j in range(len(self.lo)) if self.lo[j] == self.hi[j]]
            # the key names the free steps' box too (its values enter the kept part), as a
            # small number: hashed once per window, not at every lookup
            box = (free, tuple(self.lo[j] for j in free), tuple(self.hi[j] for j in free))
            if len(_LAYOUTS) > 1024:
                _LAYOUTS.clear()
            number = _LAYOUTS.get(box)
            if number is None:  # never reused: a window keeps its number past a clear
                number = _LAYOUTS[box] = next(_LAYOUT_NUMBERS)
            self._lay = (number, free, fixed)
        return self._lay

    def row(self, c: _Controls, inst) -> tuple[np.ndarray, int]:
        """An instance as ``(g, f)``: its value times a positive scale is ``g . w_V + f``,
        ``w_V = V w`` the disturbances in the window's units."""
        gx, gu, gw, const, _ = inst
        fixed = int(np.dot(gx, self.x0_i)) if len(gx) else 0
        cV = const * self.V
        if c.K is None:
            return gw, fixed + (int(np.dot(gu, c.u)) if len(gu) else 0) + cV
        f = c.k * (fixed + cV) + (int(np.dot(gu, c.u)) if len(gu) else 0)
        g = c.k * gw + (np.dot(gu, c.K) if len(gu) else 0)
        return g, f

    # the check -----------------------------------------------------------------------

    def certify(self, c: _Controls, assumption, satisfiable: bool = False
                ) -> tuple[bool, bool | None] | None:
        phi = self.problem.formula
        lhs, rhs = (phi.lhs, phi.rhs) if isinstance(phi, Implies) else (BoolConst(True), phi)
        # the plan search's prover when it has one: its rows are the assumption's, which
        # read no input (_Region._prover), so they are the rows at any controls (in the
        # prover's units): the assumption is not walked again
        prover = self.prover
        A = True if prover is not None else self.linearize(lhs, c)
        G = self.linearize(rhs, c)
        if A is None or G is None or A is False or G is False:
            return None  # outside the fragment, vacuous, or lost: the full check says which
        if prover is None:
            rows = [] if A is True else A
            if not plain(rows) or any(strict for *_, strict in rows):
                return None  # a disjunctive assumption, or a strict row the LP would relax
            prover = _Prover(rows, self)
        if G is not True and not _proves_all(prover, G):
            return None
        if assumption is None:
            return True, None
        if satisfiable:
            return True, True
        return (True, True) if self.witness(assumption, c, prover, lhs) else None

    def linearize(self, phi: Formula, c: _Controls):
        """``phi`` at ``t = 0`` with the controls fixed (the formula's instances and
        structure compiled once, :mod:`synth.compiled`): a decided truth value, a conjunction of
        rows ``(g, f, strict)`` (``g . w_V + f >= 0``, ``> 0`` when strict) and of
        :class:`~synth.compiled.Alternatives` (two or more undecided disjuncts), or
        ``None`` outside the fragment (``U``, a read outside the run)."""
        return Compiled.of(self.lin, phi).linearize(self, c)

    def witness(self, assumption: Formula, c: _Controls, prover: _Prover,
                lhs: Formula | None = None) -> bool:
        """Some ``w`` in the sets meets ``assumption``, shown by an exact witness: 0 per
        coordinate where the set holds it (a lead holding its speed), else the low end; then
        the LP's last feasible point. When ``assumption`` is the window's premise ``lhs``
        and ``prover`` the plan search's, its rows are the prover's (units ``V0``)."""
        V = self.V
        if prover is self.prover and assumption == lhs:
            got, V = prover.rows, prover.V0
            if not got:
                return True
        else:
            got = self.linearize(assumption, c)
        if not isinstance(got, list):
            return got is True
        if not plain(got):
            return False  # a disjunctive assumption: the exact check finds its witness
        zero = Fraction(0)  # (the sets' exact membership, skipping contains()'s conversion)
        candidates = [[zero if st._contains(zero) else st.lo for st in self.sets]]
        pt = prover.point()
        if pt is not None and all(st._contains(x) for st, x in zip(self.sets, pt, strict=True)):
            candidates.append(pt)
        for w in candidates:  # g . (V w) + f >= 0  <=>  V g . (L w) + L f >= 0
            L = _lcm_den(w)
            wL = _ints(w, L)
            if all(_holds(V * int(np.dot(g, wL)) + L * f, s) for g, f, s in got):
                return True
        return False


class _Prover:
    """Proves rows ``g . w_V + f >= 0`` over the box and the assumption rows (module
    docstring): the box alone, the multipliers that proved the last row, then HiGHS's duals."""

    def __init__(self, rows, win: _Window):
        # the rows and the box in the window's units at creation (``V0``); the bounds are
        # kept in real units, so a window re-scaled for other controls reuses them
        self.rows, self.win = rows, win
        self.V0, self.lo0, self.hi0 = win.V, win.lo_i, win.hi_i
        self.last: tuple[int, list[tuple[int, int]]] | None = None  # multipliers (_dual_bound)
        self.h = None
        self.w: np.ndarray | None = None  # the last LP's primal point (point())
        self._lpdata: _LPData | None = None
        self.batched = False  # the gains of earlier windows solved (_batch)
        self.bounds: dict[tuple, Fraction] = {}
        self.tightened: set[tuple] = set()
        self.lps: dict[tuple, tuple[float, list] | None] = {}
        self.floats: dict[int, tuple] = {}  # id(gain) -> (gain, float_bound)

    def proves(self, g, f, strict: bool) -> bool:
        """``g . w_V + f >= 0`` (``> 0``) for every ``w`` in the box and the assumption rows,
        in the window's *current* units."""
        V = self.win.V
        if _holds(self.win.box_min(g) + f, strict):
            return True
        if not self.rows:
            return False
        if tuple(g) not in self.bounds and self.last and \
                _holds(V * self._dual_bound(g, self.last) + f, strict):
            return True
        return _holds(V * self.lower_bound(g) + f, strict) or \
            _holds(V * self.tighten(g) + f, strict)

    def lower_bound(self, g) -> Fraction:
        """An exact lower bound of ``min g . w`` (real units) over the box and the assumption
        rows (whose ``f`` must not depend on the plan): the box's, or LP duality's when
        better. Cached per ``g`` (the instances of a window share few disturbance gains)."""
        key = tuple(g)
        if key not in self.bounds:
            self.bounds[key] = self._lower_bound(g)
        return self.bounds[key]

    def _lower_bound(self, g) -> Fraction:
        best = Fraction(_box_min(g, self.lo0, self.hi0), self.V0)
        if not self.rows:
            return best
        for ys in (self.last, self._duals(g)):
            if not ys:
                continue
            bound = self._dual_bound(g, ys)
            if bound > best:
                best, self.last = bound, ys
        return best

    def tighten(self, g) -> Fraction:
        """:meth:`lower_bound` with the LP's multipliers also read as the nearest rationals
        of small denominator (the exact optimal duals whenever theirs are small: the bound
        is then the exact worst case, where the rounding to ``2**-bits`` loses ~1e-8 that a
        tight plan lacks). Asked only when the bound falls short; any ``y >= 0`` is sound."""
        key = tuple(g)
        best = self.lower_bound(g)
        if key in self.tightened:
            return best
        self.tightened.add(key)
        if self.rows:
            ys = self._duals(g, snap=True)
            if ys:
                best = max(best, self._dual_bound(g, ys))
        self.bounds[key] = best
        return best

    def _dual_bound(self, g, ys) -> Fraction:
        """The exact lower bound of ``g . w`` (real units) that the multipliers ``ys``
        (``(scale, [(i, y_i scale)])``: integers over ``scale``) prove (module docstring):
        the box's minimum of ``g - sum y_i a_i`` plus ``-sum y_i b_i``, in the units ``V0``
        of the rows."""
        scale, pairs = ys
        const = 0
        for i, y in pairs:
            const -= y * self.rows[i][1]
        return Fraction(_box_min(self._reduced(g, scale, pairs), self.lo0, self.hi0) + const,
                        scale * self.V0)

    def _reduced(self, g, scale: int, pairs) -> np.ndarray:
        """``g scale - sum y_i a_i`` (exact integers), kept across windows: it reads the
        gains only (the same objects from step to step), not the window's numbers."""
        rows = self.rows
        key = (id(g), scale, tuple(pairs), tuple(id(rows[i][0]) for i, _ in pairs))
        got = _REDUCED.get(key)
        if got is not None and got[0] is g and all(
                a is rows[i][0] for a, (i, _) in zip(got[1], pairs, strict=True)):
            return got[2]
        red = g * scale
        for i, y in pairs:
            red = red - y * rows[i][0]
        if len(_REDUCED) > 20_000:
            _REDUCED.clear()
        _REDUCED[key] = (g, [rows[i][0] for i, _ in pairs], red)
        return red

    def float_bound(self, g) -> float:
        """``min g . w`` (real units) over the box and the assumption rows, as HiGHS's LP
        finds it in floats (a candidate's number, never a proof). Kept per gain object for
        the window (its hints and rounds ask the same gains)."""
        memo = self.floats.get(id(g))
        if memo is not None and memo[0] is g:
            return memo[1]
        if not self.batched:
            self._prefill()
            memo = self.floats.get(id(g))
            if memo is not None and memo[0] is g:
                return memo[1]
        got = self._lp(g, duals=False)
        val = float(_box_min(g, self.lo0, self.hi0)) / float(self.V0) if got is None else got[0]
        self.floats[id(g)] = (g, val)
        return val

    def _lp(self, g, duals: bool = True) -> tuple[float, list[tuple[int, float]]] | None:
        """The float LP ``min g . w`` over the box and the rows: its value (real units) and
        its multipliers ``y_i`` for the integer rows ``a_i`` (cached per ``g``). The
        disturbances the window fixes (the executed past) enter the rows' constants; the LP
        is over the free ones (:meth:`_data`). Every gain an earlier window with the same
        matrix asked for is solved at once at the first ask (:class:`_Blocks`); a new gain
        alone."""
        d = self._lpdata or self._data()
        if d.infeasible:
            return None
        mkey = (id(g), d.layout_no)
        memo = _GAIN_PARTS.get(mkey)
        if memo is None or memo[0] is not g:  # the gain kept in the value: its id unique
            gi = [int(x) for x in g]
            free = [gi[j] for j in d.free]
            k = math.gcd(*free) or 1  # one LP for the multiples of a gain
            if len(_GAIN_PARTS) > 100_000:
                _GAIN_PARTS.clear()
                _LAYOUT_GAINS.clear()
                _LAYOUT_FIXED.clear()
            memo = _GAIN_PARTS[mkey] = (g, k, tuple(x // k for x in free),
                                        np.array([float(gi[j]) for j in d.fixed]))
            _LAYOUT_GAINS.setdefault(d.layout_no, []).append(memo)
        _, k, key, g_fixed = memo
        fixed = float(g_fixed @ d.lo_fixed) if len(g_fixed) else 0.0
        got = self.lps.get(key, _UNSOLVED)
        if got is _UNSOLVED:
            if not self.batched:
                self._prefill()
            got = self.lps.get(key, _UNSOLVED)
            if got is _UNSOLVED:
                got = self.lps[key] = self._single(d, key)
        if got is None:
            return None
        if not duals:
            return got[0] * k + fixed, []
        if not isinstance(got[1], list):  # a block's duals, read into multipliers once asked
            got = self.lps[key] = (got[0], self._multipliers(d, key, got[1]))
        return got[0] * k + fixed, [(i, y * k) for i, y in got[1]]

    def _prefill(self) -> None:
        """The window's first ask: the gains of earlier windows solved at once
        (:meth:`_batch`), and the float bound of every gain met under this layout whose LP
        that solved kept for :meth:`float_bound`, with their fixed parts in one product
        (what :meth:`_lp` computes gain by gain, up to the last bit of the sum)."""
        d = self._lpdata or self._data()
        if d.infeasible:
            return
        self.batched = True
        self._batch(d)
        entries = _LAYOUT_GAINS.get(d.layout_no)
        if not entries:
            return
        got = _LAYOUT_FIXED.get(d.layout_no)
        if got is None or got[0] != len(entries):
            F = np.array([e[3] for e in entries]).reshape(len(entries), len(d.fixed))
            got = _LAYOUT_FIXED[d.layout_no] = (len(entries), F)
        F = got[1]
        fixed = (F @ d.lo_fixed).tolist() if F.shape[1] else [0.0] * len(entries)
        lps, floats = self.lps, self.floats
        for (g, k, key, _), fx in zip(entries, fixed, strict=True):
            lp = lps.get(key)
            if lp is not None:
                floats[id(g)] = (g, lp[0] * k + fx)

    def _data(self) -> _LPData:
        if self._lpdata is None:
            self._lpdata = _LPData(self.rows, self.win, self.V0, self.lo0)
        return self._lpdata

    @staticmethod
    @functools.lru_cache(maxsize=8192)
    def _norm(key) -> int:
        """A gain's largest coefficient (its LP's cost scale)."""
        return max(abs(x) for x in key) or 1

    def _result(self, d: _LPData, key, val: float, y: np.ndarray):
        """One gain's LP answer as :meth:`_lp` keeps it: the value over the free
        disturbances, for ``key`` itself, and the LP's duals ``y`` (read into the integer
        rows' multipliers by :meth:`_multipliers` when a proof asks for them)."""
        return val * self._norm(key), y

    def _multipliers(self, d: _LPData, key, y: np.ndarray) -> list[tuple[int, float]]:
        """The multipliers of the integer rows from the LP's duals ``y`` (the LP row ``i`` is
        ``A_i = a_i[free] / norm_i``, the cost ``key / norm_g``: ``y_i (key / norm_g) ~ (y_i
        / norm_i) a_i``)."""
        norm_g = self._norm(key)
        return [(int(d.rowidx[i]), float(y[i]) * norm_g / d.norms[i])
                for i in np.flatnonzero(y > 1e-12)]

    def _batch(self, d: _LPData) -> None:
        """The gains seen for this matrix (:data:`_GAINS`), all solved in one LP."""
        keys = list(_GAINS.get(d.key, ()))
        if not keys:
            return
        got = _Blocks.solve(d, keys)
        if got is None:
            return
        vals, Y, W = got
        for key, val, y in zip(keys, vals, Y, strict=True):
            self.lps[key] = self._result(d, key, float(val), y)
        self.w = d.full(W[0])

    def _single(self, d: _LPData, key):
        """HiGHS's optimum for one gain, and the gain noted for the next window."""
        import highspy

        table = _GAINS.setdefault(d.key, {})
        if len(_GAINS) > 64:
            _GAINS.clear()
            _GAINS[d.key] = table
        table[key] = None
        if not any(key):
            return 0.0, []
        h = self._model()
        cost = d.cost(key)
        h.changeColsCost(len(cost), np.arange(len(cost), dtype=np.int32), cost)
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        sol = h.getSolution()
        self.w = d.full(np.array(sol.col_value, dtype=float))
        y = np.maximum(np.array(sol.row_dual, dtype=float), 0.0)
        basis = h.getBasis()  # the block LP's first solve starts from it (_Blocks)
        if basis.valid:
            if len(_BASES) > 4096:
                _BASES.clear()
            _BASES[(d.key, key)] = (list(basis.col_status), list(basis.row_status))
        return self._result(d, key, float(cost @ np.array(sol.col_value)), y)

    def _duals(self, g, snap: bool = False) -> tuple[int, list[tuple[int, int]]] | None:
        """Multipliers from the float LP: ``round(y_i 2**bits * |g| / |a_i|)`` over
        ``2**bits``, or (``snap``) each the nearest rational of denominator at most
        ``_SNAP_DEN``, over their common denominator."""
        got = self._lp(g)
        if got is None:
            return None
        ys = got[1]
        if snap:
            fr = [(i, Fraction(y).limit_denominator(_SNAP_DEN)) for i, y in ys]
            fr = [(i, y) for i, y in fr if y > 0]
            L = _lcm_den(y for _, y in fr)
            return L, [(i, y.numerator * (L // y.denominator)) for i, y in fr]
        scale = 1 << _DUAL_BITS
        return scale, [(i, yi) for i, y in ys if (yi := round(y * scale)) > 0]

    def _model(self):
        if self.h is None:
            self.h = self._data().model(1)
        return self.h

    def point(self) -> list[Fraction] | None:
        """The last LP's primal point (a candidate witness of non-vacuity, checked exactly)."""
        if self.w is None:
            return None
        return [Fraction(float(x)) for x in self.w]


class _LPData:
    """A prover's float LP in real units over the disturbances the window leaves free
    (``lo < hi``; the fixed ones, the executed past, move into the constants): rows
    ``A_i . w >= beta_i`` with ``A_i = a_i[free] / norm_i``; rows with no free coefficient
    are dropped (``infeasible`` when one fails). ``key`` names the matrix and the box: the
    next loop step's window has the same, with other constants ``beta``."""

    # the parts fixed by the rows' gains and the layout, kept across windows: a loop step's
    # assumption rows are the same instances (the same gain objects) with other constants
    _parts: dict[tuple, tuple] = {}

    def __init__(self, rows, win: _Window, V: int, lo_V0):
        n = len(win.lo)
        # which disturbances are free (the gains' split) and their box, as a small number
        self.layout_no, free, self.fixed = win._layout()
        self.free, self.layout = list(free), free
        self.lo_fixed = np.array([float(win.lo[j]) for j in self.fixed], dtype=float)
        box = _LAYOUT_BOX.get(self.layout_no)
        if box is None:
            if len(_LAYOUT_BOX) > 1024:
                _LAYOUT_BOX.clear()
            box = (np.array([float(win.lo[j]) for j in free], dtype=float),
                   np.array([float(win.hi[j]) for j in free], dtype=float))
            for a in box:
                a.flags.writeable = False  # shared by every window of the layout
            _LAYOUT_BOX[self.layout_no] = box
        self.lo, self.hi = box
        m = len(rows)
        gains = [a for a, _, _ in rows]
        R_fixed, norm, self.A = self._matrix(gains, n)
        # the rows' constants times V with the fixed disturbances moved in (exact integers)
        const = np.array([-int(b) for _, b, _ in rows], dtype=object)
        if self.fixed and m:
            const = const - R_fixed.dot(np.asarray(lo_V0, dtype=object)[self.fixed])
        keep = [i for i in range(m) if norm[i]]
        # a row with no free disturbance: 0 >= const decides it
        self.infeasible = any(const[i] > 0 for i in range(m) if not norm[i])
        self.norms = [int(norm[i]) for i in keep]
        self.rowidx = keep
        self.beta = np.array([int(const[i]) / (nm * V) for i, nm in
                              zip(keep, self.norms, strict=True)], dtype=float)
        self.key = (self.A.shape, self.A.tobytes(), self.lo.tobytes(), self.hi.tobytes())

    def _matrix(self, gains, n: int):
        """The rows' fixed-disturbance columns (exact), their norms over the free ones and
        the normalized float matrix ``A``, cached per gains (by identity) and layout."""
        key = (tuple(id(a) for a in gains), self.layout, n)
        got = self._parts.get(key)
        if got is not None and all(a is b for a, b in zip(got[0], gains, strict=True)):
            return got[1:]
        m = len(gains)
        R = np.array(gains, dtype=object).reshape(m, n)  # Python ints
        Rf = R[:, self.free]
        norm = np.abs(Rf).max(axis=1) if self.free and m else np.zeros(m, dtype=object)
        keep = [i for i in range(m) if norm[i]]
        A = (Rf[keep].astype(float) / np.array([float(norm[i]) for i in keep])[:, None]
             ).reshape(len(keep), len(self.free))
        if len(self._parts) > 64:
            self._parts.clear()
        self._parts[key] = (list(gains), R[:, self.fixed], norm, A)
        return R[:, self.fixed], norm, A

    def cost(self, key) -> np.ndarray:
        norm_g = _Prover._norm(key)
        return np.array([x / norm_g for x in key], dtype=float)

    def full(self, w_free: np.ndarray) -> np.ndarray:
        """A point of the free disturbances with the fixed ones at their values."""
        w = np.empty(len(self.free) + len(self.fixed))
        w[self.free] = w_free
        w[self.fixed] = self.lo_fixed
        return w

    def model(self, blocks: int):
        """HiGHS's LP of ``blocks`` copies of these rows over disjoint copies of the free
        disturbances (block-diagonal), the constants ``beta`` in every block."""
        import highspy

        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        for opt in ("primal_feasibility_tolerance", "dual_feasibility_tolerance"):
            h.setOptionValue(opt, 1e-10)  # near-exact duals: their rounding rarely loses
        n, (m, _) = len(self.free), self.A.shape
        h.addVars(n * blocks, np.tile(self.lo, blocks), np.tile(self.hi, blocks))
        if m:
            r, c = np.nonzero(self.A)
            vals = self.A[r, c]
            per = np.bincount(r, minlength=m)
            starts = np.concatenate([[0], np.cumsum(np.tile(per, blocks))[:-1]])
            cols = np.concatenate([c + b * n for b in range(blocks)]).astype(np.int32)
            h.addRows(m * blocks, np.tile(self.beta, blocks), np.full(m * blocks, np.inf),
                      len(cols), starts.astype(np.int32), cols, np.tile(vals, blocks))
        return h


class _Blocks:
    """The worst-case LPs of many gains over one matrix, kept across windows (per matrix,
    :data:`cache`): a loop step changes only the constants ``beta``. The blocks are
    independent: each block's optimum and duals are those of that gain's own LP (a
    candidate's numbers; the exact certificate re-proves every bound).

    *From the last bases.* A change of ``beta`` leaves every last optimal basis dual
    feasible, so :class:`synth.blocklp.BlockLPs` restarts the dual simplex method from them
    for all blocks at once (none or a few pivots each; its answers are checked against the
    optimality conditions). Its first bases are the gains' own single-LP bases
    (:data:`_BASES`). When it gives up, HiGHS solves the block-diagonal LP (warm from the
    bases it reached) and its optimal bases seed the next step."""

    cache: dict[tuple, list] = {}

    @classmethod
    def solve(cls, d: _LPData, keys: list) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        import highspy

        tkeys = tuple(keys)
        n, (m, _) = len(d.free), d.A.shape
        got = cls.cache.get(d.key)
        if got is None or got[0] != tkeys:  # new blocks: their costs, bases from the singles
            if len(cls.cache) > 16:
                cls.cache.clear()
            C = np.array([d.cost(k) for k in keys]).reshape(len(keys), n)
            got = cls.cache[d.key] = [tkeys, None, C, cls._seeded(d, keys, C) if m else None]
        _, h, C, fast = got
        if fast is not None:
            res = fast.solve(d.beta)
            if res is not None:
                W, Y = res
                return (C * W).sum(axis=1), Y, W
            got[3] = None
        if h is None:  # HiGHS's block-diagonal model, built when first needed
            h = got[1] = d.model(len(keys))
            h.changeColsCost(C.size, np.arange(C.size, dtype=np.int32), C.ravel())
            if fast is None:
                cls._warm(h, d, keys)  # else from where the dual simplex stopped
        if fast is not None:
            basis = highspy.HighsBasis()
            basis.col_status, basis.row_status = (
                [highspy.HighsBasisStatus(v) for v in part] for part in fast.statuses())
            h.setBasis(basis)
        if m:
            B = len(keys) * m
            h.changeRowsBounds(B, np.arange(B, dtype=np.int32), np.tile(d.beta, len(keys)),
                               np.full(B, np.inf))
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        sol = h.getSolution()
        W = np.array(sol.col_value, dtype=float).reshape(len(keys), n)
        Y = np.maximum(np.array(sol.row_dual, dtype=float), 0.0).reshape(len(keys), m)
        if m:
            basis = h.getBasis()
            got[3] = BlockLPs.from_highs(d.A, d.lo, d.hi, C, basis.col_status,
                                         basis.row_status)
        return (C * W).sum(axis=1), Y, W

    @staticmethod
    def _singles(d: _LPData, keys) -> tuple[list, list] | None:
        """The gains' own optimal single-LP bases as one basis of the blocks, when every
        gain has one: each block is that gain's LP, so the blocks' bases together are
        optimal up to the change of the constants since."""
        parts = [_BASES.get((d.key, k)) for k in keys]
        if not parts or any(p is None for p in parts):
            return None
        return [s for p in parts for s in p[0]], [s for p in parts for s in p[1]]

    @classmethod
    def _seeded(cls, d: _LPData, keys, C) -> BlockLPs | None:
        got = cls._singles(d, keys)
        return None if got is None else BlockLPs.from_highs(d.A, d.lo, d.hi, C, *got)

    @classmethod
    def _warm(cls, h, d: _LPData, keys) -> None:
        import highspy

        got = cls._singles(d, keys)
        if got is not None:
            basis = highspy.HighsBasis()
            basis.col_status, basis.row_status = got
            h.setBasis(basis)


def _box_min(g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
    """``min over lo <= w <= hi`` of ``g . w``, exactly (integers)."""
    return int(np.sum(np.where(g > 0, g * lo, g * hi))) if len(g) else 0


def _holds(value, strict: bool) -> bool:
    return value > 0 if strict else value >= 0


def _proves_all(prover: _Prover, items) -> bool:
    """Every row of a linearized conjunction proved, and for each of its alternatives every
    row of one option (which makes the disjunction hold for every disturbance)."""
    for item in items:
        if isinstance(item, Alternatives):
            if not any(_proves_all(prover, option) for option in item):
                return False
        elif not prover.proves(*item):
            return False
    return True


def _inputs_in_sets(problem, u: list[Fraction]) -> bool:
    """Each exact input in its step's set (the sets' own exact membership)."""
    n_u, names = problem.system.n_u, problem.system.inputs
    for idx, val in enumerate(u):
        t, i = divmod(idx, n_u)
        if not problem.set_at(names[i], t)._contains(val):
            return False
    return True


# --------------------------------------------------------------------------- optimal plans


def robust_plan(problem, warm, *, rounds: int = 3) -> list[list[Fraction]] | None:
    """The objective-best open-loop plan of ``problem`` within the convex region that the
    warm start ``warm`` (H rows of n_u numbers, in U) selects: each disjunction of the window
    formula is replaced by its first disjunct that holds at the warm start (for an
    implication, its conclusion before the negated premise), every remaining instance that a
    disturbance moves by its worst case over ``W`` and the assumption (one small LP per
    disturbance gain, cached for the window: for a plan the bound does not depend on the
    plan), so the region is a polytope in ``u`` containing the warm start, and
    ``problem.objective`` (or, without one, 0) is minimized over it by HiGHS's LP. The region
    is re-selected at the optimum up to ``rounds`` times (each round's plan is feasible for
    the next, so the cost never rises); it is not when every disjunction took its first
    disjunct (that one holds at the optimum too).

    The search is in floats: it proposes, it proves nothing. Returns the plan as exact
    rationals (the floats HiGHS gave, clipped into U), or ``None`` when the LP finds no
    optimum (a region thinner than its margin), the window is outside the fragment, the
    assumption reads an input, or the warm start does not win by the bound. The caller certifies the
    answer exactly (:func:`certify_linear`, whose bounds reuse these LPs' multipliers): a
    float miss at a tight row is never executed. With no disjunction that the plan decides,
    the region is the whole set of plans that win by the worst-case bound, and the plan is
    the optimum over it (up to HiGHS's tolerance and the margin ``_PLAN_MARGIN``)."""
    win = _Window.of(problem)
    if win is None:
        return None
    u = _fractions(warm)
    if len(u) != win.lin.H * win.lin.n_u or not _inputs_in_sets(problem, u):
        return None
    best = None
    for _ in range(max(1, rounds)):
        region = _Region.select(win, u)
        if region is None:
            break
        if win.objective is None:  # once per window: its hints and rounds share it
            win.objective = _objective_float(problem)
        got = region.minimize(problem, win.objective)
        if got is None:  # no optimum in floats (a region thinner than the LP's margin)
            break
        stop, best, u = got == u or not region.chose, got, got
        # the same plan, or every disjunction took its first disjunct, which holds at the
        # optimum too (it lies in the region): re-selecting there gives the same region
        if stop:
            break
    n_u = win.lin.n_u
    return None if best is None else [best[t * n_u:(t + 1) * n_u] for t in range(win.lin.H)]


class _Region:
    """A polytope of plans, ``G u >= h`` (float rows over the flat inputs), that win the
    window by the worst-case bound as HiGHS's LP computes it: the rows of the disjuncts
    true at a warm start. A candidate's region: the plan chosen in it is certified exactly."""

    def __init__(self, rows, chose: bool, name: tuple | None = None):
        self.rows = rows  # (gu: float array, rhs: float, strict, the warm start's slack)
        self.chose = chose  # a disjunct after the first was chosen: re-selecting may differ
        self.name = name  # (the compiled formula, its leaves): the same rows' matrix

    @classmethod
    def select(cls, win: _Window, u0: list[Fraction]) -> _Region | None:
        phi = win.problem.formula
        rhs = phi.rhs if isinstance(phi, Implies) else phi
        prover = cls._prover(win)
        if prover is None:
            return None
        x0 = np.array([float(v) for v in win.x0])
        u = np.array([float(v) for v in u0])
        compiled = Compiled.of(win.lin, rhs)
        rows, chose, leaves = compiled.select(x0, u, prover.float_bound, _SELECT_TOL)
        return None if rows is None else cls(rows, chose, (compiled, leaves))

    @staticmethod
    def _prover(win: _Window) -> _Prover | None:
        """The window's prover over its assumption's rows, built once (the rows, and so
        the worst-case bounds, do not depend on the plan), or ``None`` when the assumption
        is outside the fragment, reads an input or has a strict row."""
        if win.prover is not None or win.no_prover:
            return win.prover
        win.no_prover = True
        phi = win.problem.formula
        lhs = phi.lhs if isinstance(phi, Implies) else BoolConst(True)
        win._scale([])  # units of x0 and the sets only: the bounds do not depend on u
        zero = _Controls(_ints([Fraction(0)] * (win.lin.H * win.lin.n_u), win.V), None, 1)
        A = win.linearize(lhs, zero)  # assumption rows must not read the plan
        if A is None or A is False or not Compiled.of(win.lin, lhs).free_of_u:
            return None
        if A is not True and not plain(A):
            return None  # a disjunctive assumption: not an LP's rows
        assume = [] if A is True else A
        if any(s for *_, s in assume):
            return None
        win.no_prover = False
        win.prover = _Prover(assume, win)
        return win.prover

    def minimize(self, problem, objective) -> list[Fraction] | None:
        """The flat plan (time-major) minimizing the objective over the region (HiGHS);
        ``objective`` is :func:`_objective_float` of ``problem``. The LP of a region with the
        same rows' matrix (the same leaves of the same compiled formula, the same objective
        parts) is kept across calls with its numbers changed (:class:`_PlanLP`) and restarted
        from its last optimal basis (1 simplex iteration where a cold start takes ~20). Where
        several plans are optimal, which one it returns may depend on that basis, so on the
        run's earlier steps: :func:`forget` (each reset) drops the models, so a run chooses
        the same plans in any process."""
        import highspy

        H, n_u = problem.horizon, problem.system.n_u
        sets = [problem.set_at(problem.system.inputs[i], t) for t in range(H) for i in range(n_u)]
        if not all(isinstance(s, Box) for s in sets):
            return None
        n = len(sets)
        lo = np.array([float(s.lo) for s in sets])
        hi = np.array([float(s.hi) for s in sets])
        cost, abs_rows = objective
        lp = _PlanLP.of(self, n, cost, abs_rows)
        lower = []
        if self.rows:
            rhs = np.array([r for _, r, _, _ in self.rows], dtype=float)
            strict = np.array([st for _, _, st, _ in self.rows], dtype=bool)
            slack = np.array([sl for *_, sl in self.rows], dtype=float)
            norm = lp.norm  # each row's largest coefficient (rows reading no input are not kept)
            # a margin against float misses (a plan that still misses fails the exact
            # check), never more than the warm start's slack: the warm start stays feasible
            margin = np.minimum(_PLAN_MARGIN * (1 + np.abs(rhs / norm)) * np.where(strict, 2, 1),
                                slack / norm)
            lower.append(rhs / norm + margin)
        if abs_rows:  # t_r >= |a_r . u + b_r|:  t_r - a_r.u >= b_r,  t_r + a_r.u >= -b_r
            b = np.array([bb for _, _, bb in abs_rows], dtype=float)
            lower.append(np.ravel(np.column_stack([b, -b])))
        h = lp.h
        h.changeColsBounds(n, np.arange(n, dtype=np.int32), lo, hi)
        if lower:
            low = np.concatenate(lower)
            h.changeRowsBounds(len(low), np.arange(len(low), dtype=np.int32), low,
                               np.full(len(low), np.inf))
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        x = np.minimum(np.maximum(np.asarray(h.getSolution().col_value[:n]), lo), hi)
        # fixed steps (degenerate boxes) keep their exact values
        return [s.lo if s.lo == s.hi else Fraction(v) for v, s in
                zip(x.tolist(), sets, strict=True)]


class _PlanLP:
    """The HiGHS model of :meth:`_Region.minimize`, kept per rows' matrix (the region's
    name, the objective's absolute rows) across calls: only its bounds change from one
    loop step to the next, and HiGHS restarts from the last optimal basis."""

    cache: dict[tuple, _PlanLP] = {}

    def __init__(self, key, region: _Region, n: int, cost, abs_rows):
        import highspy

        self.key, self.refs = key, (region.name, cost, _rows_base(abs_rows))
        h = self.h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        h.addVars(n, np.zeros(n), np.zeros(n))  # the bounds are set by each call
        self.norm = np.zeros(0)  # each region row's largest coefficient (the rows' scale)
        if region.rows:
            G = np.array([gu for gu, *_ in region.rows], dtype=float).reshape(len(region.rows), n)
            self.norm = np.abs(G).max(axis=1)
            _add_rows(h, G / self.norm[:, None], np.zeros(len(G)))
        if abs_rows:
            m = len(abs_rows)
            h.addVars(m, np.zeros(m), np.full(m, highspy.kHighsInf))
            cost = np.concatenate([cost, [wt for wt, _, _ in abs_rows]])
            Au = np.array([a for _, a, _ in abs_rows], dtype=float).reshape(m, n)
            M = np.zeros((2 * m, n + m))
            M[0::2, :n], M[1::2, :n] = -Au, Au
            M[np.arange(2 * m), n + np.repeat(np.arange(m), 2)] = 1.0
            _add_rows(h, M, np.zeros(2 * m))
        h.changeColsCost(len(cost), np.arange(len(cost), dtype=np.int32), cost)

    @classmethod
    def of(cls, region: _Region, n: int, cost, abs_rows) -> _PlanLP:
        a0 = _rows_base(abs_rows)
        if region.name is None:
            return cls(None, region, n, cost, abs_rows)
        compiled, leaves = region.name
        # by identity: the compiled formula, the cost vector and the absolute rows' matrix
        # are cached objects (kept in refs, so their ids stay unique while cached)
        key = (id(compiled), leaves, n, id(cost), id(a0), len(abs_rows))
        got = cls.cache.get(key)
        if got is not None and got.refs[0][0] is compiled and got.refs[1] is cost and \
                got.refs[2] is a0:
            return got
        if len(cls.cache) > 32:
            cls.cache.clear()
        got = cls.cache[key] = cls(key, region, n, cost, abs_rows)
        return got


def _rows_base(abs_rows):
    """The array the objective's absolute rows are views of (:func:`_objective_parts`'s
    cached ``Au``), or ``None``."""
    if not abs_rows:
        return None
    a = abs_rows[0][1]
    return a.base if a.base is not None else a


def _add_rows(h, M: np.ndarray, lower: np.ndarray) -> None:
    """The rows ``M z >= lower`` (dense float rows, their nonzeros passed) into HiGHS."""
    r, c = np.nonzero(M)
    starts = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=len(M)))[:-1]])
    h.addRows(len(M), lower, np.full(len(M), np.inf), len(c), starts.astype(np.int32),
              c.astype(np.int32), M[r, c])


def _objective_float(problem) -> tuple[np.ndarray, list[tuple[float, np.ndarray, float]]]:
    """``problem.objective`` over the flat inputs in floats: ``cost . u + sum w |a . u + b|``
    (+ a constant), the float counterpart of :meth:`synth.objective.Objective.lp_form` (the
    one exact form; ``tests/synth/test_robust_plan.py`` compares them): the nominal states
    read off the system's float unrolling ``x_t = Phi_t x0 + Gu_t u + Gw_t w + d_t``, whose
    parts that do not depend on ``x0`` and ``w`` are kept per (system, horizon, objective)
    (:func:`_objective_parts`). Only the optimizer reads it: the plan it picks is certified
    exactly, and its exact cost is :meth:`synth.objective.Objective.evaluate`'s."""
    obj = problem.objective
    if obj is None:
        return np.zeros(problem.horizon * problem.system.n_u), []
    cost, weights, Au, Bx, Bw, b0 = _objective_parts(problem.system, problem.horizon, obj)
    x0 = np.array([float(v) for v in problem.x0])
    w = np.array([float(v) for row in obj.nominal_disturbances(problem) for v in row])
    b = b0 + (Bx @ x0 if Bx.size else 0.0) + (Bw @ w if Bw.size else 0.0)
    return cost, [(wt, Au[r], float(b[r])) for r, wt in enumerate(weights)]


_OBJ_PARTS: dict[tuple, tuple] = {}


def _objective_parts(system, H: int, obj):
    """The parts of :func:`_objective_float` fixed by (system, horizon, objective): the cost
    vector, and per absolute term at each summed step its weight, its row over the inputs
    and its constant as ``Bx . x0 + Bw . w + b0``."""
    key = (system, H, obj)
    got = _OBJ_PARTS.get(key)
    if got is not None:
        return got
    aff = system.affine(H)
    n_u, n_w = system.n_u, system.n_w
    state = {s: i for i, s in enumerate(system.states)}
    inputs = {s: i for i, s in enumerate(system.inputs)}

    def form(lin, k):  # (row over u, row over x0, row over w, constant) at cost step k
        au, ax = np.zeros(H * n_u), np.zeros(system.n_x)
        aw, c0 = np.zeros(H * n_w), float(lin.const)
        for name, c in lin.terms:
            c = float(c)
            if name in state:
                i = state[name]
                au += c * aff.Gu[k + 1, i]
                ax += c * aff.Phi[k + 1, i]
                aw += c * aff.Gw[k + 1, i]
                c0 += c * aff.d[k + 1, i]
            else:
                au[k * n_u + inputs[name]] += c
        return au, ax, aw, c0

    cost = np.zeros(H * n_u)
    weights, rows = [], []
    for k in obj._ks(H):
        cost += form(obj.linear, k)[0]
        for wt, lin in obj.abs_terms:
            weights.append(float(wt))
            rows.append(form(lin, k))
    R = len(rows)
    Au = np.array([r[0] for r in rows]).reshape(R, H * n_u)
    Bx = np.array([r[1] for r in rows]).reshape(R, system.n_x)
    Bw = np.array([r[2] for r in rows]).reshape(R, H * n_w)
    b0 = np.array([r[3] for r in rows]).reshape(R)
    if len(_OBJ_PARTS) > 16:
        _OBJ_PARTS.clear()
    got = _OBJ_PARTS[key] = (cost, weights, Au, Bx, Bw, b0)
    return got


# --------------------------------------------------------------------------- optimal strategies


def robust_affine(problem, eps: Any = 0, *, slack: float = 1e-6):
    """The objective-best affine causal strategy ``u_t = v_t + K_t . w_<t`` of ``problem`` by
    one HiGHS LP over ``theta = (v, K)`` for the *whole* disturbance set (issue 18; the
    disturbance-feedback robust MPC of Goulart et al., Automatica 2006, in the paper's class
    ``A`` of Sec. 4): ``(v, K)`` as exact rationals (the LP's floats), or ``None`` when the
    window is outside the fragment below or the LP is infeasible, unbounded or failed.

    *Fragment.* ``problem.formula`` is ``[A ->] G`` with ``A`` and ``G`` conjunctions of
    linear predicates (``&``, ``G[a,b]``, negated predicates, ``true``), ``A`` reading no
    input, ``W`` a box (a finite set: its hull) and every ``U`` a box.

    *The LP.* With ``u = v + K w`` a predicate instance of ``G`` is ``g(theta) . w + f(theta)``
    with ``g``, ``f`` affine in ``theta``. Over the box ``W = c +- r`` cut by the assumption
    rows ``a_i . w + b_i >= 0`` (which do not depend on theta), LP duality makes "the row is
    ``>= m`` for every such ``w``" equivalent, when the cut box is nonempty, to: some ``y >=
    0`` has ``f + c . (g - sum_i y_i a_i) - r . |g - sum_i y_i a_i| - sum_i y_i b_i >= m``
    (the module docstring's bound, which strong duality makes tight), linear in ``(theta, y,
    s)`` with ``s >= |g - sum y_i a_i|``. ``u in U`` for every ``w`` in the box is ``v + K .
    c +- |K| . r`` within ``U`` (auxiliaries ``a >= |K|``). Each row that depends on theta or
    a free disturbance gets the margin ``eps`` (plus ``slack``, and ``u in U`` ``slack``
    relative to the bound, against the solver's feasibility tolerance); a row neither moves
    is checked (to ``-1e-9``) and dropped. The cost is ``problem.objective`` (0 without one)
    along its nominal run, ``u_nom = v + K w_nom``: linear in theta plus weighted ``|.|``
    terms (auxiliaries ``t``).

    *What it guarantees.* Let ``OPT_eps`` be the least nominal cost of a strategy of the
    class with worst-case robustness ``>= eps``. Such a strategy has every row of ``G``
    ``>= eps`` wherever ``A`` holds (``rho(A -> G) = max(-rho(A), rho(G)) >= eps`` and
    ``rho(A) >= 0`` force ``rho(G) >= eps``; ``rho`` of a conjunction is the least row), and
    its inputs in U: it is feasible for the LP, whose optimum is therefore ``<= OPT_eps``
    (for a conjunction ``G`` without an assumption, the LP's feasible set with ``slack = 0``
    *is* the set of those strategies, so the optimum is ``OPT_eps``). The strategy returned is
    HiGHS's float optimum: its cost is within the solver's tolerances (and the ``slack``
    tightening) of the LP's, and it is *a candidate only*: the caller certifies it exactly
    (:func:`certify_linear_affine`, or :func:`synth.exact.certify_affine`) before it is used.
    """
    from .stl import to_fraction

    lp = _AffineLP.of(problem, float(to_fraction(eps)), slack)
    return None if lp is None else lp.solve()


def _conj_instances(phi: Formula, t: int, out: list) -> bool:
    """The predicate instances ``(Pred, t)`` of a conjunction, appended to ``out``; False
    outside the fragment (a disjunction, an implication, ``F``, ``U``, ``false``)."""
    if isinstance(phi, Pred):
        out.append((phi, t))
        return True
    if isinstance(phi, Not) and isinstance(phi.arg, Pred):
        out.append((phi.arg.negated(), t))
        return True
    if isinstance(phi, BoolConst):
        return phi.value
    if isinstance(phi, And):
        return all(_conj_instances(f, t, out) for f in phi.args)
    if isinstance(phi, Always):
        return all(_conj_instances(phi.arg, t + s, out) for s in range(phi.a, phi.b + 1))
    return False


class _AffineLP:
    """The LP of :func:`robust_affine`, built in floats (numpy blocks, one sparse matrix)
    from the system's float unrolling: the LP only proposes, the certificate is exact.

    Columns: theta (a ``v`` per input row whose set is not a point, a gain per free
    disturbance before it), then the auxiliaries (``|K|`` per gain, ``s`` per row and free
    disturbance -- shared by the rows whose ``g_j`` is the same up to sign when no
    assumption row needs multipliers -- the multipliers ``y``, the objective's ``t``)."""

    #: (id(system), H) -> the last LPs built, at most one without assumption multipliers and
    #: one with: their matrices and solvers, reused
    _last: dict = {}

    @classmethod
    def of(cls, problem, eps: float, slack: float) -> _AffineLP | None:
        """The LP of ``problem``: one built for the same system and horizon when only the
        data differ (``x0``, the fixed inputs and disturbances: a receding-horizon window
        once its past has its full length), with its row bounds and multiplier coefficients
        updated and HiGHS warm-started from its last basis; else a new one."""
        key = (id(problem.system), problem.horizon)
        kept = cls._last.get(key, [])
        for old in kept:
            if old.same_structure(problem, eps, slack) and old.update(problem):
                return old
        lp = cls.build(problem, eps, slack)
        if len(cls._last) > 8:
            cls._last.clear()
        if lp is not None:
            cls._last[key] = [o for o in kept if o.multiplied != lp.multiplied][:1] + [lp]
        return lp

    def same_structure(self, problem, eps: float, slack: float) -> bool:
        """Is ``problem`` this LP's problem up to the data (the matrix is then the same)?"""
        return (problem.system is self.problem.system and eps == self.eps
                and slack == self.slack and problem.horizon == self.H
                and self.pattern == _AffineLP.pattern_of(problem)
                and problem.objective == self.problem.objective
                and problem.formula == self.problem.formula)

    @staticmethod
    def pattern_of(problem) -> tuple:
        """The sets as the matrix sees them: which are points, and the others' bounds."""
        return tuple(None if s.lo == s.hi else (type(s), s.lo, s.hi)
                     for side in ("u", "w") for s in problem.flat_sets(side))

    @classmethod
    def build(cls, problem, eps: float, slack: float) -> _AffineLP | None:
        sysm, H = problem.system, problem.horizon
        U = [problem.set_at(n, t) for t in range(H) for n in sysm.inputs]
        W = problem.flat_sets("w")
        if not all(isinstance(s, Box) for s in U) or \
                not all(isinstance(s, (Box, Choices)) for s in W):
            return None
        phi = problem.formula
        lhs, rhs = (phi.lhs, phi.rhs) if isinstance(phi, Implies) else (BoolConst(True), phi)
        a_inst: list = []
        g_inst: list = []
        if not _conj_instances(lhs, 0, a_inst) or not _conj_instances(rhs, 0, g_inst):
            return None
        lp = cls(problem, U, W, eps, slack)
        if not lp._setup(a_inst, g_inst):
            return None
        lp.pattern = cls.pattern_of(problem)
        return lp

    def __init__(self, problem, U, W, eps: float, slack: float):
        self.problem, self.U, self.W, self.eps, self.slack = problem, U, W, eps, slack
        sysm = problem.system
        self.H, self.n_u, self.n_w = problem.horizon, sysm.n_u, sysm.n_w
        self.aff = sysm.affine(self.H)
        self.x0 = np.array([float(v) for v in problem.x0])
        lo = np.array([float(s.lo) for s in W])
        hi = np.array([float(s.hi) for s in W])
        self.lo, self.hi, self.c, self.r = lo, hi, (lo + hi) / 2, (hi - lo) / 2
        self.free = np.array([j for j in range(len(W)) if W[j].lo != W[j].hi], dtype=int)
        self.fixed = np.array([j for j in range(len(W)) if W[j].lo == W[j].hi], dtype=int)
        self.kind = {n: ("x", i) for i, n in enumerate(sysm.states)}
        self.kind.update({n: ("u", i) for i, n in enumerate(sysm.inputs)})
        self.kind.update({n: ("w", i) for i, n in enumerate(sysm.disturbances)})
        self.n_cols = 0
        self.lb: list[np.ndarray] = []
        self.ub: list[np.ndarray] = []
        self.entries: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # COO blocks
        self.row_lo: list[np.ndarray] = []
        self.row_hi: list[np.ndarray] = []
        self.n_rows = 0
        self.h = None  # the HiGHS model, kept for a warm start
        self.new_lows = self.new_coeffs = None  # the data update() leaves for solve()
        self.y_coeffs = None  # (first main row, the multipliers' columns per main row)

    # ------------------------------------------------------------ building blocks

    def cols(self, n: int, lb: float = -np.inf) -> np.ndarray:
        idx = np.arange(self.n_cols, self.n_cols + n)
        self.n_cols += n
        self.lb.append(np.full(n, lb))
        self.ub.append(np.full(n, np.inf))
        return idx

    def rows(self, M: np.ndarray, col_idx: np.ndarray, lo, hi=np.inf) -> None:
        """Rows ``lo <= M z[col_idx] <= hi`` (``M`` dense, rows x len(col_idx))."""
        m = M.shape[0]
        if m == 0:
            return
        r, k = np.nonzero(M)
        self.entries.append((r + self.n_rows, col_idx[k], M[r, k]))
        self.row_lo.append(np.broadcast_to(np.asarray(lo, float), (m,)).copy())
        self.row_hi.append(np.broadcast_to(np.asarray(hi, float), (m,)).copy())
        self.n_rows += m

    def pred_rows(self, insts):
        """``(alpha, beta, gamma)`` of the instances (robustness ``alpha . u + beta . w +
        gamma``, floats), or ``None`` when one reads outside the run."""
        aff, H, n_u, n_w = self.aff, self.H, self.n_u, self.n_w
        R = len(insts)
        alpha = np.zeros((R, H * n_u))
        beta = np.zeros((R, H * n_w))
        gamma = np.zeros(R)
        gx = np.zeros((R, len(self.x0)))  # gamma's part gx . x0 (the data)
        for q, (p, t) in enumerate(insts):
            gamma[q] = -float(p.const)
            for name, k in p.terms:
                what, i = self.kind[name]
                c = float(k)
                if what == "x":
                    if not 0 <= t <= H:
                        return None
                    alpha[q] += c * aff.Gu[t, i]
                    beta[q] += c * aff.Gw[t, i]
                    gamma[q] += c * aff.d[t, i]
                    gx[q] += c * aff.Phi[t, i]
                elif not 0 <= t < H:
                    return None
                elif what == "u":
                    alpha[q, t * n_u + i] += c
                else:
                    beta[q, t * n_w + i] += c
            if p.sign < 0:
                alpha[q], beta[q], gamma[q], gx[q] = -alpha[q], -beta[q], -gamma[q], -gx[q]
        self.gx_last = gx
        return alpha, beta, gamma + gx @ self.x0

    # ------------------------------------------------------------ the LP

    def _setup(self, a_inst, g_inst) -> bool:
        n_u, n_w = self.n_u, self.n_w
        N = len(self.U)
        # theta: per input row a v column (or its fixed value) and gains on free w before t
        self.u0 = np.array([float(s.lo) if s.lo == s.hi else 0.0 for s in self.U])
        self.v_col = np.full(N, -1)
        self.K_col: list[dict[int, int]] = []
        gains: list[tuple[int, int, int]] = []  # (input row, w coordinate, column)
        for idx, s in enumerate(self.U):
            if s.lo == s.hi:
                self.K_col.append({})
                continue
            self.v_col[idx] = self.cols(1)[0]
            t = idx // n_u
            row = {}
            for j in self.free[self.free < t * n_w]:
                row[int(j)] = self.cols(1)[0]
                gains.append((idx, int(j), row[int(j)]))
            self.K_col.append(row)
        self.n_theta = self.n_cols
        nt = self.n_theta
        Vsel = np.zeros((N, nt))
        for idx in np.flatnonzero(self.v_col >= 0):
            Vsel[idx, self.v_col[idx]] = 1.0
        Ksel = {int(j): np.zeros((N, nt)) for j in self.free}
        for idx, j, col in gains:
            Ksel[j][idx, col] = 1.0
        self.Vsel, self.Ksel, self.gains = Vsel, Ksel, gains
        theta = np.arange(nt)
        assume = self.assumption(a_inst)
        if assume is None:
            return False
        self.u_rows(theta)
        got = self.pred_rows(g_inst)
        if got is None:
            return False
        if not self.g_rows(*got, assume, theta):
            return False
        self.objective(theta)
        return True

    def assumption(self, a_inst):
        """The assumption rows ``a . w_free + b >= 0`` given multipliers; ``None`` outside the
        fragment or when a row nothing moves fails (vacuous). When the box implies every row,
        none (``y_i = 0`` loses nothing). When it does not, every row that reads a free
        disturbance, the implied ones too: that LP's feasible set is the same (by strong
        duality its bound is the worst case over the same cut box, whichever implied rows it
        also carries), and its matrix stays the same while the window moves through steps
        whose cut rows differ (:meth:`update`)."""
        self.keep = np.zeros(0, bool)
        if not a_inst:
            return (np.zeros((0, len(self.free))), np.zeros(0))
        got = self.pred_rows(a_inst)
        if got is None or any(p.strict for p, _ in a_inst):
            return None
        alpha, beta, gamma = got
        if alpha.any():
            return None  # the assumption reads an input
        self.a_data = (beta, gamma - self.gx_last @ self.x0, self.gx_last)
        got = self.assumption_rows(beta, gamma)
        if got is None:
            return None
        a, b, cut = got
        self.keep = a.any(axis=1) if cut.any() else cut
        return a[self.keep], b[self.keep]

    def assumption_rows(self, beta, gamma):
        """The assumption rows' free parts ``a`` and constants ``b``, and which rows the box
        does not imply (``cut``); ``None`` when a row no free disturbance moves fails."""
        b = gamma + beta[:, self.fixed] @ self.c[self.fixed]
        a = beta[:, self.free]
        box_min = b + np.where(a > 0, a * self.lo[self.free], a * self.hi[self.free]).sum(axis=1)
        if np.any(~a.any(axis=1) & (b < -1e-9)):
            return None
        return a, b, box_min < 0

    def _multiplier_coeffs(self, a, b) -> np.ndarray:
        """``a_i . c + b_i`` of the kept assumption rows: minus each multiplier's coefficient
        in the main rows; it reads the executed past through ``b``."""
        return a @ self.c[self.free] + b

    @property
    def multiplied(self) -> bool:
        """Does this LP carry assumption multipliers?"""
        return bool(self.keep.any())

    def u_rows(self, theta) -> None:
        """``u in U`` for every ``w`` in the box: ``v + K . c +- |K| . r`` within U."""
        if self.gains:
            acol = self.cols(len(self.gains), 0.0)
            G = len(self.gains)
            kcols = np.array([col for _, _, col in self.gains])
            eye = np.eye(G)
            both = np.concatenate([acol, kcols])
            self.rows(np.hstack([eye, -eye]), both, 0.0)
            self.rows(np.hstack([eye, eye]), both, 0.0)
        idxs = np.flatnonzero(self.v_col >= 0)
        if not len(idxs):
            return
        nt = self.n_theta
        mid = np.zeros((len(idxs), nt))
        spread = np.zeros((len(idxs), len(self.gains)))
        for q, idx in enumerate(idxs):
            mid[q, self.v_col[idx]] = 1.0
        pos = {idx: q for q, idx in enumerate(idxs)}
        for g, (idx, j, col) in enumerate(self.gains):
            mid[pos[idx], col] += self.c[j]
            spread[pos[idx], g] = self.r[j]
        lo = np.array([float(self.U[i].lo) for i in idxs])
        hi = np.array([float(self.U[i].hi) for i in idxs])
        cols = np.arange(nt) if not self.gains else np.concatenate([np.arange(nt), acol])
        s = self.slack
        self.rows(np.hstack([mid, -spread]) if self.gains else mid, cols,
                  lo + s * (1 + np.abs(lo)))
        self.rows(np.hstack([mid, spread]) if self.gains else mid, cols, -np.inf,
                  hi - s * (1 + np.abs(hi)))

    def g_rows(self, alpha, beta, gamma, assume, theta) -> bool:
        """The rows of ``G`` (:func:`robust_affine`); False when a row nothing moves fails."""
        F = alpha @ self.Vsel
        const = gamma + alpha @ self.u0 + beta[:, self.fixed] @ self.c[self.fixed]
        free = [int(j) for j in self.free]
        Gj = {j: alpha @ self.Ksel[j] for j in free}
        bj = {j: beta[:, j] for j in free}
        moved = np.zeros(len(gamma), bool)
        for j in free:
            moved |= Gj[j].any(axis=1) | (bj[j] != 0)
        plain = ~moved & F.any(axis=1)
        self.g_data = (alpha, beta[:, self.fixed], gamma - self.gx_last @ self.x0,
                       self.gx_last, ~moved & ~plain)
        if np.any(~moved & ~plain & (const < -1e-9)):
            return False  # checked loosely here, exactly by the certificate
        m = self.eps + self.slack
        self.plain_rows = (self.n_rows, plain)
        self.rows(F[plain], theta, m - const[plain])
        R = np.flatnonzero(moved)
        self.main_rows = None
        if not len(R):
            return True
        A, b = assume
        n_a = len(b)
        main = F[R] + sum(self.c[j] * Gj[j][R] for j in free)
        cb = sum((self.c[j] * bj[j][R] for j in free), np.zeros(len(R)))
        rhs = m - const[R] - cb
        self.main_rows = (self.n_rows, R, cb)
        # s columns: one per (row, j) with g_j not 0, shared up to sign without multipliers
        s_of = np.full((len(R), len(free)), -1)
        blocks = []
        for q, j in enumerate(free):
            M = np.hstack([Gj[j][R], bj[j][R][:, None]])
            nz = M.any(axis=1)
            if n_a == 0:
                lead = M[np.arange(len(R)), np.argmax(M != 0, axis=1)]
                canon = M * np.where(lead < 0, -1.0, 1.0)[:, None]
                rows_c = canon[nz] + 0.0  # -0.0 to 0.0: the bytes are the key
                seen: dict[bytes, int] = {}
                inv = np.array([seen.setdefault(row.tobytes(), len(seen)) for row in rows_c],
                               dtype=int)
                first = np.unique(inv, return_index=True)[1]
                keys = rows_c[first] if len(rows_c) else rows_c
                scol = self.cols(len(keys), 0.0)
                s_of[np.flatnonzero(nz), q] = scol[inv]
                blocks.append((keys[:, :-1], keys[:, -1], scol, None, j))
            else:
                rows_nz = np.flatnonzero(nz)
                scol = self.cols(len(rows_nz), 0.0)
                s_of[rows_nz, q] = scol
                blocks.append((M[rows_nz, :-1], M[rows_nz, -1], scol, rows_nz, j))
        ycol = self.cols(len(R) * n_a, 0.0).reshape(len(R), n_a) if n_a else None
        # main rows: theta, the s columns (-r_j) and the multipliers (-(a_i . c + b_i))
        S = np.zeros((len(R), self.n_cols))
        S[:, :self.n_theta] = main
        for q, j in enumerate(free):
            has = s_of[:, q] >= 0
            np.add.at(S, (np.flatnonzero(has), s_of[has, q]), -self.r[j])
        if n_a:
            ay = self._multiplier_coeffs(A, b)
            for q in range(len(R)):
                S[q, ycol[q]] = -ay
        # the multipliers' coefficients hold the data (b): update() changes them in place
        self.y_coeffs = (self.n_rows, ycol) if n_a else None
        used = np.flatnonzero(S.any(axis=0))
        self.rows(S[:, used], used, rhs)
        # s >= +-(g_j - sum_i y_i a_ij)
        jpos = {j: q for q, j in enumerate(free)}
        for Gk, gb, scol, rows_nz, j in blocks:
            k = len(scol)
            eye = np.eye(k)
            if rows_nz is None:
                cols = np.concatenate([scol, np.arange(self.n_theta)])
                self.rows(np.hstack([eye, -Gk]), cols, gb)
                self.rows(np.hstack([eye, Gk]), cols, -gb)
                continue
            aj = A[:, jpos[j]]
            Y = np.zeros((k, len(R) * n_a))
            for q, rr in enumerate(rows_nz):
                Y[q, rr * n_a:(rr + 1) * n_a] = aj
            cols = np.concatenate([scol, np.arange(self.n_theta), ycol.reshape(-1)])
            self.rows(np.hstack([eye, -Gk, Y]), cols, gb)
            self.rows(np.hstack([eye, Gk, -Y]), cols, -gb)
        return True

    def objective(self, theta) -> None:
        """The nominal cost over theta: ``u_nom = u0 + (Vsel + sum_j w_nom_j Ksel_j) theta``."""
        obj = self.problem.objective
        self.cost = np.zeros(self.n_cols)
        if obj is None:
            return
        lin_cost, abs_rows = _objective_float(self.problem)  # the optimizer's floats
        w_nom = np.array([float(x) for row in obj.nominal_disturbances(self.problem)
                          for x in row])
        T = self.Vsel + sum((w_nom[j] * Ks for j, Ks in self.Ksel.items() if w_nom[j]),
                            np.zeros_like(self.Vsel))
        cost = np.zeros(self.n_cols)
        cost[:self.n_theta] = lin_cost @ T
        self.obj_rows = None
        if abs_rows:
            a = np.array([row[1] for row in abs_rows])
            e = a @ T
            e0 = a @ self.u0 + np.array([row[2] for row in abs_rows])
            tcol = self.cols(len(abs_rows), 0.0)
            eye = np.eye(len(abs_rows))
            cols = np.concatenate([tcol, theta])
            self.obj_rows = (self.n_rows, a)
            self.rows(np.hstack([eye, -e]), cols, e0)
            self.rows(np.hstack([eye, e]), cols, -e0)
            cost = np.concatenate([cost, [row[0] for row in abs_rows]])
        self.cost = cost

    def update(self, problem) -> bool:
        """Take the data of ``problem`` (same structure): the row bounds that depend on
        ``x0``, the fixed inputs and the fixed disturbances. False when the new data need
        another structure (an assumption row the box no longer implies) or a row nothing
        moves fails."""
        self.problem = problem
        self.x0 = np.array([float(v) for v in problem.x0])
        self.U = [problem.set_at(n, t) for t in range(self.H) for n in problem.system.inputs]
        self.W = problem.flat_sets("w")
        lo = np.array([float(s.lo) for s in self.W])
        hi = np.array([float(s.hi) for s in self.W])
        self.lo, self.hi, self.c = lo, hi, (lo + hi) / 2
        self.u0 = np.array([float(s.lo) if s.lo == s.hi else 0.0 for s in self.U])
        if hasattr(self, "a_data"):
            beta, g0, gx = self.a_data
            got = self.assumption_rows(beta, g0 + gx @ self.x0)
            if got is None:
                return False
            a, b, cut = got
            if np.any(cut & ~self.keep):
                return False  # a row this LP has no multiplier for: another matrix
            if self.y_coeffs is not None:
                self.new_coeffs = self._multiplier_coeffs(a[self.keep], b[self.keep])
        alpha, beta_f, g0, gx, fixed_rows = self.g_data
        const = g0 + gx @ self.x0 + alpha @ self.u0 + beta_f @ self.c[self.fixed]
        if np.any(fixed_rows & (const < -1e-9)):
            return False
        m = self.eps + self.slack
        idx, lows = [], []
        start, plain = self.plain_rows
        idx.append(np.arange(start, start + plain.sum()))
        lows.append(m - const[plain])
        if self.main_rows is not None:
            start, R, cb = self.main_rows
            idx.append(np.arange(start, start + len(R)))
            lows.append(m - const[R] - cb)
        if self.obj_rows is not None:
            start, a = self.obj_rows
            _, abs_rows = _objective_float(problem)
            e0 = a @ self.u0 + np.array([row[2] for row in abs_rows])
            k = len(e0)
            idx += [np.arange(start, start + k), np.arange(start + k, start + 2 * k)]
            lows += [e0, -e0]
        self.new_lows = (np.concatenate(idx).astype(np.int32), np.concatenate(lows))
        return True

    def solve(self):
        import highspy

        if self.h is not None and self.new_lows is not None:
            h = self.h  # warm: the same matrix up to the multipliers' data, the last basis
            idx, lows = self.new_lows
            h.changeRowsBounds(len(idx), idx, lows, np.full(len(idx), highspy.kHighsInf))
            if self.new_coeffs is not None:
                start, ycol = self.y_coeffs
                for q, cols in enumerate(ycol):
                    for col, val in zip(cols, self.new_coeffs, strict=True):
                        h.changeCoeff(start + q, int(col), -float(val))
            self.new_lows = self.new_coeffs = None
            h.run()
            return self.result(h)
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        n = self.n_cols
        h.addVars(n, np.concatenate(self.lb), np.concatenate(self.ub))
        r = np.concatenate([e[0] for e in self.entries])
        k = np.concatenate([e[1] for e in self.entries])
        x = np.concatenate([e[2] for e in self.entries])
        order = np.lexsort((k, r))
        r, k, x = r[order], k[order], x[order]
        starts = np.searchsorted(r, np.arange(self.n_rows)).astype(np.int32)
        h.addRows(self.n_rows, np.concatenate(self.row_lo), np.concatenate(self.row_hi),
                  len(x), starts, k.astype(np.int32), x.astype(float))
        cost = np.zeros(n)
        cost[:len(self.cost)] = self.cost
        h.changeColsCost(n, np.arange(n, dtype=np.int32), cost)
        h.run()
        self.h = h
        return self.result(h)

    def result(self, h):
        """``(v, K)`` exact from HiGHS's optimum, or ``None``."""
        import highspy

        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        z = h.getSolution().col_value
        H, n_u, n_w = self.H, self.n_u, self.n_w
        v: list[list[Fraction]] = []
        K: list[list[list[Fraction]]] = []
        for t in range(H):
            vt, Kt = [], []
            for i in range(n_u):
                idx = t * n_u + i
                vc = self.v_col[idx]
                vt.append(self.U[idx].lo if vc < 0 else Fraction(float(z[vc])))
                row = [Fraction(0)] * (t * n_w)
                for j, kc in self.K_col[idx].items():
                    row[j] = Fraction(float(z[kc]))
                Kt.append(row)
            v.append(vt)
            K.append(Kt)
        return v, K
