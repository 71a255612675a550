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

import math
from fractions import Fraction
from typing import Any

import numpy as np

from .stl import Always, And, BoolConst, Eventually, Formula, Implies, Not, Or, Pred, read_times
from .systems import Box, Choices
from .visitor import FormulaVisitor

__all__ = ["certify_linear", "certify_linear_affine", "robust_plan"]

_DUAL_BITS = 24  # LP multipliers are rounded to multiples of 2**-24 (any y >= 0 is valid)


def certify_linear(problem, controls: Any, assumption: Formula | None = None
                   ) -> tuple[bool, bool | None] | None:
    """An exact certificate of a plan, like :func:`synth.exact.certify`, without Z3:
    ``(True, satisfiable)`` when ``controls`` (H rows of n_u exact numbers, in U) provably
    win ``problem.formula`` at ``t = 0`` against every disturbance sequence in ``W`` and --
    with an ``assumption`` -- some sequence provably meets it (``satisfiable`` True; ``None``
    without an assumption). ``None`` when the formula is outside the linear fragment or no
    proof was found (ask :func:`synth.exact.certify`). Never ``False``."""
    win = _Window.of(problem)
    if win is None:
        return None
    u = [Fraction(v) for row in controls for v in row]
    if len(u) != win.lin.H * win.lin.n_u or not _inputs_in_sets(problem, u):
        return None
    return win.certify(win.plan(u), assumption)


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
        conv = np.vectorize(lambda x: (Fraction(x) * D).numerator, otypes=[object])
        self.Phi, self.Gu, self.Gw, self.d = (conv(a) if a.size else a.astype(object)
                                              for a in (aff.Phi, aff.Gu, aff.Gw, aff.d))
        self.kind = {n: ("x", i) for i, n in enumerate(system.states)}
        self.kind.update({n: ("u", i) for i, n in enumerate(system.inputs)})
        self.kind.update({n: ("w", i) for i, n in enumerate(system.disturbances)})
        self._inst: dict = {}

    def instance(self, p: Pred, t: int):
        """``(gx, gu, gw, c, strict)``: the instance's value times a positive integer scale is
        ``gx . x0 + gu . u + gw . w + c`` (integer vectors and an integer ``c``), or
        ``None`` when it reads outside the run."""
        key = (id(p), t)  # by identity: hashing a Pred's Fractions costs more than the lookup
        got = self._inst.get(key)
        if got is None or got[0] is not p:  # the Pred kept in the value keeps its id unique
            got = self._inst[key] = (p, self._build(p, t))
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

    @classmethod
    def of(cls, problem) -> _Window | None:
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

    def certify(self, c: _Controls, assumption) -> tuple[bool, bool | None] | None:
        phi = self.problem.formula
        lhs, rhs = (phi.lhs, phi.rhs) if isinstance(phi, Implies) else (BoolConst(True), phi)
        A, G = self.linearize(lhs, c), self.linearize(rhs, c)
        if A is None or G is None or A is False or G is False:
            return None  # outside the fragment, vacuous, or lost: the full check says which
        rows = [] if A is True else A
        if any(strict for *_, strict in rows):
            return None  # the LP's closed rows would relax a strict assumption row
        prover = _Prover(rows, self)
        for g, f, strict in ([] if G is True else G):
            if not prover.proves(g, f, strict):
                return None
        if assumption is None:
            return True, None
        return (True, True) if self.witness(assumption, c, prover) else None

    def linearize(self, phi: Formula, c: _Controls, t: int = 0):
        """``phi`` at ``t`` with the controls fixed: a decided truth value, a conjunction of
        rows ``(g, f, strict)`` (``g . w_V + f >= 0``, ``> 0`` when strict), or ``None``
        outside the fragment (two undecided disjuncts, ``U``, a read outside the run)."""
        return _Linearize(self, c).visit(phi, t)

    def witness(self, assumption: Formula, c: _Controls, prover: _Prover) -> bool:
        """Some ``w`` in the sets meets ``assumption``, shown by an exact witness: 0 per
        coordinate where the set holds it (a lead holding its speed), else the low end; then
        the LP's last feasible point."""
        got = self.linearize(assumption, c)
        if not isinstance(got, list):
            return got is True
        candidates = [[Fraction(0) if st.contains(0) else st.lo for st in self.sets]]
        pt = prover.point()
        if pt is not None and all(st.contains(x) for st, x in zip(self.sets, pt, strict=True)):
            candidates.append(pt)
        for w in candidates:  # g . (V w) + f >= 0  <=>  V g . (L w) + L f >= 0
            L = _lcm_den(w)
            wL = _ints(w, L)
            if all(_holds(self.V * int(np.dot(g, wL)) + L * f, s) for g, f, s in got):
                return True
        return False


