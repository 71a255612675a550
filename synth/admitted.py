"""What an assumption leaves the environment: whether a window's assumption admits a
disturbance *ball* of a given radius (a meaningful certificate, not a sliver), and whether an
executed disturbance is a prefix of a sequence the assumption admits.

A receding-horizon certificate (paper Sec. 4) proves ``G assume -> G guarantee`` over a window.
It says something about the run only for disturbances the assumption admits. Satisfiability
of the assumption ("not vacuous", :func:`synth.exact.certify`) is not enough: a lead already
0.4 m/s above ``vl_max`` admits only the accelerations ``al <= -1.99999999999982`` within
``W = [-2, 2]``, a sliver 1.8e-13 wide that float rounding alone opened (docs/design.md,
section "Meaningful certificates"). Two checks, both exact (Z3 through
:func:`synth.exact.satisfiable`; no float decides them):

* :func:`admits_ball` -- the assumption admits an infinity-norm ball of radius ``r`` of the
  *free* disturbances (those the problem's ``step_bounds`` do not fix) inside ``W``. Shown by
  a centre ``w*`` in ``W`` shrunk by ``r`` at which the assumption's robustness is at least
  ``r L`` (``L`` the largest 1-norm of its predicates' gradients in the free disturbances,
  as in :mod:`synth.lipschitz`; the threshold moved into the predicates by :func:`tighten`).
  Sound (a True is a ball), not complete for disjunctions (a ball split between two
  disjuncts is not found).
* :func:`admits_prefix` -- some continuation of fixed disturbance values meets the assumption
  (the executed ``w_k`` was admitted by the assumption it was planned under).

Both need the assumption to constrain only what the environment chooses: its robustness must
not depend on a free input. :func:`env_lipschitz` refuses one that does, naming the signal.
"""

from __future__ import annotations

import math
from fractions import Fraction
from functools import lru_cache

from .errors import ProblemError
from .lipschitz import predicate_gradient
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
    read_times,
)
from .systems import Box, Choices
from .visitor import FormulaVisitor

__all__ = ["admits_ball", "admits_prefix", "check_env_only", "env_lipschitz", "env_states",
           "tighten"]


class _Tighten(FormulaVisitor):
    """``visit(phi, delta, strict)``: a formula that holds exactly when ``rho(phi) >= delta``
    (``> delta`` when ``strict``). Robustness is built from predicates by min and max
    (and negation), which are monotone, so the threshold moves into the predicates."""

    __slots__ = ()

    def visit_pred(self, p: Pred, delta: Fraction, strict: bool) -> Formula:
        # rho(p) = sign * (lhs - const): rho >= d  <=>  lhs >= const + d  (sign +1)
        #                                             <=>  lhs <= const - d  (sign -1)
        if p.sign > 0:
            return Pred(p.terms, ">" if strict else ">=", p.const + delta)
        return Pred(p.terms, "<" if strict else "<=", p.const - delta)

    def visit_bool_const(self, phi: BoolConst, delta, strict) -> Formula:
        return phi  # robustness +-inf: above or below every finite threshold

    def visit_not(self, phi: Not, delta, strict) -> Formula:
        # -rho(a) >= d  <=>  rho(a) <= -d  <=>  !(rho(a) > -d)
        return Not(self.visit(phi.arg, -delta, not strict))

    def visit_and(self, phi: And, delta, strict) -> Formula:
        return And(tuple(self.visit(a, delta, strict) for a in phi.args))

    def visit_or(self, phi: Or, delta, strict) -> Formula:
        return Or(tuple(self.visit(a, delta, strict) for a in phi.args))

    def visit_implies(self, phi: Implies, delta, strict) -> Formula:
        return Or((self.visit(Not(phi.lhs), delta, strict), self.visit(phi.rhs, delta, strict)))

    def visit_always(self, phi: Always, delta, strict) -> Formula:
        return Always(phi.a, phi.b, self.visit(phi.arg, delta, strict))

    def visit_eventually(self, phi: Eventually, delta, strict) -> Formula:
        return Eventually(phi.a, phi.b, self.visit(phi.arg, delta, strict))

    def visit_until(self, phi: Until, delta, strict) -> Formula:
        return Until(phi.a, phi.b, self.visit(phi.lhs, delta, strict),
                     self.visit(phi.rhs, delta, strict))


