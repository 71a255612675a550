"""The arena of a game: a :class:`~synth.problem.Problem` seen from one player, encoded once
for the oracles; :class:`Session` (encodings shared by the windows of a receding-horizon run);
:class:`Budget` (time and oracle calls); the exact trace and robustness the box radii rest on
(Lemma 2); and the small helpers every CEGIS-style solver of :mod:`synth.solvers` shares.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from fractions import Fraction

import numpy as np
import z3

from . import clock
from .errors import InputError, SolverTimeout, SynthError
from .problem import Problem
from .reference import robustness_exact
from .results import SynthResult, Verdict
from .smt import VarStore, holds, in_set, q, symbolic_trace, value_of
from .stl import Formula, Not, to_fraction
from .systems import Choices

# Box radii are rounded down to multiples of 2**-BOX_GRID_BITS (exact and short in Z3; rounding
# down only shrinks a box, so Lemma 2 is unaffected).
BOX_GRID_BITS = 40
# The initial counterexample (Alg. 2 line 4) samples each box coordinate on a grid of this many
# points (a seeded sample, exact rationals).
_SAMPLE_GRID = 2**20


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
        trace = symbolic_trace(sysm, self.x0, u_vars, w_vars)
        general = []
        for (n, t), v in self._vars.items():
            st = problem.bounds[n] if (n, t) in self.fixed else problem.set_at(n, t)
            general.extend(in_set([v], [st]))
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
        self.ctrl_flat = flat(self.u_vars if controller == "u" else self.w_vars)
        self.adv_flat = flat(self.w_vars if controller == "u" else self.u_vars)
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
        return symbolic_trace(self.problem.system, self._x0, u, w)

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
        tr = exact_trace(self.problem.system, self._x0, u, w)
        return robustness_exact(self.phi, tr, 0)

    # ---------------------------------------------------------------- constraints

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
        ``2**-BOX_GRID_BITS``; 0 when ``rho >= eps``.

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
        return round_down((eps - rho_value) / self.L_exact)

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
        if r <= 0:  # eps / L_u below the box grid: no finite count from this radius
            raise InputError(f"eps {float(eps):g} is too small for this problem: the smallest "
                             f"box radius eps / L (L = {self.L:.3g}) is below the box "
                             f"resolution 2**-{BOX_GRID_BITS}; use eps >= "
                             f"{self.L * 2.0**-(BOX_GRID_BITS - 2):.3g}")
        n = 1
        for s in self.ctrl_sets:
            k = math.floor((s.hi - s.lo) / r) + 1
            if isinstance(s, Choices):
                k = min(k, len(s.values))
            n *= k
        return n


def round_down(x: float | Fraction) -> Fraction:
    f = Fraction(x)
    return Fraction(math.floor(f * 2**BOX_GRID_BITS), 2**BOX_GRID_BITS)


def exact_trace(sysm, x0: Sequence[Fraction], u: Sequence[Sequence[Fraction]],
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


def flat(seq):
    return [v for row in seq for v in row]


class Budget:
    """The resources of one solve: wall-clock seconds and, deterministically, oracle calls.

    A wall-clock limit makes results depend on the machine's load; ``max_calls`` does not, so a
    receding-horizon loop that must be reproducible bounds its steps by calls and keeps the
    seconds only as a guard against stalls. The deadline also binds the encodings made inside
    :meth:`guard` (:mod:`synth.clock`), and a budget made inside an enclosing guard (a nested
    solve, or ``rhsim solve``'s clock started before the file was read) ends no later than it.
    """

    def __init__(self, seconds: float | None, max_calls: int | None = None):
        self.t0 = time.perf_counter()
        self.seconds = seconds
        self.deadline = None if seconds is None else self.t0 + seconds
        outer = clock.deadline()  # inside a caller's guard: end no later than it
        if outer is not None and (self.deadline is None or outer < self.deadline):
            self.deadline = outer
        self.max_calls = max_calls
        self.calls = 0  # the oracle calls charged by :meth:`take`

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def ms_left(self) -> int | None:
        if self.deadline is None:
            return None
        return max(1, int((self.deadline - time.perf_counter()) * 1000))

    def expired(self) -> bool:
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def guard(self):
        """A context in which the encodings stop at this budget's deadline
        (:func:`synth.clock.guard`: they raise :class:`~synth.errors.SolverTimeout` with
        ``stop="time"``, as :meth:`check_clock` does between them)."""
        return clock.guard(self.deadline, self.seconds)

    def check_clock(self, doing: str) -> None:
        """Raise the timeout (``stop="time"``) when the clock has run out while ``doing``
        work between oracle calls (an encoding), so the caller's guard holds there too."""
        if self.expired():
            raise SolverTimeout(f"time budget of {self.seconds:.3g} s used up ({doing})")

    def take(self) -> int | None:
        """Charge one oracle call to the budget's own count ``calls`` and return the
        milliseconds left for it (at least 1; ``None`` without a clock). Raises
        :class:`~synth.errors.SolverTimeout` with ``stop="calls"`` when ``max_calls`` are
        spent, with ``stop="time"`` when the clock has run out."""
        if self.max_calls is not None and self.calls >= self.max_calls:
            raise SolverTimeout(f"oracle-call limit {self.max_calls} reached", stop="calls")
        self.calls += 1
        if self.deadline is None:
            return None
        left = self.deadline - time.perf_counter()
        if left <= 0:
            raise SolverTimeout(f"time budget of {self.seconds:.3g} s used up")
        return max(1, math.ceil(left * 1000))

    def charge(self, res: SynthResult) -> None:
        """Raise the timeout when the next oracle call would exceed a limit."""
        if self.max_calls is not None and res.oracle_calls >= self.max_calls:
            raise SolverTimeout(f"oracle-call limit {self.max_calls} reached", stop="calls")
        if self.expired():
            raise SolverTimeout("time budget exhausted")


def check(solver, budget: Budget, *assumptions):
    """``solver.check(*assumptions)`` within the budget's time left; Z3's "unknown" raises
    :class:`~synth.errors.SolverTimeout`."""
    ms = budget.ms_left()
    if ms is not None:
        solver.set("timeout", ms)
    r = solver.check(*assumptions)
    if r == z3.unknown:
        raise SolverTimeout.from_z3(solver.reason_unknown(), solver.reason_unknown())
    return r


def exact_seq(arena: Arena, seq, sets, what: str) -> list[Fraction]:
    """A flat exact sequence from an (H, n) array, checked against the player's sets."""
    vals = [to_fraction(x) for x in np.asarray(seq, dtype=object).reshape(-1)]
    if len(vals) != len(sets):
        raise SynthError(f"{what} has {len(vals)} values, expected {len(sets)} (H x n)")
    out = []
    for x, s in zip(vals, sets, strict=True):
        if isinstance(s, Choices):
            if not s.contains(x):
                raise SynthError(f"{what} value {float(x)} is not one of the choices {s}")
            out.append(x)
        else:
            out.append(min(max(x, s.lo), s.hi))  # clip float round-off into the box
    return out


def model_ctrl(arena: Arena, solver) -> list[Fraction]:
    """The controller's flat sequence in ``solver``'s model, exactly."""
    m = solver.model()
    return [value_of(m, v) for v in arena.ctrl_flat]


def set_dominant(arena: Arena, res: SynthResult, ctrl: Sequence[Fraction]) -> None:
    H, n = arena.problem.horizon, arena.n_ctrl
    res.verdict = Verdict.DOMINANT
    res.controls_exact = tuple(tuple(ctrl[t * n:(t + 1) * n]) for t in range(H))


def initial_counterexample(arena: Arena, seed: int) -> list[Fraction]:
    """Alg. 2 line 4, ``w* ~ W``: a seeded sample of the adversary's set."""
    rng = np.random.default_rng(seed)
    out = []
    for s in arena.adv_sets:
        if isinstance(s, Choices):
            out.append(s.values[int(rng.integers(len(s.values)))])
        elif s.lo == s.hi:
            out.append(s.lo)
        else:
            k = int(rng.integers(0, _SAMPLE_GRID))
            out.append(s.lo + (s.hi - s.lo) * Fraction(k, _SAMPLE_GRID))
    return out


def candidate_solver(arena: Arena):
    s = z3.Solver()
    s.add(*in_set(arena.ctrl_flat, arena.ctrl_sets))
    return s