class _Prover:
    """Proves rows ``g . w_V + f >= 0`` over the box and the assumption rows (module
    docstring): the box alone, the multipliers that proved the last row, then HiGHS's duals."""

    def __init__(self, rows, win: _Window):
        self.rows, self.win = rows, win
        self.last: list[tuple[int, int]] = []  # (row index, integer multiplier), scale 2**bits
        self.h = None
        self.bounds: dict[tuple, Fraction] = {}

    def proves(self, g, f, strict: bool) -> bool:
        lo, hi = self.win.lo_i, self.win.hi_i
        if _holds(_box_min(g, lo, hi) + f, strict):
            return True
        if not self.rows:
            return False
        if self.last and self._with(g, f, strict, self.last):
            return True
        ys = self._duals(g)
        if ys and self._with(g, f, strict, ys):
            self.last = ys
            return True
        return False

    def lower_bound(self, g) -> Fraction:
        """An exact lower bound of ``min g . w_V`` over the box and the assumption rows
        (whose ``f`` must not depend on the plan): the box's, or LP duality's when better.
        Cached per ``g`` (the instances of a window share few disturbance gains)."""
        key = tuple(g)
        if key not in self.bounds:
            self.bounds[key] = self._lower_bound(g)
        return self.bounds[key]

    def _lower_bound(self, g) -> Fraction:
        lo, hi = self.win.lo_i, self.win.hi_i
        best = Fraction(_box_min(g, lo, hi))
        if not self.rows:
            return best
        for ys in (self.last, self._duals(g)):
            if not ys:
                continue
            bound = self._dual_bound(g, ys)
            if bound > best:
                best, self.last = bound, ys
        return best

    def _with(self, g, f, strict, ys) -> bool:
        return _holds(self._dual_bound(g, ys) + f, strict)

    def _dual_bound(self, g, ys) -> Fraction:
        """The exact lower bound of ``g . w_V`` that the multipliers ``ys`` (integers over
        ``2**bits``) prove (module docstring): the box's minimum of ``g - sum y_i a_i``
        plus ``-sum y_i b_i``."""
        scale = 1 << _DUAL_BITS
        red, const = g * scale, 0
        for i, y in ys:
            a, b, _ = self.rows[i]
            red = red - y * a
            const -= y * b
        return Fraction(_box_min(red, self.win.lo_i, self.win.hi_i) + const, scale)

    def _duals(self, g) -> list[tuple[int, int]]:
        """Integer multipliers ``round(y_i 2**bits * |g| / |a_i|)`` from the float LP."""
        import highspy

        h = self._model()
        norm_g = max(abs(int(x)) for x in g) or 1
        cost = np.array([int(x) / norm_g for x in g], dtype=float)
        h.changeColsCost(len(cost), np.arange(len(cost), dtype=np.int32), cost)
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return []
        out = []
        for i, y in enumerate(h.getSolution().row_dual):
            if y > 1e-12:
                # the LP row i is a_i / norm_i: y_i (g / norm_g) ~ (y_i / norm_i) a_i
                yi = round(y * norm_g / self.norms[i] * (1 << _DUAL_BITS))
                if yi > 0:
                    out.append((i, yi))
        return out

    def _model(self):
        if self.h is not None:
            return self.h
        import highspy

        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        win = self.win
        V = win.V
        for lo, hi in zip(win.lo, win.hi, strict=True):
            h.addVar(float(lo), float(hi))
        self.norms = []
        for a, b, _ in self.rows:
            norm = max(abs(int(x)) for x in a) or 1
            self.norms.append(norm)
            idx = np.array([j for j, x in enumerate(a) if x], dtype=np.int32)
            # a . (V w) + b >= 0  <=>  (a / norm) . w >= -b / (norm V)   [w in real units]
            val = np.array([int(a[j]) / norm for j in idx], dtype=float)
            h.addRow(-b / (norm * V), highspy.kHighsInf, len(idx), idx, val)
        self.h = h
        return h

    def point(self) -> list[Fraction] | None:
        if self.h is None:
            return None
        return [Fraction(float(x)) for x in self.h.getSolution().col_value]