_TIGHTEN = _Tighten()


def tighten(phi: Formula, delta, strict: bool = False) -> Formula:
    """A formula that holds at a trace exactly when ``rho(phi) >= delta`` there (``>`` when
    ``strict``); ``delta`` exact (a Fraction or int)."""
    return _TIGHTEN.visit(phi, Fraction(delta), strict)


@lru_cache(maxsize=256)
def env_lipschitz(assumption: Formula, system, N: int, free_from: int) -> Fraction:
    """The exact infinity-norm Lipschitz constant of ``rho(assumption, 0)`` in the
    disturbances of steps ``>= free_from`` of an ``N``-step run (the largest 1-norm of a
    predicate instance's gradient in them).

    Raises :class:`~synth.errors.ProblemError` when the robustness depends on an input of a
    step ``>= free_from`` (the assumption reads a signal the controller moves, such as the
    ego's ``a``, ``v`` or ``gap``): an assumption constrains only what the environment
    chooses, and the sets these checks measure would depend on the plan."""
    n_u, n_w = system.n_u, system.n_w
    best = Fraction(0)
    for p, steps in read_times(assumption).items():
        for k in sorted(set(steps)):
            g = predicate_gradient(p, system, N, k)
            moved = [j for j in range(free_from * n_u, len(g.g_u)) if g.g_u[j] != 0]
            if moved:
                signal = next(n for n in p.signals if system.kind(n) != "disturbance"
                              and _moved_by_input(system, n))
                raise ProblemError(
                    f"the assumption {p} reads {signal!r}, which the controller's input "
                    f"moves; an assumption may read only what the environment chooses (the "
                    f"disturbances {', '.join(system.disturbances) or '(none)'} and the states "
                    f"no input moves: {', '.join(env_states(system)) or '(none)'})",
                    key="assume")
            best = max(best, sum((abs(x) for x in g.g_w[free_from * n_w:]), Fraction(0)))
    return best


def check_env_only(assumption: Formula | None, system, key: str = "assume") -> None:
    """Refuse an assumption that reads a signal the controller's input moves: an input, or a
    state some input reaches (:func:`env_states`). Raises
    :class:`~synth.errors.ProblemError` with ``key``, naming the signal and what may be read.

    Why refuse rather than allow: the loop's certificate proves ``assume -> guarantee``; an
    assumption over the ego's own signals (``a``, ``v``, ``gap``) lets a plan "win" by
    breaking it -- the implication then holds for every disturbance -- so the certificate
    would constrain the ego, not the environment, and the sets of admitted disturbances that
    :func:`admits_ball` and :func:`admits_prefix` measure would depend on the plan."""
    if assumption is None:
        return
    allowed = set(system.disturbances) | set(env_states(system))
    for p in read_times(assumption):
        for n in p.signals:
            if n not in allowed and n in system.names:
                kind = system.kind(n)
                raise ProblemError(
                    f"the assumption reads {n!r} (in {p}), which the controller moves (" +
                    ("an input it chooses" if kind == "input" else "a state its input reaches")
                    + "); an "
                    f"assumption constrains only what the environment chooses: it may read "
                    f"{', '.join(sorted(allowed)) or 'nothing of this system'}", key=key)


def _moved_by_input(system, name: str) -> bool:
    return system.kind(name) == "input" or name not in env_states(system)


@lru_cache(maxsize=64)
def env_states(system) -> tuple[str, ...]:
    """The states no input moves at any step (zero rows of the controllability matrix
    ``[B, AB, ..., A^{n-1} B]``, exactly)."""
    A, B = system.A_exact, system.B_exact
    n = len(system.states)
    reach = [any(B[i][j] != 0 for j in range(len(system.inputs))) for i in range(n)]
    for _ in range(n):  # a state is moved when it reads (through A) a moved state
        reach = [reach[i] or any(A[i][j] != 0 and reach[j] for j in range(n))
                 for i in range(n)]
    return tuple(s for s, moved in zip(system.states, reach, strict=True) if not moved)


def _free_disturbances(problem) -> list[tuple[str, int]]:
    return [(n, t) for t in range(problem.horizon) for n in problem.system.disturbances
            if (n, t) not in problem.step_bounds]


