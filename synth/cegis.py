"""The synthesizers of the paper's Sec. 3 ("Tunably Complete CEGIS") and their baselines.

* ``eps-cegis`` -- Alg. 2 (ModifiedCEGIS) with WithoutRefuted (Alg. 3): each counterexample
  ``w*`` removes infinity-norm boxes of radius ``(eps + |rho(u, w*)|) / L_u`` around inputs it
  refutes (the radius of the proof of Lemma 2; DESIGN.md). Sound, eps-complete, terminating.
* ``naive`` -- Alg. 1: removes exactly the refuted candidate (finite sets only).
* ``memoryless`` -- the bounded-round scheme of Raman et al. that the paper compares with: it
  keeps only the latest counterexamples and discards nothing, so it may oscillate; it answers
  "unknown" when its round limit is hit.
* ``z3-direct`` -- the whole ``exists u forall w`` question handed to Z3 (``ForAll``).

``game="env-dominant"`` asks for the adversary's dominant strategy (``exists w forall u:
not phi``) with the same machinery, the players swapped (end of Sec. 3).

Guarantees (checked in ``tests/test_cegis.py``):

* **Soundness** (Thm. "Soundness"): verdict "dominant" means ``phi`` holds for every ``w`` in
  ``W``; the returned controls (exact rationals, ``controls_exact``) pass an independent exact
  Z3 check first. Their float rounding ``controls`` is certified separately
  (``float_certified``): at a worst-case robustness of 0 the floats may lose.
* **eps-completeness** (Thm. "eps-Completeness", Lemma 2): eps-cegis answers "none" only when no
  controller has worst-case robustness ``>= eps``: every removed box lies where
  ``rho(., w*) < eps`` for a counterexample ``w*`` found. Box radii come from the exact
  robustness (Fractions), so this holds at any scale of the numbers.
* **Termination** (Lemma 1, Thm. 1): every candidate gets a box of radius at least
  ``R_min = eps / L_u`` and later candidates lie outside all boxes, so candidates are pairwise
  ``R_min`` apart in the bounded ``U^H``: at most ``N_U`` of them, the packing number, and
  ``SynthResult.oracle_call_bound`` states the resulting bound on oracle calls (the paper's
  complexity theorem, with ``L_u`` on the input side as DESIGN.md notes), plus a few calls
  per hint (a hint may lie inside removed boxes, outside the packing argument; see
  :func:`_eps_cegis`).
* A solver timeout or an exhausted time budget gives "unknown" with the partial statistics.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np
import z3

from . import validate
from .errors import InputError, InternalError, SolverTimeout, SynthError
from .problem import Problem
from .smt import Threshold, VarStore, at_least, holds, q, robustness_term, value_of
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
    to_fraction,
)
from .systems import Choices

METHODS = ("eps-cegis", "naive", "memoryless", "z3-direct")
GAMES = ("dominant", "env-dominant")


@dataclass
class SynthResult:
    """The outcome of one :func:`solve` call, with its evidence and statistics.

    ``controls_exact`` holds the winning player's sequence (H rows of n exact rationals; n =
    n_u, or n_w for ``game="env-dominant"``) when ``verdict`` is "dominant": these are the
    numbers the exact Z3 check verified. ``controls`` is the same sequence as an (H, n) float
    array, each value rounded to the nearest float; where the worst-case robustness is 0 the
    rounded numbers may lose (a game whose only winning input is 5/6 has the float
    0.8333333333333334). ``float_certified`` says whether the float array *itself* passes the
    exact check: True when every exact value is a binary float already, otherwise the result
    of one more exact check of the floats' binary values; ``None`` when there are no controls
    or that check ran out of time. ``robustness`` is the worst-case robustness of the exact
    controls over the opponent's set. ``eps`` is the margin a "none" is complete for (``None``
    when the method decides the exact Boolean question).

    ``boxes`` lists eps-cegis's removed boxes as (float center, float radius);
    ``boxes_exact`` the same boxes exactly, as ``(center, radius, w)`` with ``w`` the
    counterexample whose robustness is ``< eps`` on the whole open box (Lemma 2).
    ``oracle_calls`` counts every solver query of the search (candidate queries, adversary
    queries including the optimization step of ``adversary="opt"``, Alg. 3 queries, box
    growth probes); the final exact re-verification and the worst-case robustness are not
    search queries and are not counted. ``oracle_call_bound`` bounds ``oracle_calls`` (see
    :func:`_eps_cegis` for its argument).
    """

    verdict: str
    method: str
    game: str
    controls: np.ndarray | None = None
    controls_exact: tuple[tuple[Fraction, ...], ...] | None = None
    robustness: float | None = None
    float_certified: bool | None = None
    counterexamples: list[np.ndarray] = field(default_factory=list)
    boxes: list[tuple[np.ndarray, float]] = field(default_factory=list)
    boxes_exact: list[tuple[tuple[Fraction, ...], Fraction, tuple[Fraction, ...]]] = \
        field(default_factory=list)
    iterations: int = 0
    oracle_calls: int = 0
    seconds: float = 0.0
    oracle_call_bound: int | None = None
    eps: float | None = None
    lipschitz: float | None = None
    reason: str = ""
    tree: Any = None

    def to_json(self) -> dict:
        """A JSON-ready dict (the keys ``rhsim solve --json`` prints); every value is valid
        JSON (no ``Infinity`` or ``NaN``).

        * ``"controls"``: the float array (or ``null``); ``"controls_exact"``: the verified
          exact values as strings ``"p/q"`` (``"3"`` for an integer), rows like
          ``"controls"``, parseable with ``fractions.Fraction``; ``"float_certified"``: see
          the class docstring.
        * ``"robustness"``: a finite float or ``null``. An infinite worst-case robustness
          (a constant-true objective) is ``null`` with ``"robustness_unbounded": "inf"``
          (``"-inf"`` for a constant-false one); ``"robustness_unbounded"`` is ``null``
          otherwise.
        * ``"oracle_call_bound"``: an integer, a float above 10**15 (an integer when even
          that overflows), or ``null``.
        """
        bound = self.oracle_call_bound
        if bound is not None and bound > 10**15:
            try:
                bound = float(bound)
            except OverflowError:
                pass  # JSON integers have no size limit
        rob, unbounded = self.robustness, None
        if rob is not None and not math.isfinite(rob):
            rob, unbounded = None, ("inf" if rob > 0 else "-inf")
        exact = None if self.controls_exact is None else \
            [[str(c) for c in row] for row in self.controls_exact]
        out = {
            "verdict": self.verdict,
            "method": self.method,
            "game": self.game,
            "controls": None if self.controls is None else self.controls.tolist(),
            "controls_exact": exact,
            "float_certified": self.float_certified,
            "robustness": rob,
            "robustness_unbounded": unbounded,
            "iterations": self.iterations,
            "oracle_calls": self.oracle_calls,
            "seconds": round(self.seconds, 6),
            "oracle_call_bound": bound,
            "eps": self.eps,
            "lipschitz": self.lipschitz,
            "counterexamples": [c.tolist() for c in self.counterexamples],
            "boxes": len(self.boxes),
            "reason": self.reason,
        }
        if self.tree is not None:
            out["tree"] = self.tree.to_json()
        return out


# =========================================================================== the arena


def structure_key(problem: Problem, controller: str = "u") -> tuple:
    """What a :class:`Session` may be reused for: everything but x0 and the values of the
    coordinates the problem fixes with degenerate ``step_bounds``."""
    fixed = frozenset(k for k, v in problem.step_bounds.items()
                      if not isinstance(v, Choices) and v.lo == v.hi)
    others = tuple(sorted((k, v) for k, v in problem.step_bounds.items() if k not in fixed))
    return (controller, problem.system, problem.formula, problem.horizon,
            tuple(sorted(problem.bounds.items())), fixed, others)


class Session:
    """Z3 encodings shared by a family of problems that differ only in ``x0`` and in the values
    of fixed coordinates -- the receding-horizon windows of one run. ``x0`` and the fixed
    values become Z3 variables, bound per problem by equalities (:meth:`binding`), so the
    refutation formula ``not phi`` is encoded once per run instead of once per step.
    """

    def __init__(self, problem: Problem, controller: str = "u"):
        self.key = structure_key(problem, controller)
        self.controller = controller
        sysm, H = problem.system, problem.horizon
        self.fixed = self.key[5]
        self.x0 = [z3.Real(f"x0!{n}") for n in sysm.states]
        store = VarStore()
        u_vars = [[store(n, t) for n in sysm.inputs] for t in range(H)]
        w_vars = [[store(n, t) for n in sysm.disturbances] for t in range(H)]
        self._vars = {(n, t): store(n, t) for t in range(H)
                      for n in (*sysm.inputs, *sysm.disturbances)}
        phi = problem.formula if controller == "u" else Not(problem.formula)
        trace = sysm.symbolic_trace(self.x0, u_vars, w_vars)
        general = []
        for (n, t), v in self._vars.items():
            st = problem.bounds[n] if (n, t) in self.fixed else problem.set_at(n, t)
            general.extend(Arena.domain([v], [st]))
        self.base = [*general, z3.Not(holds(phi, trace))]
        # Two persistent solvers over the same encoding, used with push/pop: one answers the
        # counterexample queries, the other re-verifies winners, so a verification never
        # shares solver state with the search it checks. QF_LRA solvers: measured 3-10 ms a
        # query on a 20-step car window against ~25 ms for a fresh default solver.
        self.adversary = z3.SolverFor("QF_LRA")
        self.adversary.add(*self.base)
        self.verifier = z3.SolverFor("QF_LRA")
        self.verifier.add(*self.base)

    def compatible(self, problem: Problem, controller: str = "u") -> bool:
        return structure_key(problem, controller) == self.key

    def binding(self, problem: Problem) -> list:
        """Equalities fixing x0 and the fixed coordinates to ``problem``'s values."""
        out = [v == q(c) for v, c in zip(self.x0, problem.x0, strict=True)]
        out += [self._vars[k] == q(problem.step_bounds[k].lo) for k in sorted(self.fixed)]
        return out