class _Linearize(FormulaVisitor):
    """The walker of :meth:`_Window.linearize`: each node at a step, with the controls fixed."""

    __slots__ = ("win", "c")

    def __init__(self, win: _Window, c: _Controls):
        self.win, self.c = win, c

    def visit_pred(self, phi: Pred, t: int):
        inst = self.win.lin.instance(phi, t)
        if inst is None:
            return None
        g, f = self.win.row(self.c, inst)
        return _holds(f, inst[4]) if not any(g) else [(g, f, inst[4])]

    def visit_bool_const(self, phi: BoolConst, t: int):
        return phi.value

    def visit_not(self, phi: Not, t: int):
        if isinstance(phi.arg, Pred):
            return self.visit(phi.arg.negated(), t)
        got = self.visit(phi.arg, t)
        return (not got) if isinstance(got, bool) else None

    def visit_and(self, phi: And, t: int):
        return _all(self.visit(f, t) for f in phi.args)

    def visit_or(self, phi: Or, t: int):
        return _any(self.visit(f, t) for f in phi.args)

    def visit_implies(self, phi: Implies, t: int):
        return _any(self.visit(f, t) for f in (Not(phi.lhs), phi.rhs))

    def visit_always(self, phi: Always, t: int):
        return _all(self.visit(phi.arg, t + s) for s in range(phi.a, phi.b + 1))

    def visit_eventually(self, phi: Eventually, t: int):
        return _any(self.visit(phi.arg, t + s) for s in range(phi.a, phi.b + 1))

    def visit_formula(self, phi: Formula, t: int):
        return None  # Until, and anything else: outside the fragment