def _any_controls(problem) -> list[list[Fraction]]:
    """Controls in U (the fixed ones as fixed): the assumption does not read them."""
    rows = []
    for t in range(problem.horizon):
        row = []
        for n in problem.system.inputs:
            s = problem.set_at(n, t)
            row.append(s.lo if isinstance(s, Box) else s.values[0])
        rows.append(row)
    return rows


def _exact_trace(problem, u_rows, w_rows, only: frozenset | None = None) -> dict:
    """The run from ``problem.x0`` under exact inputs and disturbances, as exact signals
    (:func:`synth.arena.exact_trace`: integer arithmetic). With ``only`` (the signals a
    formula reads) inside the states no input moves and the disturbances, only those states
    are simulated: their rows of ``A`` read no other state (a state they read would be moved
    by the input too), so the sub-system is exact on its own."""
    from types import SimpleNamespace

    from .arena import exact_trace

    sysm = problem.system
    x0 = [Fraction(v) for v in problem.x0]
    env = env_states(sysm)
    if only is None or not only <= set(env) | set(sysm.disturbances) or \
            len(env) == len(sysm.states):
        return exact_trace(sysm, x0, u_rows, w_rows)
    idx = [sysm.states.index(n) for n in env]
    sub = SimpleNamespace(
        A_exact=[[sysm.A_exact[i][j] for j in idx] for i in idx],
        B_exact=[sysm.B_exact[i] for i in idx], C_exact=[sysm.C_exact[i] for i in idx],
        c_exact=[sysm.c_exact[i] for i in idx], states=env, inputs=sysm.inputs,
        disturbances=sysm.disturbances)
    return exact_trace(sub, [x0[i] for i in idx], u_rows, w_rows)


def _witnesses(problem, sets: dict, fixed: dict):
    """Candidate disturbance sequences tried before asking Z3: every free coordinate at 0
    where its set allows (an environment holding still), at the set's low end, at its high
    end; ``fixed`` and the problem's fixed steps as given (exact rows)."""
    sysm = problem.system
    for pick in ("zero", "lo", "hi"):
        rows = []
        for t in range(problem.horizon):
            row = []
            for n in sysm.disturbances:
                if (n, t) in fixed:
                    row.append(Fraction(fixed[(n, t)]))
                    continue
                s = sets.get((n, t)) or problem.set_at(n, t)
                if not isinstance(s, Box):
                    return
                row.append(min(max(Fraction(0), s.lo), s.hi) if pick == "zero" else
                           s.lo if pick == "lo" else s.hi)
            rows.append(row)
        yield rows


def _witness(problem, assumption, threshold: Fraction, strict: bool, sets: dict,
             fixed: dict) -> bool:
    """Whether one of :func:`_witnesses` has ``rho(assumption) >= threshold`` (``>`` when
    ``strict``), exactly (the run in integers, the robustness in Fractions)."""
    from .reference import robustness_exact

    u = _any_controls(problem)
    only = frozenset(n for p in read_times(assumption) for n in p.signals)
    for w in _witnesses(problem, sets, fixed):
        rho = robustness_exact(assumption, _exact_trace(problem, u, w, only), 0)
        if rho > threshold or (rho == threshold and not strict):
            return True
    return False


_BY_ID: dict = {}
_BY_ID_MAX = 512


def _known(fn, assumption: Formula, system, *args):
    """``fn(assumption, system, *args)`` (a pure function), kept per the objects' identity:
    a loop asks for the same window assumption step after step, and hashing a formula and a
    system each time costs more than the answer (each entry keeps its objects, so no id is
    reused while it is kept)."""
    k = (fn, id(assumption), id(system), args)
    hit = _BY_ID.get(k)
    if hit is not None and hit[0] is assumption and hit[1] is system:
        return hit[2]
    value = fn(assumption, system, *args)
    if len(_BY_ID) >= _BY_ID_MAX:
        _BY_ID.pop(next(iter(_BY_ID)))
    _BY_ID[k] = (assumption, system, value)
    return value


def _lipschitz(assumption: Formula, system, N: int, free_from: int) -> Fraction:
    """:func:`env_lipschitz`, from the rows of a conjunctive assumption when it has them
    (:meth:`synth.conjunctive.Rows.lipschitz_w`: the same instances and gradients, without
    walking the unrolled dynamics per instance), else (and for the refusal) by it."""
    from .conjunctive import rows

    R = _known(rows, assumption, system, N)
    L = None if R is None else R.lipschitz_w(free_from)
    return env_lipschitz(assumption, system, N, free_from) if L is None else L