class Arena:
    """The game of a :class:`Problem` seen from one player ("u" = the system, "w" = the
    environment), encoded once for the oracles.

    The *controller* side proposes a whole sequence (flattened time-major); the *adversary*
    side answers. For ``controller="w"`` the objective is ``not phi``.
    """

    def __init__(self, problem: Problem, controller: str = "u", session: Session | None = None):
        if controller not in ("u", "w"):
            raise SynthError(f"controller must be 'u' or 'w', got {controller!r}")
        if session is not None and not session.compatible(problem, controller):
            raise SynthError("session was built for a problem of another structure")
        self.session = session
        self.problem = problem
        self.controller = controller
        sysm, H = problem.system, problem.horizon
        self.store = VarStore()
        self.u_vars = [[self.store(n, t) for n in sysm.inputs] for t in range(H)]
        self.w_vars = [[self.store(n, t) for n in sysm.disturbances] for t in range(H)]
        self.phi: Formula = problem.formula if controller == "u" else Not(problem.formula)
        lip = problem.lipschitz
        self.L = float(lip.L_u if controller == "u" else lip.L_w)
        self.L_exact: Fraction = lip.L_u_exact if controller == "u" else lip.L_w_exact
        self.ctrl_sets = problem.flat_sets(controller)
        self.adv_sets = problem.flat_sets("w" if controller == "u" else "u")
        self.ctrl_flat = _flat(self.u_vars if controller == "u" else self.w_vars)
        self.adv_flat = _flat(self.w_vars if controller == "u" else self.u_vars)
        self.n_ctrl = len(sysm.inputs) if controller == "u" else len(sysm.disturbances)
        # Encodings made here (candidate guards, box growth, optimizers) use this problem's
        # numbers, so Z3 folds x0 and the fixed past away; only the session's shared
        # encodings carry x0 as variables, bound per query by ``bind``. (Measured: the
        # candidate search over session variables was 2-30x slower on car following.)
        self._x0 = list(problem.x0)
        self.bind = [] if session is None else session.binding(problem)

    # ---------------------------------------------------------------- traces

    def _split(self, ctrl, adv):
        """(u_seq, w_seq) as H lists from flat controller/adversary sequences."""
        H, sysm = self.problem.horizon, self.problem.system
        nu, nw = len(sysm.inputs), len(sysm.disturbances)
        u, w = (ctrl, adv) if self.controller == "u" else (adv, ctrl)
        return ([list(u[t * nu:(t + 1) * nu]) for t in range(H)],
                [list(w[t * nw:(t + 1) * nw]) for t in range(H)])

    def sym_trace(self, ctrl, adv):
        u, w = self._split(ctrl, adv)
        return self.problem.system.symbolic_trace(self._x0, u, w)

    def rho(self, ctrl, adv) -> float:
        """Numeric robustness of the controller's objective (phi, or not phi), in floats: for
        screening only (nothing sound rests on it; boxes use :meth:`rho_exact`)."""
        u, w = self._split(np.asarray(ctrl, float), np.asarray(adv, float))
        r = self.problem.rho(np.array(u, float), np.array(w, float))
        return r if self.controller == "u" else -r

    def rho_exact(self, ctrl: Sequence[Fraction], adv: Sequence[Fraction]) -> Fraction | float:
        """The exact robustness of the controller's objective (phi, or not phi) for exact
        sequences: the run unrolled in Fractions and the quantitative semantics evaluated in
        Fractions (``+-inf`` floats only for constant-truth subformulas). Box radii rest on
        this value (Lemma 2 needs the true ``rho``; float robustness has an error that grows
        with the magnitudes along the run, so no fixed relative margin covers it)."""
        u, w = self._split(list(ctrl), list(adv))
        tr = _exact_trace(self.problem.system, self._x0, u, w)
        r = _rho_exact(self.phi, tr, 0, {})
        return r

    # ---------------------------------------------------------------- constraints

    @staticmethod
    def domain(vars_, sets) -> list:
        out = []
        for v, s in zip(vars_, sets, strict=True):
            if isinstance(s, Choices):
                out.append(z3.Or([v == q(c) for c in s.values]) if len(s.values) > 1
                           else v == q(s.values[0]))
            elif s.lo == s.hi:
                out.append(v == q(s.lo))
            else:
                out.extend([v >= q(s.lo), v <= q(s.hi)])
        return out

    def outside_box(self, center: Sequence[Fraction], radius: Fraction | None):
        """Not in the open inf-norm box of ``radius`` around ``center`` (``None``: the single
        point, as Alg. 1 removes)."""
        lits = []
        for v, c, s in zip(self.ctrl_flat, center, self.ctrl_sets, strict=True):
            if s.lo == s.hi:
                continue  # a fixed coordinate never differs
            if radius is None:
                lits.append(v != q(c))
            else:
                lits.extend([v <= q(c - radius), v >= q(c + radius)])
        return z3.Or(lits) if lits else z3.BoolVal(False)

    def whole_radius(self) -> Fraction:
        """A radius whose open box around any point of the controller's set covers the whole
        set: one more than the widest coordinate's span."""
        return max((s.hi - s.lo for s in self.ctrl_sets), default=Fraction(0)) + 1

    def radius(self, rho_value: Fraction | float, eps: Fraction) -> Fraction:
        """Box radius ``(eps - rho) / L_u`` for an exact ``rho < eps`` (``(eps + |rho|) / L_u``
        when ``rho <= 0``: the radius of the proof of Lemma 2), rounded down to a multiple of
        2**-40; 0 when ``rho >= eps``.

        Sound (Lemma 2): every ``u'`` in the open box has ``|rho(u') - rho| <= L_u |u' - u| <
        eps - rho``, so ``rho(u') < eps``. Since ``rho`` is exact (:meth:`rho_exact`) and
        ``L_u`` is the exact Lipschitz constant, no margin is needed; rounding down only
        shrinks the box. With ``L_u = 0`` (the objective ignores the controller) or ``rho =
        -inf`` every input is refuted alike: the box covers the whole set
        (:meth:`whole_radius`).
        """
        if isinstance(rho_value, float):
            if rho_value == math.inf:
                return Fraction(0)
            if rho_value == -math.inf:
                return self.whole_radius()
            rho_value = Fraction(rho_value)  # a float argument is taken at its exact value
        if rho_value >= eps:
            return Fraction(0)
        if self.L_exact == 0:
            return self.whole_radius()
        return _round_down((eps - rho_value) / self.L_exact)

    def packing_number(self, eps: Fraction) -> int:
        """How many points pairwise ``R_min`` apart (infinity norm) fit in the controller's
        set, ``R_min = radius(0, eps)`` the smallest radius :meth:`radius` gives a refuted
        input (``rho <= 0``), so the count holds for the boxes actually removed: per
        coordinate of width ``d`` at most ``floor(d / R_min) + 1`` (half-open cells of length
        ``R_min`` hold one point each), at most the number of choices for a finite set; the
        product over the H*n coordinates is ``N_U`` (Thm. 1's packing argument)."""
        if self.L_exact == 0:
            return 1
        r = self.radius(Fraction(0), eps)
        if r <= 0:  # eps / L_u below the 2**-40 grid: no finite count from this radius
            raise InputError(f"eps {float(eps):g} is too small for this problem: the smallest "
                             f"box radius eps / L (L = {self.L:.3g}) is below the box "
                             f"resolution 2**-40; use eps >= {self.L * 2.0**-38:.3g}")
        n = 1
        for s in self.ctrl_sets:
            k = math.floor((s.hi - s.lo) / r) + 1
            if isinstance(s, Choices):
                k = min(k, len(s.values))
            n *= k
        return n