def _box_min(g: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
    """``min over lo <= w <= hi`` of ``g . w``, exactly (integers)."""
    return int(np.sum(np.where(g > 0, g * lo, g * hi))) if len(g) else 0


def _holds(value, strict: bool) -> bool:
    return value > 0 if strict else value >= 0


def _all(parts):
    """A conjunction of linearized parts."""
    rows: list = []
    for got in parts:
        if got is None or got is False:
            return got
        if got is not True:
            rows.extend(got)
    return rows if rows else True


def _any(parts):
    """A disjunction of linearized parts: decided, or one undecided part, else ``None``."""
    undecided: list = []
    for got in parts:
        if got is True or got is None:
            return got
        if got is not False:
            undecided.append(got)
    if not undecided:
        return False
    return undecided[0] if len(undecided) == 1 else None


def _inputs_in_sets(problem, u: list[Fraction]) -> bool:
    n_u = problem.system.n_u
    for idx, val in enumerate(u):
        t, i = divmod(idx, n_u)
        if not problem.set_at(problem.system.inputs[i], t).contains(val):
            return False
    return True


# --------------------------------------------------------------------------- optimal plans


def robust_plan(problem, warm, *, rounds: int = 3) -> list[list[Fraction]] | None:
    """The objective-best open-loop plan of ``problem`` within the convex region that the
    warm start ``warm`` (H rows of n_u numbers, in U) selects: each disjunction of the window
    formula is replaced by its first disjunct that is provably true at the warm start (for an
    implication, its conclusion before the negated premise), every remaining instance that a
    disturbance moves by its *exact* worst case over ``W`` and the assumption (the bound of
    the module docstring, which for a plan does not depend on the plan: the disturbance's
    gain does not), so the region is a polytope in ``u`` containing the warm start, and
    ``problem.objective`` (or, without one, 0) is minimized over it by HiGHS's LP. The region
    is re-selected at the optimum up to ``rounds`` times (each round's plan is feasible for
    the next, so the cost never rises).

    Returns the plan as exact rationals (the floats HiGHS gave, clipped into U), or ``None``
    when the window is outside the fragment, the assumption reads an input, or the warm
    start is not provably winning. The answer is a candidate: the caller certifies it
    exactly (:func:`certify_linear`), so a float-rounding miss at a tight row is never
    executed. With no disjunction that the plan decides, the region is the whole set of
    plans that win by this bound, and the plan is the optimum over it (up to HiGHS's
    tolerance)."""
    win = _Window.of(problem)
    if win is None:
        return None
    u = [Fraction(v) for row in warm for v in row]
    if len(u) != win.lin.H * win.lin.n_u or not _inputs_in_sets(problem, u):
        return None
    best, objective = None, None
    for _ in range(max(1, rounds)):
        region = _Region.select(win, u)
        if region is not None and objective is None:  # once: the rounds share it
            objective = _objective_float(problem)
        got = None if region is None else region.minimize(problem, objective)
        if got is None:
            break
        stop, best, u = got == u, got, got
        if stop:
            break
    n_u = win.lin.n_u
    return None if best is None else [best[t * n_u:(t + 1) * n_u] for t in range(win.lin.H)]


class _Region:
    """A polytope of plans, ``G u >= h`` (exact rows over the flat inputs), that win the
    window by the exact worst-case bound: the rows of the disjuncts true at a warm start."""

    def __init__(self, rows):
        self.rows = rows  # (gu: int object array, rhs: Fraction, strict)

    @classmethod
    def select(cls, win: _Window, u0: list[Fraction]) -> _Region | None:
        win._scale([])  # units of x0 and the sets only: the bounds do not depend on u
        phi = win.problem.formula
        lhs, rhs = (phi.lhs, phi.rhs) if isinstance(phi, Implies) else (BoolConst(True), phi)
        zero = _Controls(_ints([Fraction(0)] * len(u0), win.V), None, 1)
        A = win.linearize(lhs, zero)  # assumption rows must not read the plan
        if A is None or A is False:
            return None
        assume = [] if A is True else A
        if any(s for *_, s in assume):
            return None
        if win.prover is None:  # one per window: its bounds do not depend on the plan
            win.prover = _Prover(assume, win)
        walker = _Select(win, u0, win.prover, assume)
        if not _assumption_free_of_u(win, lhs):
            return None
        rows = walker.visit(rhs, 0)
        return None if rows is None else cls(rows)

    def minimize(self, problem, objective=None) -> list[Fraction] | None:
        """The flat plan (time-major) minimizing the objective over the region (HiGHS);
        ``objective`` is :func:`_objective_float` of ``problem`` (computed when not given)."""
        import highspy

        H, n_u = problem.horizon, problem.system.n_u
        sets = [problem.set_at(problem.system.inputs[i], t) for t in range(H) for i in range(n_u)]
        if not all(isinstance(s, Box) for s in sets):
            return None
        h = highspy.Highs()
        h.setOptionValue("output_flag", False)
        inf = highspy.kHighsInf
        n = len(sets)
        for s in sets:
            h.addVar(float(s.lo), float(s.hi))
        cost, abs_rows = objective if objective is not None else _objective_float(problem)
        for gu, rhs, strict in self.rows:
            idx = np.array([j for j in range(n) if gu[j]], dtype=np.int32)
            norm = max(abs(int(gu[j])) for j in idx)
            val = np.array([int(gu[j]) / norm for j in idx])
            margin = 1e-9 * (1 + abs(float(rhs) / norm))  # a float miss fails the exact check
            h.addRow(float(rhs) / norm + margin * (2 if strict else 1), inf, len(idx), idx, val)
        for w, a, b in abs_rows:  # t >= |a . u + b|:  t - a.u >= b,  t + a.u >= -b
            h.addVar(0.0, inf)
            t = h.getNumCol() - 1
            cost = np.append(cost, w)
            nz = np.flatnonzero(a)
            idx = np.append(nz, t).astype(np.int32)
            h.addRow(b, inf, len(idx), idx, np.append(-a[nz], 1.0))
            h.addRow(-b, inf, len(idx), idx, np.append(a[nz], 1.0))
        h.changeColsCost(len(cost), np.arange(len(cost), dtype=np.int32), cost)
        h.run()
        if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
            return None
        x = h.getSolution().col_value[:n]
        plan = [Fraction(float(min(max(v, float(s.lo)), float(s.hi)))) for v, s in
                zip(x, sets, strict=True)]
        # fixed steps (degenerate boxes) keep their exact values
        return [s.lo if s.lo == s.hi else v for v, s in zip(plan, sets, strict=True)]


def _objective_float(problem) -> tuple[np.ndarray, list[tuple[float, np.ndarray, float]]]:
    """``problem.objective`` over the flat inputs in floats: ``cost . u + sum w |a . u + b|``
    (+ a constant), the floats of :meth:`synth.objective.Objective.lp_form` (the one exact
    form). Only the optimizer reads it: the plan it picks is certified exactly, and its exact
    cost is :meth:`synth.objective.Objective.evaluate`'s."""
    obj = problem.objective
    if obj is None:
        return np.zeros(problem.horizon * problem.system.n_u), []
    lp = obj.lp_form(problem)

    def floats(xs) -> np.ndarray:
        return np.array([float(x) if x else 0.0 for x in xs], dtype=float)

    return floats(lp.cost), [(float(w), floats(a), float(b)) for w, a, b in lp.rows]


def _assumption_free_of_u(win: _Window, lhs: Formula) -> bool:
    """The assumption's instances read no input (their bound must not depend on the plan)."""
    for p, ts in read_times(lhs).items():
        for t in ts:
            inst = win.lin.instance(p, t)
            if inst is None or any(inst[1]):
                return False
    return True


class _Select(FormulaVisitor):
    """The rows of :class:`_Region` for one formula at a step, or ``None`` when it is not
    provably true at the warm start."""

    __slots__ = ("win", "u0", "Vu", "prover", "assume")

    def __init__(self, win: _Window, u0, prover: _Prover, assume):
        self.win, self.prover, self.assume = win, prover, assume
        self.Vu = _lcm_den(u0)
        self.u0 = _ints(u0, self.Vu)  # the warm start in integer units: u0 = u0_i / Vu

    def visit_pred(self, phi: Pred, t: int):
        inst = self.win.lin.instance(phi, t)
        if inst is None:
            return None
        gx, gu, gw, c, strict = inst
        V = self.win.V
        fixed = Fraction(int(np.dot(gx, self.win.x0_i)) if len(gx) else 0, V) + c
        m = Fraction(self.prover.lower_bound(gw), V) if any(gw) else Fraction(0)
        # gu . u + fixed + m >= 0 (> 0) wins the instance against every w
        rhs = -(fixed + m)
        at_u0 = Fraction(int(np.dot(gu, self.u0)), self.Vu) if len(gu) else Fraction(0)
        if not _holds(at_u0 - rhs, strict):
            return None
        return [(gu, rhs, strict)] if any(gu) else []

    def visit_bool_const(self, phi: BoolConst, t: int):
        return [] if phi.value else None

    def visit_not(self, phi: Not, t: int):
        return self.visit(phi.arg.negated(), t) if isinstance(phi.arg, Pred) else None

    def visit_and(self, phi: And, t: int):
        return self._all(self.visit(f, t) for f in phi.args)

    def visit_always(self, phi: Always, t: int):
        return self._all(self.visit(phi.arg, t + s) for s in range(phi.a, phi.b + 1))

    def visit_or(self, phi: Or, t: int):
        return self._first(self.visit(f, t) for f in phi.args)

    def visit_implies(self, phi: Implies, t: int):
        return self._first(self.visit(f, t) for f in (phi.rhs, Not(phi.lhs)))

    def visit_eventually(self, phi: Eventually, t: int):
        return self._first(self.visit(phi.arg, t + s) for s in range(phi.a, phi.b + 1))

    def visit_formula(self, phi: Formula, t: int):
        return None

    @staticmethod
    def _all(parts):
        rows: list = []
        for got in parts:
            if got is None:
                return None
            rows.extend(got)
        return rows

    @staticmethod
    def _first(parts):
        for got in parts:
            if got is not None:
                return got
        return None