def _strict_of(assumption: Formula, system) -> bool:
    return _strict(assumption)


@lru_cache(maxsize=256)
def _strict(assumption: Formula) -> bool:
    """Whether a predicate of the assumption is strict (then ``rho > threshold`` is asked)."""
    return any(p.strict for p in read_times(assumption))


def _fast_witness(problem, assumption, threshold: Fraction, strict: bool | None, boxes: dict,
                  fixed: dict) -> bool | None:
    """:func:`_witness` for an assumption that is a conjunction of linear predicate instances
    (:func:`synth.conjunctive.rows`; ``None`` for any other, then :func:`_witness` is asked):
    the same candidates (:func:`_witnesses`), with ``fixed`` values also every interval's
    corners ``lo`` and ``hi`` (a value read within ``tol`` may be any point of its interval),
    the first free step at ``lo`` (at ``hi``) then 0 (an environment at the edge of its
    assumption moving inside), and when none meets it the point of a float LP's largest
    margin (:func:`_lp_centre`), each checked exactly in integers
    (:meth:`synth.conjunctive.Rows.holds_scaled`). ``boxes`` maps a disturbance
    ``(name, t)`` to the interval ``(lo, hi)`` it ranges over in the question (else
    ``problem.set_at``); ``fixed`` its candidate value. The question is
    ``rho >= threshold`` (``>`` when ``strict``), or with ``strict=None`` (and threshold 0)
    whether the assumption holds, each predicate as written -- what Z3 is asked by
    :func:`admits_prefix`, where ``x <= c`` may hold with margin 0 beside a strict ``y > d``.

    True is a proof (an exact witness in the sets). False is a proof too: the sets hold only
    the failed candidate, or the LP's duals, checked exactly, are a Farkas certificate
    (:meth:`synth.conjunctive.Rows.refutes`). ``None``: neither (or the formula is not
    conjunctive); the caller asks Z3, which answers the same question."""
    from .conjunctive import rows

    R = _known(rows, assumption, problem.system, problem.horizon)
    if R is None:
        return None
    sysm, N = problem.system, problem.horizon
    zero = Fraction(0)
    u = [v for row in _any_controls(problem) for v in row] if R.reads_u else \
        [zero] * (N * sysm.n_u)
    head = [*problem.x0, *u]
    coords = []  # per disturbance (time-major): its interval's entry, its fixed value
    memo = {}  # per interval object: [lo, hi, the clipped 0, the object]; most share one
    for t in range(N):
        for n in sysm.disturbances:
            key = (n, t)
            got = boxes.get(key)
            if got is None:
                got = problem.set_at(n, t)
                if not isinstance(got, Box) and key not in fixed:
                    return None  # as _witnesses: no candidate over a finite set
            m = memo.get(id(got))
            if m is None:
                lo, hi = (got.lo, got.hi) if isinstance(got, (Box, Choices)) else got
                m = memo[id(got)] = [lo, hi, min(max(zero, lo), hi), got]
            coords.append((m, Fraction(fixed[key]) if key in fixed else None))
    # one common denominator for every value the candidates take, then integers throughout
    Dz = math.lcm(1, *{v.denominator for v in head},
                  *{v.denominator for m in memo.values() for v in m[:3]},
                  *{v.denominator for _, v in coords if v is not None})

    def scaled(v: Fraction) -> int:
        return v.numerator * (Dz // v.denominator)

    for m in memo.values():
        m[3] = (scaled(m[2]), scaled(m[0]), scaled(m[1]))  # at 0, at lo, at hi
    Zh = [scaled(v) for v in head]
    # the candidates of _witnesses (0, lo, hi; fixed values as given), and with fixed values
    # the corners lo and hi of every interval (a value read within tol may be any of them)
    cand = tuple(list(Zh) for _ in range(5 if fixed else 3))
    for m, v in coords:
        ints = m[3]
        if v is not None:
            iv = scaled(v)
            cand[0].append(iv)
            cand[1].append(iv)
            cand[2].append(iv)
        else:
            cand[0].append(ints[0])
            cand[1].append(ints[1])
            cand[2].append(ints[2])
        if fixed:
            cand[3].append(ints[1])
            cand[4].append(ints[2])
    # and a push: the first free step at lo (at hi), then 0 -- an environment at the edge
    # of its assumption moving inside and holding there (a lead at its speed limit)
    n_w, h = sysm.n_w, len(Zh)
    first = next((k // n_w for k, (m, v) in enumerate(coords) if v is None and m[0] < m[1]),
                 None)
    pushes = []
    if first is not None:
        for end in (1, 2):
            Z = list(cand[0])
            for k in range(first * n_w, first * n_w + n_w):
                m, v = coords[k]
                if v is None:
                    Z[h + k] = m[3][end]
            pushes.append(Z)
    for Z in (*cand, *pushes):
        if R.holds_scaled(Z, Dz, threshold, strict):
            return True
    los = [m[0] for m, _ in coords]
    his = [m[1] for m, _ in coords]
    if all(lo == hi for lo, hi in zip(los, his, strict=True)):
        return False  # the sets hold one sequence, the first candidate, which fails
    picks = [v for _, v in coords]
    w, y = _lp_centre(R, head, los, his, picks, threshold)
    if w is not None and R.holds(head + w, threshold, strict):
        return True
    if y is not None and R.refutes(y, Zh + [m[3][1] for m, _ in coords],
                                   Zh + [m[3][2] for m, _ in coords], Dz, threshold, strict):
        return False  # an exact Farkas certificate: no sequence in the sets meets it
    return None


def _lp_centre(R, head: list, los: list, his: list, picks: list, threshold: Fraction):
    """A candidate for :func:`_fast_witness`: the disturbances of the largest float margin
    ``s`` over the rows (``max s: rho_i(w) - threshold >= s``, ``s <= 1``; HiGHS), moved
    exactly into ``[lo, hi]``, and when the margin is negative the rows' duals (multipliers
    for :meth:`synth.conjunctive.Rows.refutes`); ``(None, None)`` when the LP has no
    optimum. It decides nothing: the caller checks both exactly, and asks Z3 when neither
    proves anything."""
    import highspy
    import numpy as np

    free = [i for i, (lo, hi) in enumerate(zip(los, his, strict=True)) if lo < hi]
    if not free or not len(R):
        return None, None
    A, b = R.dense()
    h0 = len(head)
    z = np.array([float(v) for v in head] + [float(v if v is not None else lo)
                                             for v, lo in zip(picks, los, strict=True)])
    cols = np.array([h0 + i for i in free])
    rest = np.ones(len(z), bool)
    rest[cols] = False
    c0 = A[:, rest] @ z[rest] + b - float(threshold)  # rho_i = A_free w + c0_i (+ threshold)
    k, m = len(free), A.shape[0]
    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    inf = highspy.kHighsInf
    h.addVars(k + 1, np.array([float(los[i]) for i in free] + [-inf]),
              np.array([float(his[i]) for i in free] + [1.0]))
    M = np.hstack([-A[:, cols], np.ones((m, 1))])  # s - A_free w <= c0
    nz = M != 0
    starts = np.concatenate([[0], np.cumsum(nz.sum(axis=1))[:-1]]).astype(np.int32)
    idx = np.nonzero(nz)[1].astype(np.int32)
    h.addRows(m, np.full(m, -inf), c0, int(nz.sum()), starts, idx, M[nz])
    h.changeColCost(k, -1.0)
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return None, None
    sol = h.getSolution()
    x = sol.col_value
    w = [v if v is not None else lo for v, lo in zip(picks, los, strict=True)]
    for i, v in zip(free, x[:k], strict=True):
        w[i] = min(max(Fraction(float(v)), los[i]), his[i])
    # the rows' duals (>= 0 up to HiGHS's sign convention for a row at its upper bound):
    # the multipliers of a Farkas certificate when the margin is negative
    y = np.abs(np.asarray(sol.row_dual, float)) if x[k] < 0 else None
    return w, y


def admits_ball(problem, assumption: Formula | None, radius, *, free_from: int = 0,
                timeout_s: float | None = None) -> bool:
    """True when some infinity-norm ball of radius ``radius`` (exact, > 0) of the free
    disturbances (steps ``>= free_from`` not fixed by ``problem.step_bounds``) lies in their
    sets and meets ``assumption`` on the run from ``problem.x0`` (module docstring); ``True``
    without an assumption. Each free disturbance set must be an interval (a finite set holds
    no ball: ``False``). Exact: witness centres evaluated exactly (:func:`_witnesses`; for a
    conjunctive assumption in integer rows, with an LP's centre as one more candidate and
    its duals as an exact Farkas refutation, :func:`_fast_witness`, ~0.1 ms), then Z3
    (:func:`synth.exact.satisfiable` on the tightened formula) when neither decides. The
    answer is the same on either path: a witness and a refutation are proofs, and Z3 decides
    the same question exactly.

    Proof of soundness: let ``L`` be :func:`env_lipschitz` and ``w*`` a centre with every free
    coordinate in ``[lo + r, hi - r]`` and ``rho(assumption, w*) >= r L`` (``> r L`` when a
    predicate is strict). For ``|w - w*|_inf <= r`` every coordinate is in ``[lo, hi]``, and
    each predicate instance moves by at most its gradient's 1-norm in the free disturbances
    times ``r``, at most ``L r``; min and max inherit the bound, so ``rho(assumption, w) >= 0``
    (``> 0``): the assumption holds on the whole ball."""
    from .exact import satisfiable

    if assumption is None:
        return True
    r = Fraction(radius)
    L = _known(_lipschitz, assumption, problem.system, problem.horizon, free_from)
    shrunk, memo = {}, {}  # memo: one shrinking per set object (most steps share one)
    for n, t in _free_disturbances(problem):
        if t < free_from:
            continue
        s = problem.set_at(n, t)
        got = memo.get(id(s))
        if got is None:
            if not isinstance(s, Box) or s.hi - s.lo < 2 * r:
                return False
            got = memo[id(s)] = (s.lo + r, s.hi - r)
        shrunk[(n, t)] = got
    strict = _known(_strict_of, assumption, problem.system)
    fast = _fast_witness(problem, assumption, r * L, strict, shrunk, {})
    if fast is not None:
        return fast  # an exact witness centre (the common case), or an exact refutation
    steps = dict(problem.step_bounds)
    steps.update((k, Box(lo, hi)) for k, (lo, hi) in shrunk.items())
    if _witness(problem, assumption, r * L, strict, steps, {}):
        return True
    centre = tighten(assumption, r * L, strict=strict)
    return satisfiable(problem.replace(step_bounds=steps), _any_controls(problem), centre,
                       timeout_s=timeout_s)


def admits_prefix(problem, assumption: Formula | None, fixed: dict, *, tol=0,
                  timeout_s: float | None = None) -> bool:
    """True when some disturbance sequence in the sets, with the value at each step of
    ``fixed[(name, t)]`` (exact) -- or within ``tol`` of it (exact, ``>= 0``) -- meets
    ``assumption`` on the run from ``problem.x0``: the executed disturbances were admitted by
    the assumption (``tol`` absorbs the noise of a disturbance read from float states).
    ``True`` without an assumption; ``False`` when a value is farther than ``tol`` from its
    set. Exact: the values themselves tried first (with the :func:`_witnesses`
    continuations, and for a conjunctive assumption an LP's centre and an exact Farkas
    refutation: :func:`_fast_witness`), then Z3."""
    from .exact import satisfiable

    if assumption is None:
        return True
    tol = Fraction(tol)
    steps = dict(problem.step_bounds)
    for (n, t), v in fixed.items():
        v = Fraction(v)
        s = problem.set_at(n, t)
        if not isinstance(s, Box):
            if not s.contains(v):
                return False
            steps[(n, t)] = Box(v, v)
            continue
        lo, hi = max(s.lo, v - tol), min(s.hi, v + tol)
        if lo > hi:
            return False
        steps[(n, t)] = Box(lo, hi)
        fixed = {**fixed, (n, t): min(max(v, lo), hi)}
    strict = _known(_strict_of, assumption, problem.system)
    # Z3 is asked whether the assumption holds: each predicate as written (strict=None)
    fast = _fast_witness(problem, assumption, Fraction(0), None,
                         {k: (steps[k].lo, steps[k].hi) for k in fixed}, fixed)
    if fast is not None:
        return fast
    if _witness(problem, assumption, Fraction(0), strict, {}, fixed):
        return True
    return satisfiable(problem.replace(step_bounds=steps), _any_controls(problem), assumption,
                       timeout_s=timeout_s)