def _round_down(x: float | Fraction) -> Fraction:
    f = Fraction(x)
    return Fraction(math.floor(f * 2**40), 2**40)


def _exact_trace(sysm, x0: Sequence[Fraction], u: Sequence[Sequence[Fraction]],
                 w: Sequence[Sequence[Fraction]]) -> dict[str, list[Fraction]]:
    """The run ``x_{t+1} = A x_t + B u_t + C w_t + c`` in exact rationals: states at steps
    0..H, inputs and disturbances at 0..H-1.

    Computed in integers (measured ~4x faster than Fraction arithmetic on a 20-step car
    window): with ``DA`` the common denominator of A, B, C, c and ``D`` that of x0, u, w,
    ``X_t = D * DA**t * x_t`` is an integer vector and ``X_{t+1} = (DA A) X_t + DA**t
    ((DA B)(D u_t) + (DA C)(D w_t) + D (DA c))``."""
    A, B, C, c = sysm.A_exact, sysm.B_exact, sysm.C_exact, sysm.c_exact
    DA = math.lcm(1, *(v.denominator for M in (A, B, C) for r in M for v in r),
                  *(v.denominator for v in c))
    vals = [Fraction(v) for v in x0] + [Fraction(v) for r in (*u, *w) for v in r]
    D = math.lcm(1, *(v.denominator for v in vals))

    def ints(M):
        return [[int(v * DA) for v in r] for r in M]

    Ai, Bi, Ci = ints(A), ints(B), ints(C)
    ci = [int(v * DA) * D for v in c]
    U = [[int(v * D) for v in r] for r in u]
    W = [[int(v * D) for v in r] for r in w]
    X = [int(Fraction(v) * D) for v in x0]
    n = len(X)
    rows, scale, scales, pw = [X], D, [D], 1
    for ut, wt in zip(U, W, strict=True):
        drive = [sum((b * v for b, v in zip(Bi[r], ut, strict=True) if b), 0)
                 + sum((g * v for g, v in zip(Ci[r], wt, strict=True) if g), 0) + ci[r]
                 for r in range(n)]
        X = [sum((a * v for a, v in zip(Ai[r], X, strict=True) if a), 0) + pw * drive[r]
             for r in range(n)]
        pw *= DA
        scale *= DA
        rows.append(X)
        scales.append(scale)
    out = {nm: [Fraction(row[i], sc) for row, sc in zip(rows, scales, strict=True)]
           for i, nm in enumerate(sysm.states)}
    for names, seq in ((sysm.inputs, u), (sysm.disturbances, w)):
        for i, nm in enumerate(names):
            out[nm] = [Fraction(row[i]) for row in seq]
    return out


def _rho_exact(phi: Formula, tr: dict, t: int, memo: dict):
    """``rho(phi, t)`` by the definitions (Eq. robust_STL plus Until, as
    :mod:`synth.reference`) over an exact trace, in Fractions; memoized per (node, step)."""
    key = (id(phi), t)
    if key in memo:
        return memo[key][1]
    if isinstance(phi, BoolConst):
        r = math.inf if phi.value else -math.inf
    elif isinstance(phi, Pred):
        d = sum((c * tr[n][t] for n, c in phi.terms), Fraction(0)) - phi.const
        r = d if phi.sign > 0 else -d
    elif isinstance(phi, Not):
        r = -_rho_exact(phi.arg, tr, t, memo)
    elif isinstance(phi, And):
        r = min(_rho_exact(a, tr, t, memo) for a in phi.args)
    elif isinstance(phi, Or):
        r = max(_rho_exact(a, tr, t, memo) for a in phi.args)
    elif isinstance(phi, Implies):
        r = max(-_rho_exact(phi.lhs, tr, t, memo), _rho_exact(phi.rhs, tr, t, memo))
    elif isinstance(phi, Always):
        r = min(_rho_exact(phi.arg, tr, k, memo) for k in range(t + phi.a, t + phi.b + 1))
    elif isinstance(phi, Eventually):
        r = max(_rho_exact(phi.arg, tr, k, memo) for k in range(t + phi.a, t + phi.b + 1))
    elif isinstance(phi, Until):
        r, before = -math.inf, math.inf
        for k in range(t, t + phi.b + 1):
            if k >= t + phi.a:
                r = max(r, min(_rho_exact(phi.rhs, tr, k, memo), before))
            before = min(before, _rho_exact(phi.lhs, tr, k, memo))
    else:
        raise InternalError(f"unknown formula node {type(phi).__name__}")
    memo[key] = (phi, r)  # keep phi alive so that its id is not reused
    return r


def _flat(seq):
    return [v for row in seq for v in row]


class Budget:
    """The resources of one solve: wall-clock seconds and, deterministically, oracle calls.

    A wall-clock limit makes results depend on the machine's load; ``max_calls`` does not, so a
    receding-horizon loop that must be reproducible bounds its steps by calls and keeps the
    seconds only as a guard against stalls.
    """

    def __init__(self, seconds: float | None, max_calls: int | None = None):
        self.t0 = time.perf_counter()
        self.deadline = None if seconds is None else self.t0 + seconds
        self.max_calls = max_calls

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def ms_left(self) -> int | None:
        if self.deadline is None:
            return None
        return max(1, int((self.deadline - time.perf_counter()) * 1000))

    def expired(self) -> bool:
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def charge(self, res: SynthResult) -> None:
        """Raise the timeout when the next oracle call would exceed a limit."""
        if self.max_calls is not None and res.oracle_calls >= self.max_calls:
            raise _Timeout(f"oracle-call limit {self.max_calls} reached")
        if self.expired():
            raise _Timeout("time budget exhausted")


class _Timeout(Exception):
    pass


def _check(solver, budget: Budget, *assumptions):
    ms = budget.ms_left()
    if ms is not None:
        solver.set("timeout", ms)
    r = solver.check(*assumptions)
    if r == z3.unknown:
        raise _Timeout(solver.reason_unknown())
    return r


# =========================================================================== oracles


class Adversary:
    """Counterexample oracle: find an adversary sequence refuting a controller sequence.

    ``mode="sat"``: any ``w`` with ``not phi(u, w)`` (a satisfaction oracle, the paper's
    FindSat); ``mode="opt"``: the maximally refuting ``w`` (minimizing robustness; the
    optimization oracle of Raman et al.). Returns ``None`` when ``u`` is dominant -- an exact
    check, since ``u`` is given as rationals.
    """

    def __init__(self, arena: Arena, mode: str = "sat", shared: bool = True):
        if mode not in ("sat", "opt"):
            raise SynthError(f"adversary mode must be 'sat' or 'opt', got {mode!r}")
        self.arena, self.mode = arena, mode
        a = arena
        self.bind = a.bind if (shared and a.session is not None) else []
        if shared and a.session is not None:
            self.solver = a.session.adversary   # shared, bound per query
        else:
            self.solver = z3.Solver()
            self.solver.add(*a.domain(a.adv_flat, a.adv_sets))
            self.solver.add(*a.domain(a.ctrl_flat, a.ctrl_sets))
            trace = a.sym_trace(a.ctrl_flat, a.adv_flat)
            self.solver.add(z3.Not(holds(a.phi, trace)))

    def __call__(self, ctrl: Sequence[Fraction], budget: Budget,
                 res: SynthResult | None = None) -> list[Fraction] | None:
        """With ``res``, each query is charged to the budget and counted in
        ``res.oracle_calls`` (one for "sat", two for "opt": FindSat and the Optimize)."""
        a = self.arena
        fix = [v == q(c) for v, c in zip(a.ctrl_flat, ctrl, strict=True)] + self.bind
        if res is not None:
            budget.charge(res)
            res.oracle_calls += 1
        self.solver.push()
        try:
            self.solver.add(*fix)
            if _check(self.solver, budget) == z3.unsat:
                return None
            m = self.solver.model()
            w = [value_of(m, v) for v in a.adv_flat]
        finally:
            self.solver.pop()
        if self.mode == "opt":
            if res is not None:
                budget.charge(res)
                res.oracle_calls += 1
            w = self._most_refuting(ctrl, budget) or w
        return w

    def _most_refuting(self, ctrl, budget) -> list[Fraction] | None:
        a = self.arena
        built = _robustness_optimizer(a, ctrl, budget.ms_left())
        if built is None:
            return None
        opt, term, trace = built
        # minimize over the refuting w only: the least robustness can be 0 at a w that
        # satisfies phi (strict predicates), which refutes nothing and stalls Alg. 3
        opt.add(z3.Not(holds(a.phi, trace)))
        opt.minimize(term)
        if opt.check() != z3.sat:
            return None
        m = opt.model()
        return [value_of(m, v) for v in a.adv_flat]


def _robustness_optimizer(arena: Arena, ctrl, timeout_ms: int | None):
    """A Z3 ``Optimize`` over the opponent's set with the robustness term of ``ctrl``:
    ``(opt, term, trace)``, or ``None`` when robustness is +-inf (no term)."""
    opt = z3.Optimize()
    if timeout_ms is not None:
        opt.set("timeout", timeout_ms)
    opt.add(*arena.domain(arena.adv_flat, arena.adv_sets))
    trace = arena.sym_trace(list(ctrl), arena.adv_flat)
    try:
        return opt, robustness_term(arena.phi, trace), trace
    except SynthError:
        return None


def worst_case(arena: Arena, ctrl: Sequence[Fraction], timeout_ms: int | None = 20000):
    """``min over the adversary's set of rho(ctrl, .)``, by Z3 ``Optimize`` (exact), or
    ``None`` when the optimizer gives no answer in time. ``inf`` for a constant-true spec."""
    built = _robustness_optimizer(arena, ctrl, timeout_ms)
    if built is None:
        return math.inf if _const_truth(arena, ctrl) else -math.inf
    opt, term, _ = built
    h = opt.minimize(term)
    if opt.check() != z3.sat:
        return None
    v = opt.lower(h)
    if z3.is_int_value(v):  # Optimize reports an integral optimum as an Int numeral
        return float(v.as_long())
    if not z3.is_rational_value(v):
        return None
    return float(v.as_fraction())


def worst_disturbance(problem: Problem, controls, timeout_ms: int | None = 5000,
                      tol: float = 1e-3):
    """The opponent sequence that most lowers the robustness of ``controls`` (H x n_u) --
    the optimization oracle of Raman et al. (Sec. 3, "Notes on Optimizations").

    Computed by bisection on the robustness level ``r`` with satisfaction queries "some
    ``w`` gives ``rho <= r``" on one encoding with a symbolic threshold (measured ~10x faster
    than Z3 ``Optimize`` on the robustness term), to within ``tol``; the search interval
    starts from a numeric value and the Lipschitz bound ``L_w``. Among the sequences at the
    final level it returns one with the smallest first move (the move a receding-horizon
    adversary applies), so the answer does not depend on which model Z3 meets first.

    Returns ``(w, rho)`` with ``w`` an (H, n_w) float array and ``rho`` its robustness, or
    ``(None, None)`` when a query gives no answer in time.
    """
    arena = Arena(problem, "u")
    ctrl = _exact_seq(arena, controls, arena.ctrl_sets, "controls")
    if not arena.adv_flat:
        return np.zeros((problem.horizon, 0)), arena.rho(ctrl, [])
    level = z3.Real("worst!level")
    s = z3.Solver()
    if timeout_ms is not None:
        s.set("timeout", timeout_ms)
    s.add(*arena.domain(arena.adv_flat, arena.adv_sets))
    # rho <= level  <=>  not (rho > level)
    s.add(z3.Not(at_least(arena.phi, arena.sym_trace(ctrl, arena.adv_flat), Threshold(level),
                          strict=True)))
    w_mid = [Fraction(0) if st.contains(0) else st.lo for st in arena.adv_sets]
    hi = arena.rho(ctrl, w_mid)
    if not math.isfinite(hi):
        return None, None
    lo = hi - float(problem.lipschitz.L_w) * max(
        (float(st.hi - st.lo) for st in arena.adv_sets), default=0.0) - 1.0
    best = None

    def feasible(r: float, first=None):
        s.push()
        try:
            s.add(level == q(_round_down(r)))
            if first is not None:
                s.add(arena.adv_flat[0] == q(first))
            out = s.check()
            if out == z3.unknown:
                raise SolverTimeout(s.reason_unknown())
            return [value_of(s.model(), v) for v in arena.adv_flat] if out == z3.sat else None
        finally:
            s.pop()

    try:
        best = feasible(hi)
        while hi - lo > tol:
            mid = (lo + hi) / 2
            found = feasible(mid)
            if found is None:
                lo = mid
            else:
                best, hi = found, mid
        first = arena.adv_sets[0]
        for v in (first.values if isinstance(first, Choices) else (first.lo, first.hi)):
            found = feasible(hi, v)
            if found is not None:
                best = found
                break
    except SolverTimeout:
        return None, None
    if best is None:
        return None, None
    w = np.array([float(x) for x in best]).reshape(problem.horizon, problem.n_w)
    return w, arena.rho(ctrl, best)


def _const_truth(arena, ctrl) -> bool:
    s = z3.Solver()
    s.add(z3.Not(holds(arena.phi, arena.sym_trace(list(ctrl), arena.adv_flat))))
    return s.check() == z3.unsat


def verify_dominant(problem: Problem, controls: Sequence[Sequence[Fraction]],
                    controller: str = "u", timeout_ms: int | None = None,
                    session: Session | None = None) -> bool:
    """An independent exact check, in a solver the search never used, that ``controls`` (H
    rows of rationals) win against every opponent sequence: ``not phi`` (or ``phi`` for the
    environment) is unsatisfiable. With a ``session`` its encoding of ``not phi`` is reused
    (bound to this problem) in the session's own verifier solver, otherwise ``not phi`` is
    encoded with the controls substituted.
    Raises :class:`~synth.errors.SolverTimeout` when Z3 cannot decide within ``timeout_ms``."""
    arena = Arena(problem, controller, session)
    flat = [to_fraction(c) for row in controls for c in row]
    for c, st in zip(flat, arena.ctrl_sets, strict=True):
        if not st.contains(c):
            return False
    if session is not None:
        s = session.verifier
        s.push()
        try:
            s.set("timeout", timeout_ms if timeout_ms is not None else 4294967295)
            s.add(*arena.bind, *[v == q(c) for v, c in zip(arena.ctrl_flat, flat, strict=True)])
            r = s.check()
            why = s.reason_unknown() if r == z3.unknown else ""
        finally:
            s.pop()
    else:
        s = z3.Solver()
        if timeout_ms is not None:
            s.set("timeout", timeout_ms)
        s.add(*arena.domain(arena.adv_flat, arena.adv_sets))
        s.add(z3.Not(holds(arena.phi, arena.sym_trace(flat, arena.adv_flat))))
        r = s.check()
        why = s.reason_unknown() if r == z3.unknown else ""
    if r == z3.unknown:
        raise SolverTimeout(f"verification undecided: {why}")
    return r == z3.unsat


# =========================================================================== solve


def solve(problem: Problem, method: str = "eps-cegis", game: str = "dominant",
          eps: float | None = None, *, timeout: float | None = None,
          adversary: str = "sat", candidate: str = "latest", refute: str = "lazy",
          grow: bool = False, max_rounds: int = 20, memory: int = 1,
          seed: int = 0, worst_case_robustness: bool = True, hints: Sequence = (),
          warm: Sequence = (), max_calls: int | None = None, session: Session | None = None,
          reverify: bool = True, **options) -> SynthResult:
    """Synthesize a dominant controller for ``problem``.

    Parameters
    ----------
    method : {"eps-cegis", "naive", "memoryless", "z3-direct"}
    game : {"dominant", "env-dominant", "reactive"}
        "reactive" builds a causal decision tree (Sec. 4, see :mod:`synth.games`).
    eps : float, optional
        Robustness margin (> 0); default ``problem.eps``, else 0.1. For ``z3-direct`` an explicit
        eps asks the eps-strengthened question (worst-case robustness >= eps).
    timeout : float, optional
        Wall-clock budget [s] for the whole call; exceeding it gives verdict "unknown".
    max_calls : int, optional
        A deterministic budget: at most this many oracle calls (eps-cegis), then "unknown".
    session : Session, optional
        eps-cegis only: encodings shared with earlier problems of the same structure
        (:func:`structure_key`), as a receding-horizon loop uses.
    adversary : {"sat", "opt"}
        Counterexample oracle: satisfaction (FindSat) or maximally refuting (Optimize).
    candidate : {"latest", "all", "none"}
        Which counterexamples the candidate query must beat with margin eps (Alg. 2 line 6 uses
        the latest; "all" is Raman et al.'s memory; "none" relies on the boxes alone). Every
        choice keeps soundness, eps-completeness and the termination bound.
    refute : {"lazy", "exhaustive"}
        "exhaustive" runs Alg. 3 to completion for each new counterexample; "lazy" removes a box
        only around each candidate, using the stored counterexamples before asking the oracle.
    grow : bool
        Grow each box by binary search on its radius (the paper's "Notes on Optimizations").
    max_rounds, memory : int
        The memoryless baseline's round limit and how many latest counterexamples it keeps.
    hints : sequence of (H, n) arrays
        eps-cegis only: controller sequences tried as the first candidates, in order (a
        receding-horizon loop passes its preferred and its previous plan). Refuted hints get
        boxes like any candidate, so the guarantees are unchanged.
    warm : sequence of (H, m) arrays
        eps-cegis only: opponent sequences used as the first counterexamples instead of a
        sample of W (any element of W is a sound counterexample).
    reverify : bool
        Re-check a dominant controller in a second solver before returning it (default). A
        caller that checks the returned controls itself with the independent
        :func:`synth.exact.verify` (the receding-horizon loop does, on the numbers it
        executes) may skip this second check, and the check of the floats
        (``float_certified`` stays ``None``); the verdict still rests on the oracle's exact
        "no refuting disturbance" answer for exactly these rationals.
    """
    validate.check_solve_args(problem, method=method, game=game, eps=eps, timeout=timeout,
                              methods=METHODS, games=(*GAMES, "reactive"), adversary=adversary,
                              candidate=candidate, refute=refute, max_rounds=max_rounds,
                              memory=memory, max_calls=max_calls, seed=seed, hints=hints,
                              warm=warm)
    if game == "reactive":
        from .games import solve_reactive

        return solve_reactive(problem, eps=eps, timeout=timeout, **options)
    if options:
        raise SynthError(f"unknown option(s) {', '.join(sorted(options))} for method {method!r}")
    if method not in METHODS:
        raise SynthError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    if game not in GAMES:
        known = ", ".join((*GAMES, "reactive"))
        raise SynthError(f"unknown game {game!r}; expected one of {known}")
    explicit_eps = eps is not None
    eps_f = margin_and_budget(problem, eps, timeout)
    if session is not None and method != "eps-cegis":
        raise SynthError("a session is supported by method 'eps-cegis' only")
    if max_calls is not None and max_calls < 1:
        raise SynthError(f"max_calls must be >= 1, got {max_calls}")
    budget = Budget(timeout, max_calls)  # started before the encoding: it bounds the whole call
    arena = Arena(problem, "u" if game == "dominant" else "w", session)
    # eps is the margin a "none" is complete for: eps-cegis and the eps-strengthened z3-direct
    # have one; naive, memoryless and plain z3-direct decide the exact Boolean question.
    has_eps = method == "eps-cegis" or (method == "z3-direct" and explicit_eps)
    res = SynthResult(verdict="unknown", method=method, game=game,
                      eps=float(eps_f) if has_eps else None, lipschitz=arena.L)
    try:
        if method == "eps-cegis":
            _eps_cegis(arena, eps_f, budget, res, adversary=adversary, candidate=candidate,
                       refute=refute, grow=grow, seed=seed, hints=hints, warm=warm)
        elif method == "naive":
            _naive(arena, budget, res, seed=seed)
        elif method == "memoryless":
            _memoryless(arena, budget, res, max_rounds=max_rounds, memory=memory, seed=seed)
        else:
            _z3_direct(arena, eps_f if explicit_eps else None, budget, res)
    except _Timeout as exc:
        res.verdict, res.reason = "unknown", f"solver gave up: {exc} (budget {timeout} s)"
        res.controls = res.controls_exact = res.float_certified = None
    if res.verdict == "dominant":
        try:
            _finish_dominant(arena, res, budget, worst_case_robustness, reverify)
        except _Timeout as exc:
            res.verdict = "unknown"
            res.reason = f"found a controller but its re-verification ran out of time: {exc}"
            res.controls = res.controls_exact = res.float_certified = None
    res.seconds = budget.elapsed()
    return res


def margin_and_budget(problem: Problem, eps, timeout) -> Fraction:
    """The eps a solve works with (the argument, else the problem's, else 1/10), checked
    together with the time budget: both must be > 0."""
    if eps is None:
        eps = problem.eps if problem.eps is not None else Fraction(1, 10)
    eps_f = to_fraction(eps)
    if eps_f <= 0:
        raise SynthError(f"eps must be > 0, got {eps}")
    if timeout is not None and timeout <= 0:
        raise SynthError(f"timeout must be > 0 seconds, got {timeout}")
    return eps_f


def _finish_dominant(arena: Arena, res: SynthResult, budget: Budget, want_wc: bool,
                     reverify: bool = True) -> None:
    """Re-verify the controller exactly with a fresh solver, then fill in its statistics."""
    H = arena.problem.horizon
    flat = [c for row in res.controls_exact for c in row]
    if reverify:
        try:
            ok = verify_dominant(arena.problem, res.controls_exact, arena.controller,
                                 timeout_ms=budget.ms_left(), session=arena.session)
        except SolverTimeout as exc:
            raise _Timeout(str(exc)) from None
        if not ok:
            raise InternalError("a controller failed its exact re-verification")
    res.controls = np.array([float(c) for c in flat], float).reshape(H, arena.n_ctrl)
    if reverify:  # a caller that skips the re-check certifies what it executes itself
        res.float_certified = _certify_floats(arena, res, budget)
    if want_wc:
        res.robustness = worst_case(arena, flat, timeout_ms=budget.ms_left() or 20000)


def _certify_floats(arena: Arena, res: SynthResult, budget: Budget) -> bool | None:
    """Whether the float array ``res.controls`` itself wins: True at once when every exact
    value is a binary float (the floats *are* the verified numbers), else one more exact
    check of the floats' binary values (``Fraction(float)``, not their decimal repr);
    ``None`` when that check cannot decide in the time left."""
    bins = [[Fraction(float(c)) for c in row] for row in res.controls_exact]
    if all(b == c for brow, crow in zip(bins, res.controls_exact, strict=True)
           for b, c in zip(brow, crow, strict=True)):
        return True
    try:
        return verify_dominant(arena.problem, bins, arena.controller,
                               timeout_ms=budget.ms_left(), session=arena.session)
    except SolverTimeout:
        return None


def _set_dominant(arena: Arena, res: SynthResult, ctrl: Sequence[Fraction]) -> None:
    H, n = arena.problem.horizon, arena.n_ctrl
    res.verdict = "dominant"
    res.controls_exact = tuple(tuple(ctrl[t * n:(t + 1) * n]) for t in range(H))


def _initial_counterexample(arena: Arena, seed: int) -> list[Fraction]:
    """Alg. 2 line 4, ``w* ~ W``: a seeded sample of the adversary's set."""
    rng = np.random.default_rng(seed)
    out = []
    for s in arena.adv_sets:
        if isinstance(s, Choices):
            out.append(s.values[int(rng.integers(len(s.values)))])
        elif s.lo == s.hi:
            out.append(s.lo)
        else:
            out.append(s.lo + (s.hi - s.lo) * Fraction(int(rng.integers(0, 2**20)), 2**20))
    return out


def _candidate_solver(arena: Arena):
    s = z3.Solver()
    s.add(*arena.domain(arena.ctrl_flat, arena.ctrl_sets))
    return s


class _Lazy:
    """A solver built on first use: constraints added before that are kept until then (a hint
    that wins never pays for the candidate solver's encoding)."""

    def __init__(self, build):
        self._build, self._solver, self._pending = build, None, []

    def add(self, *constraints) -> None:
        if self._solver is None:
            self._pending.extend(constraints)
        else:
            self._solver.add(*constraints)

    def __getattr__(self, name):
        if self._solver is None:
            self._solver = self._build()
            self._solver.add(*self._pending)
        return getattr(self._solver, name)


def _model_ctrl(arena: Arena, solver) -> list[Fraction]:
    m = solver.model()
    return [value_of(m, v) for v in arena.ctrl_flat]


def _eps_cegis(arena: Arena, eps: Fraction, budget: Budget, res: SynthResult, *,
               adversary: str, candidate: str, refute: str, grow: bool, seed: int,
               hints: Sequence = (), warm: Sequence = ()) -> None:
    """Alg. 2 with WithoutRefuted (Alg. 3); see :func:`solve` for the options.

    Soundness: "dominant" only after the adversary (an exact Z3 query) finds no refutation of
    the candidate, re-verified independently by :func:`_finish_dominant`. eps-completeness
    (Lemma 2): every removed box is centered at an input ``u`` refuted (up to eps) by a stored
    counterexample ``w`` and has the radius :meth:`Arena.radius` of the *exact* ``rho(u, w)``,
    so every input in it has ``rho(., w) < eps``; a candidate query asks for an input outside
    every box (and, per ``candidate``, with ``rho >= eps`` against stored counterexamples), so
    "none" leaves out no input of worst-case robustness ``>= eps``.

    Oracle-call bound (Lemma 1, Thm. 1, plus the hints). Call a box a *packing box* when its
    center was returned by the candidate solver (a candidate query, or an Alg. 3 query of
    ``refute="exhaustive"``): such a center lies outside every earlier box, and every box
    has radius ``>= R_min = radius(0, eps)`` (its exact ``rho`` is ``<= 0``: a lazy box needs
    it, an adversary's ``w`` refutes ``u``), so packing-box centers are pairwise ``R_min``
    apart: at most ``N_U`` (:meth:`Arena.packing_number`). A hint may lie inside earlier
    boxes, so its box is outside the argument; hints are counted separately. With ``A`` the
    queries of one adversary call (1 for "sat", 2 for "opt": FindSat, then the Optimize of
    the most refuting w) and ``G`` the growth probes per box (``_GROW_STEPS`` or 0):

    * lazy: a candidate round costs 1 query + at most ``A`` + ``G`` and leaves one packing
      box; a hint costs at most ``A + G``.
    * exhaustive: a candidate round costs ``1 + A + (k + 1) + kG <= k (3 + A + G)`` for its
      ``k >= 1`` Alg. 3 boxes (the candidate itself is refuted and outside the boxes); a
      hint round costs ``A + (k + 1) + kG`` with ``k >= 0`` packing boxes, i.e. ``A + 1``
      beyond their share.
    * the last round costs 1 (an unsat candidate query) or ``1 + A`` (a dominant candidate,
      which is itself ``R_min`` from every packing-box center, so there are at most
      ``N_U - 1`` boxes then; ``A <= per_box``).

    Hence ``oracle_calls <= per_box * N_U + 1 + per_hint * len(hints)``, with ``per_box =
    1 + A + G`` (lazy) or ``3 + A + G`` (exhaustive) and ``per_hint = A + G`` (lazy) or ``A
    + 1`` (exhaustive); this is ``res.oracle_call_bound``.
    """
    if candidate not in ("latest", "all", "none"):
        raise SynthError(f"candidate must be 'latest', 'all' or 'none', got {candidate!r}")
    if refute not in ("lazy", "exhaustive"):
        raise SynthError(f"refute must be 'lazy' or 'exhaustive', got {refute!r}")
    n_u = arena.packing_number(eps)
    a_calls = 2 if adversary == "opt" else 1
    g_calls = _GROW_STEPS if grow else 0
    if refute == "lazy":
        per_box, per_hint = 1 + a_calls + g_calls, a_calls + g_calls
    else:
        per_box, per_hint = 3 + a_calls + g_calls, a_calls + 1
    res.oracle_call_bound = per_box * n_u + 1 + per_hint * len(hints)
    # With a session, hints are checked by its shared solver (no encoding per solve); the
    # search's candidates by an encoding of this problem with its numbers folded in, built
    # on first use (measured: the shared solver, whose x0 and past are variables, is 2-80x
    # slower on the hard queries of a search).
    shared = Adversary(arena, adversary) if arena.session is not None else None
    own: list[Adversary] = []

    def adv(u, from_hint):
        if shared is not None and from_hint:
            return shared(u, budget, res)
        if not own:
            own.append(Adversary(arena, adversary, shared=False))
        return own[0](u, budget, res)

    cand = _Lazy(lambda: _candidate_solver(arena))  # built when a candidate is first asked for
    counter: list[list[Fraction]] = []      # counterexamples w*, exact
    guards: list[z3.BoolRef] = []           # guard j: rho(u, w*_j) >= eps
    encoded: set[int] = set()
    counter_np: list[np.ndarray] = []

    def add_counterexample(w):
        counter.append(w)
        counter_np.append(np.array([float(x) for x in w]))
        guards.append(z3.Bool(f"cex{len(guards)}"))

    def encode_guards(active):
        # A guard's formula copy is built only when a candidate query first needs it (a hint
        # that wins never pays for the candidate solver's encodings).
        for j in active:
            if j not in encoded:
                tr = arena.sym_trace(arena.ctrl_flat, counter[j])
                cand.add(z3.Implies(guards[j], at_least(arena.phi, tr, eps)))
                encoded.add(j)

    def add_box(center, rho_value, w):
        # rho_value is exact (Arena.rho_exact): the radius needs no float margin (Lemma 2)
        r = arena.radius(rho_value, eps)
        if grow and r > 0:
            r = _grow(arena, center, w, r, eps, budget, res)
        cand.add(arena.outside_box(center, r))
        res.boxes.append((np.array([float(c) for c in center]), float(r)))
        res.boxes_exact.append((tuple(center), r, tuple(w)))

    for w in [_exact_seq(arena, w, arena.adv_sets, "warm") for w in warm] or \
            [_initial_counterexample(arena, seed)]:
        add_counterexample(w)
    pending = [_exact_seq(arena, h, arena.ctrl_sets, "hint") for h in hints]
    while True:
        budget.charge(res)
        # A hint inside a removed box is still tried: the box only says rho < eps there, and
        # a hint may win with a smaller margin (it is checked exactly like any candidate).
        u = pending.pop(0) if pending else None
        from_hint = u is not None
        if u is None:
            n = len(guards)
            active = list(range(n)) if candidate == "all" else [n - 1] if candidate == "latest" \
                else []
            encode_guards(active)
            res.oracle_calls += 1
            if _check(cand, budget, *(guards[j] for j in active)) == z3.unsat:
                res.verdict = "none"
                res.reason = (f"no input outside the {len(res.boxes)} removed box(es) reaches "
                              f"robustness >= eps = {float(eps)} against the latest "
                              f"counterexample, so none has worst-case robustness >= eps "
                              f"(Lemma 2)")
                return
            u = _model_ctrl(arena, cand)
        res.iterations += 1
        # Lazy WithoutRefuted: a stored counterexample that already refutes u (up to eps) gives
        # its box without an oracle call. A hint is dropped only when it is refuted outright
        # (rho < 0): it may be dominant with a margin below eps.
        if refute == "lazy" and (len(counter) > 1 or from_hint) and \
                (from_hint or candidate != "all"):
            # floats pick the most refuting stored counterexample; the decision and the box
            # use its exact robustness
            rhos = [arena.rho(u, w) for w in counter_np]
            j = int(np.argmin(rhos))
            rho_j = arena.rho_exact(u, counter[j])
            # rho <= 0 also for candidates: a box for 0 < rho < eps would be smaller than
            # R_min = eps / L_u, which breaks the packing argument (Lemma 1) and the bound
            refuted = rho_j < 0 if from_hint else rho_j <= 0
            if refuted and arena.radius(rho_j, eps) > 0:
                add_box(u, rho_j, counter[j])
                continue
        w = adv(u, from_hint)
        if w is None:
            _set_dominant(arena, res, u)
            return
        add_counterexample(w)
        res.counterexamples.append(counter_np[-1])
        if refute == "exhaustive":
            _without_refuted(arena, cand, w, eps, budget, res, add_box)
        else:
            add_box(u, arena.rho_exact(u, w), w)


def _exact_seq(arena: Arena, seq, sets, what: str) -> list[Fraction]:
    """A flat exact sequence from an (H, n) array, checked against the player's sets."""
    flat = [to_fraction(x) for x in np.asarray(seq, dtype=object).reshape(-1)]
    if len(flat) != len(sets):
        raise SynthError(f"{what} has {len(flat)} values, expected {len(sets)} (H x n)")
    out = []
    for x, s in zip(flat, sets, strict=True):
        if isinstance(s, Choices):
            if not s.contains(x):
                raise SynthError(f"{what} value {float(x)} is not one of the choices {s}")
            out.append(x)
        else:
            out.append(min(max(x, s.lo), s.hi))  # clip float round-off into the box
    return out


def _without_refuted(arena, cand, w, eps, budget, res, add_box) -> None:
    """Alg. 3 for one counterexample: cover every input it refutes with boxes."""
    tr = arena.sym_trace(arena.ctrl_flat, w)
    refuted = z3.Not(holds(arena.phi, tr))
    while True:
        budget.charge(res)
        res.oracle_calls += 1
        if _check(cand, budget, refuted) == z3.unsat:
            return
        u = _model_ctrl(arena, cand)
        add_box(u, arena.rho_exact(u, w), w)


_GROW_STEPS = 6


def _grow(arena, center, w, r0: Fraction, eps, budget, res) -> Fraction:
    """Binary search for a larger radius whose whole box keeps robustness < eps against w
    (each probe one oracle call; the paper's "Notes on Optimizations and Performance")."""
    span = max((s.hi - s.lo for s in arena.ctrl_sets), default=Fraction(0))
    lo, hi = r0, max(r0, span)
    if hi <= lo:
        return r0
    tr = arena.sym_trace(arena.ctrl_flat, w)
    good = at_least(arena.phi, tr, eps)
    s = z3.Solver()
    s.add(*arena.domain(arena.ctrl_flat, arena.ctrl_sets), good)
    for _ in range(_GROW_STEPS):
        mid = (lo + hi) / 2
        s.push()
        try:
            for v, c in zip(arena.ctrl_flat, center, strict=True):
                s.add(v > q(c - mid), v < q(c + mid))
            budget.charge(res)
            res.oracle_calls += 1
            r = _check(s, budget)
        finally:
            s.pop()
        if r == z3.unsat:
            lo = mid
        else:
            hi = mid
    return lo


def _refute(arena: Arena, adv: Adversary, u, budget: Budget, res: SynthResult):
    """One counterexample query for the baselines: the refuting ``w`` (recorded), or
    ``None`` after marking ``u`` dominant."""
    res.oracle_calls += 1
    w = adv(u, budget)  # the baselines' adversaries are "sat": one query
    if w is None:
        _set_dominant(arena, res, u)
        return None
    res.counterexamples.append(np.array([float(x) for x in w]))
    return w


def _naive(arena: Arena, budget: Budget, res: SynthResult, seed: int) -> None:
    """Alg. 1: FindSat against the latest counterexample, remove exactly the refuted u."""
    if not all(isinstance(s, Choices) or s.lo == s.hi for s in arena.ctrl_sets):
        raise SynthError("method 'naive' (Alg. 1) needs finite input sets ({ choices = [...] }); "
                         "use 'eps-cegis' for boxes")
    n = 1
    for s in arena.ctrl_sets:
        n *= len(s.values) if isinstance(s, Choices) else 1
    res.oracle_call_bound = 2 * n + 1
    adv = Adversary(arena, "sat")
    cand = _candidate_solver(arena)
    w = _initial_counterexample(arena, seed)
    while True:
        cand.push()
        try:
            cand.add(holds(arena.phi, arena.sym_trace(arena.ctrl_flat, w)))
            res.oracle_calls += 1
            r = _check(cand, budget)
            u = _model_ctrl(arena, cand) if r == z3.sat else None
        finally:
            cand.pop()
        if u is None:
            res.verdict = "none"
            res.reason = "every input was refuted by some counterexample (Alg. 1)"
            return
        res.iterations += 1
        w = _refute(arena, adv, u, budget, res)
        if w is None:
            return
        cand.add(arena.outside_box(u, None))


def _memoryless(arena: Arena, budget: Budget, res: SynthResult, max_rounds: int,
                memory: int, seed: int) -> None:
    """Raman et al.'s bounded scheme: beat the latest ``memory`` counterexamples, remove
    nothing, stop after ``max_rounds`` with "unknown"."""
    if max_rounds < 1 or memory < 1:
        raise SynthError("max_rounds and memory must be >= 1")
    res.oracle_call_bound = 2 * max_rounds
    adv = Adversary(arena, "sat")
    recent = [_initial_counterexample(arena, seed)]
    for _ in range(max_rounds):
        cand = _candidate_solver(arena)
        for w in recent[-memory:]:
            cand.add(holds(arena.phi, arena.sym_trace(arena.ctrl_flat, w)))
        res.oracle_calls += 1
        if _check(cand, budget) == z3.unsat:
            res.verdict = "none"
            res.reason = "no input beats even the latest counterexamples"
            return
        u = _model_ctrl(arena, cand)
        res.iterations += 1
        w = _refute(arena, adv, u, budget, res)
        if w is None:
            return
        recent.append(w)
    res.verdict = "unknown"
    res.reason = f"round limit {max_rounds} reached without a decision"


def _z3_direct(arena: Arena, eps: Fraction | None, budget: Budget, res: SynthResult) -> None:
    """``exists u . forall w in W . phi`` (or ``rho >= eps``) as one quantified Z3 query."""
    s = z3.Solver()
    s.add(*arena.domain(arena.ctrl_flat, arena.ctrl_sets))
    tr = arena.sym_trace(arena.ctrl_flat, arena.adv_flat)
    body = holds(arena.phi, tr) if eps is None else at_least(arena.phi, tr, eps)
    if arena.adv_flat:
        s.add(z3.ForAll(arena.adv_flat,
                        z3.Implies(z3.And(arena.domain(arena.adv_flat, arena.adv_sets)), body)))
    else:
        s.add(body)
    res.iterations = 1
    res.oracle_calls = 1
    if _check(s, budget) == z3.unsat:
        res.verdict = "none"
        res.reason = ("Z3 proved no controller is dominant" if eps is None else
                      f"Z3 proved no controller has worst-case robustness >= {float(eps)}")
        return
    m = s.model()
    _set_dominant(arena, res, [value_of(m, v) for v in arena.ctrl_flat])


__all__ = ["METHODS", "GAMES", "Arena", "Session", "SynthResult", "solve", "structure_key",
           "verify_dominant", "worst_case", "worst_disturbance"]
