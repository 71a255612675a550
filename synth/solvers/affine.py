"""Compact causal strategies (issue 11): affine laws of the disturbances already seen, ``u_k =
v_k + K_k . (w_0 .. w_{k-1})`` (the class ``A``; a constant node is the paper's open-loop
controller, Sec. 4), and trees of such laws of a fixed depth (the class ``T_d``,
:mod:`synth.solvers.affine_tree`), synthesized with the paper's eps-complete CEGIS (Alg. 2
with Alg. 3's boxes) in the parameter space theta.

For fixed counterexamples ``w*`` the candidate query ``rho(phi, u(theta, w*), w*) >= eps``
for every stored ``w*`` and ``u(theta, w) in U`` for every ``w`` is linear in theta; for fixed
theta the verifier "exists ``w``: not phi" is linear in ``w`` (one query per path of a tree).
A refuted candidate is the centre of Alg. 3's box of radius ``eps / L_theta`` (Lemma 2) that
its guard already excludes. Proofs: docs/design.md, sections 'The affine class and its
normalization', "The affine search: Alg. 2 with Alg. 3's boxes in theta-space", 'Lipschitz
bound in theta', "Theta's set, the packing number and the oracle-call bound" and 'What the
affine search guarantees'.

Guarantees: every returned strategy passed the independent exact check
(:func:`synth.exact.verify_affine`, :func:`synth.exact.verify_affine_tree`; Thm.
"Soundness"); "none" means no strategy of the class (``A``, or ``T_d`` with its fixed
partition) has worst-case robustness ``>= eps`` (Lemma 2, Thm. "eps-Completeness"; nothing is
claimed about other causal strategies); at most ``oracle_call_bound`` oracle calls (Lemma 1,
Thm. 1). Verdicts: "dominant" (``K = 0`` suffices), "reactive" (``open_loop_excluded`` True
when the open-loop stage proved that no plan has margin eps), "none", "unknown" (a budget ran
out; ``stop`` says which).

Optimality (optimal eps-CEGIS in theta, issue 18): with an objective ``J``
(:mod:`synth.objective`, evaluated along the nominal disturbances, where the nominal inputs
``v_k + K_k . w_nom`` are linear in theta) the candidate query is Z3's ``Optimize``
minimizing ``J`` over the same guards and ``u in U`` constraints, the margin heuristics off
(it must return its minimizer), and winning hints are only incumbents, returned when the
query is unsat or its optimum is no cheaper. A returned strategy then has ``J(theta) <=
OPT_eps``, the least cost of a strategy of the class (``A``, or ``T_d``) with worst-case
robustness ``>= eps``; "none" stays eps-complete (Lemma 2) and the oracle-call bound holds
(Lemma 1, Thm. 1; a hint adds one exact check and its verifier's queries). At depth 0 the
LP fast path (``lp=True``) returns :func:`synth.linear.robust_affine`'s optimum if it passes
the exact check: cost ``<= OPT_eps`` up to HiGHS's tolerance. ``SynthResult.objective`` is the
exact cost. Proofs: docs/design.md, sections "Optimal eps-CEGIS in theta: affine strategies
and trees" and "The robust affine LP".

Heuristics that keep the guarantees (every model they return satisfies the candidate query):

* candidates (``candidate="probe"``, default): from the third round on, up to ``_PROBES``
  more queries double, then bisect, the margin of a model; ``"margin"`` asks Z3's Optimize
  for the largest margin (fewer rounds, ~10x dearer queries); ``"any"`` takes the first model;
* the verifier asks :func:`synth.exact` first, then vertices of W (small numbers keep later
  queries cheap), up to ``batch`` per round, and all of W only if no vertex refutes;
* the first counterexamples (no oracle call): a seeded random point of W, its two corners and
  the one-step impulses, the usual worst cases of linear dynamics;
* stages: the affine stage first; when its winner has a gain, the open-loop stage (the same
  solver under the assumption ``K = 0``, one ``v`` per step, so every guard is reused) decides
  whether a plan of margin eps exists and replaces the strategy by it if so.

:func:`synth.solvers.nested.nested_query` is the baseline (Z3's nested-quantifier query).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import z3

from ..arena import Budget
from ..errors import InputError, InputTypeError, InternalError, SolverTimeout
from ..problem import Problem
from ..results import Stop, SynthResult, Verdict
from ..smt import CACHED, model_value, symbolic_trace
from ..stl import to_fraction
from ..systems import Choices
from ..validate import check_options_seq
from .affine_guard import guard
from .affine_result import AffineStrategy
from .affine_tree import AffineEncoder, Counterexample
from .open_loop import DEFAULT_EPS

__all__ = ["MAX_DEPTH", "AffineOptions", "AffineStrategy", "check_depth", "solve_affine",
           "solve_affine_game", "solve_affine_tree"]

MAX_DEPTH = 6  # at most 2**6 = 64 paths: the verifier and the tree grow as 2**depth
CANDIDATES = ("margin", "probe", "any")
_PROBES = 2
_PROBE_FROM = 2  # probing starts at this round (0-based)
_MARGIN_CAP = Fraction(10**6)


# --------------------------------------------------------------------------- entry points


def solve_affine(problem: Problem, eps=None, *, timeout_s: float | None = None,
                 max_calls: int | None = None, seed: int = 0,
                 candidate: str = "probe", batch: int = 1,
                 open_loop_stage: bool = True, hints: Sequence = (),
                 lp: bool = True) -> AffineStrategy:
    """Synthesize an affine causal strategy ``u_k = v_k + K_k . w_<k`` for ``problem`` with
    eps-complete CEGIS in theta-space (Alg. 2 with Alg. 3's boxes; the module docstring says
    what is guaranteed). The depth-0 case of :func:`solve_affine_tree` (one shared loop).

    Two stages share one solver and their counterexamples: the affine class ("dominant" if
    the winner's gains are all 0), then, for a winner with a gain, open loop (``K = 0``: a
    plan found there makes the verdict "dominant", none makes it "reactive"). "none" means no
    affine causal strategy has worst-case robustness ``>= eps`` (Lemma 2). "unknown":
    ``timeout_s`` (whole call) or ``max_calls`` (oracle calls) ran out. ``seed`` picks the
    first counterexample and Z3's seed; ``candidate`` ("probe", "margin", "any") and ``batch``
    (vertex counterexamples per round) are the heuristics of the module docstring.
    ``open_loop_stage=False`` skips the second stage (a caller that only needs a winning
    strategy, such as the receding-horizon loop): a winner with a gain is then "reactive" with
    ``open_loop_excluded`` None (not asked). ``eps=None`` takes the problem's eps, else
    :data:`synth.solvers.open_loop.DEFAULT_EPS`.

    With an objective (``problem.objective``) the search is *optimal eps-CEGIS in theta*
    (module docstring, "Optimality"): the answer's nominal cost (``objective``) is no worse
    than that of any affine strategy of worst-case robustness ``>= eps``. ``hints`` are
    strategies ``(v, K)`` (the shapes of :func:`synth.exact.verify_affine`) tried first: with
    an objective a winning hint is an incumbent, returned only when no candidate is cheaper;
    without one, the first winning hint is returned. ``lp`` (objective only, depth 0) allows
    the fast path: :func:`synth.linear.robust_affine`'s LP optimum, certified exactly.
    """
    return _solve(problem, eps, 0, timeout_s, max_calls, seed, candidate, batch,
                  open_loop_stage, hints, lp)


def solve_affine_tree(problem: Problem, depth: int = 1, eps=None, *,
                      timeout_s: float | None = None, max_calls: int | None = None,
                      seed: int = 0, candidate: str = "probe", batch: int = 1,
                      open_loop_stage: bool = True, hints: Sequence = (),
                      lp: bool = True) -> AffineStrategy:
    """Synthesize a tree of affine nodes of ``depth`` bisection levels (the class ``T_d`` of
    :mod:`synth.solvers.affine_tree`) with the same eps-complete CEGIS in theta-space (Alg. 2
    with Alg. 3's boxes, Lemma 1/2, Thm. 1): theta is every node's ``(v, gain)``.

    The partition is fixed: the first ``depth`` free interval disturbance coordinates in
    time order (of steps ``0 .. H-2``: ``w_{H-1}`` is read by no input) are split at their
    midpoints. ``depth = 0`` is :func:`solve_affine`'s class (and its result, with ``v`` and
    ``K``). The result's ``tree`` is the strategy; it passed
    :func:`synth.exact.verify_affine_tree`. Verdicts: "dominant" (an open-loop plan: one
    ``v`` per step, no gain; ``v``/``K`` are set too), "reactive", "none" (no tree of ``T_d``
    has worst-case robustness ``>= eps``), "unknown".

    Raises InputError for a depth that is not an integer in ``0 .. min(MAX_DEPTH, n)``,
    ``n`` the number of splittable coordinates of ``problem``. Other arguments as in
    :func:`solve_affine` (with an objective, optimal eps-CEGIS over ``T_d``; a hint, a
    depth-0 strategy, is played by every node of its step).
    """
    return _solve(problem, eps, depth, timeout_s, max_calls, seed, candidate, batch,
                  open_loop_stage, hints, lp)


def check_depth(depth) -> int:
    """``depth`` checked against ``MAX_DEPTH``; InputError says what is wrong and what is
    expected (the problem's own cap, its number of splittable coordinates, is checked when
    the encoder is built)."""
    if isinstance(depth, bool) or not isinstance(depth, int):
        raise InputError(f"depth must be an integer in 0..{MAX_DEPTH} (bisection levels), got "
                         f"{depth!r}")
    if depth < 0:
        raise InputError(f"depth must be >= 0 (0: one affine node per step), got {depth}")
    if depth > MAX_DEPTH:
        raise InputError(f"depth {depth} is too large: at most {MAX_DEPTH} bisection levels "
                         f"(2**{MAX_DEPTH} = {2 ** MAX_DEPTH} paths) are supported")
    return depth


@dataclass(frozen=True, kw_only=True)
class AffineOptions:
    """The tuning of ``synth.solve(game="affine")`` (:func:`solve_affine_game`).

    depth : int
        Bisection levels of the tree of affine nodes, ``0 .. MAX_DEPTH`` (0: the affine causal
        strategies of :func:`solve_affine`); also at most the problem's splittable
        coordinates (checked by the solve).
    candidate : {"probe", "margin", "any"}
        The candidate heuristic (module docstring); none changes what is guaranteed.
    batch : int
        Vertex counterexamples per round (>= 1).
    max_calls : int, optional
        Oracle-call budget (verdict "unknown" when it runs out).
    hints : sequence of (v, K)
        Strategies tried first (with an objective: incumbents; :func:`solve_affine`).
    lp : bool
        With an objective at depth 0, allow the LP fast path (:func:`solve_affine`).
    """

    depth: int = 0
    candidate: str = "probe"
    batch: int = 1
    max_calls: int | None = None
    hints: Sequence = ()
    lp: bool = True

    def __post_init__(self) -> None:
        check_options_seq("hints", self.hints)
        check_depth(self.depth)
        _check_heuristics(self.candidate, self.batch)
        _check_max_calls(self.max_calls)


def solve_affine_game(problem: Problem, eps=None, *, timeout_s: float | None = None,
                      options: AffineOptions | None = None, seed: int = 0) -> SynthResult:
    """``synth.solve(problem, game="affine", options=AffineOptions(depth=d))``:
    :func:`solve_affine_tree` as a :class:`~synth.results.SynthResult` like the other games
    (:meth:`AffineStrategy.result`).

    ``tree`` is the strategy (a :class:`~synth.trees.DecisionTree` whose nodes carry
    ``gain``; a chain for "dominant", when ``controls_exact``/``controls`` hold the plan and
    ``float_certified`` says whether the float plan wins too), checked exactly by
    :func:`synth.exact.verify_affine_tree` (Thm. "Soundness"); "none" is eps-complete
    relative to the class ``T_d`` (Lemma 2, Thm. "eps-Completeness"); ``oracle_call_bound``
    is Thm. 1's bound for this class; ``lipschitz`` is ``L_theta``. ``counterexamples`` are
    the refuting disturbance sequences found (``H x n_w`` arrays).
    """
    options = AffineOptions() if options is None else options
    if not isinstance(options, AffineOptions):
        raise InputTypeError(f"game 'affine' takes options of type AffineOptions, got "
                             f"{type(options).__name__}")
    r = solve_affine_tree(problem, options.depth, eps, timeout_s=timeout_s,
                          max_calls=options.max_calls, seed=seed,
                          candidate=options.candidate, batch=options.batch,
                          hints=options.hints, lp=options.lp)
    if r.controls_exact is not None:
        r.float_certified = _float_certified(problem, r, timeout_s)
    return r.result()


def _float_certified(problem: Problem, r: AffineStrategy, timeout_s) -> bool | None:
    """Does the float plan ``r.controls`` win too (None: its check ran out of time)?"""
    from ..exact import verify

    if all(Fraction(float(x)) == x for row in r.controls_exact for x in row):
        return True
    try:
        return verify(problem, r.controls, timeout_s=timeout_s)
    except SolverTimeout:
        return None


# --------------------------------------------------------------------------- arguments


def _check_args(problem, eps, timeout_s, max_calls, candidate, batch) -> Fraction:
    """The exact margin (the argument, else the problem's, else DEFAULT_EPS), every other
    argument checked; InputError says which is wrong."""
    if not isinstance(problem, Problem):
        raise InputError(f"problem must be a synth.Problem, got {type(problem).__name__}")
    if eps is None:
        eps = problem.eps if problem.eps is not None else DEFAULT_EPS
    eps_f = to_fraction(eps)
    if eps_f <= 0:
        raise InputError(f"eps must be > 0, got {eps}")
    if timeout_s is not None and (isinstance(timeout_s, bool) or not isinstance(
            timeout_s, (int, float)) or not math.isfinite(timeout_s) or timeout_s <= 0):
        raise InputError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
    _check_max_calls(max_calls)
    _check_heuristics(candidate, batch)
    return eps_f


def _check_max_calls(max_calls) -> None:
    if max_calls is not None and (isinstance(max_calls, bool) or not isinstance(max_calls, int)
                                  or max_calls < 1):
        raise InputError(f"max_calls must be an integer >= 1, got {max_calls!r}")


def _check_heuristics(candidate, batch) -> None:
    if candidate not in CANDIDATES:
        raise InputError(f"candidate must be 'margin', 'probe' or 'any', got {candidate!r}")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise InputError(f"batch must be an integer >= 1, got {batch!r}")


def _encoder(problem: Problem, depth: int) -> AffineEncoder:
    """The encoder of ``T_depth``; InputError when the problem has fewer splittable
    coordinates than ``depth``."""
    check_depth(depth)
    enc = AffineEncoder(problem, depth)
    n = len(enc.splittable)
    if depth > n:
        raise InputError(f"depth {depth} is too large for this problem: it has {n} splittable "
                         f"disturbance coordinate(s) (free intervals at steps 0..H-2, H = "
                         f"{enc.H}); expected depth <= {n}")
    return enc


# --------------------------------------------------------------------------- the search


def _solve(problem: Problem, eps, depth: int, timeout_s, max_calls, seed: int,
           candidate: str, batch: int, open_loop_stage: bool = True, hints: Sequence = (),
           lp: bool = True) -> AffineStrategy:
    eps = _check_args(problem, eps, timeout_s, max_calls, candidate, batch)
    enc = _encoder(problem, depth)
    objective = problem.objective
    if objective is not None:
        candidate = "any"  # the query must return its minimizer (module docstring)
    thetas = [_hint_theta(enc, h, n) for n, h in enumerate(hints)]
    fast = objective is not None and lp and depth == 0
    budget = Budget(timeout_s, max_calls)
    res = None
    with budget.guard():  # the encodings too stop at the deadline (synth.clock)
        try:
            res = _new_result(enc, eps, candidate, batch, len(thetas) + int(fast))
            if fast:
                try:
                    won = _lp_path(enc, eps, budget)
                except SolverTimeout as exc:
                    won = None
                    res.verdict, res.reason, res.stop = (Verdict.UNKNOWN, f"budget: {exc}",
                                                         Stop(exc.stop))
                    res.oracle_calls, res.seconds = budget.calls, budget.elapsed()
                    return res
                if won is not None:
                    res.oracle_calls, res.seconds = budget.calls, budget.elapsed()
                    _conclude(enc, res, won, 0, False)
                    res.objective = _cost(enc, *won)
                    res.reason = (f"objective {res.objective}: the LP optimum over the affine "
                                  f"strategies of margin eps (synth.linear.robust_affine, within "
                                  f"HiGHS's tolerance), certified exactly ({res.verdict})")
                    return res
            counter = _first_counterexamples(enc, seed)
            n_first = len(counter)
            search = _Search(enc, eps, seed, candidate, objective is not None)
            decided, found = _stages(search, counter, budget, res, batch, open_loop_stage,
                                     [t for t in thetas if t is not None])
            res.oracle_calls = budget.calls
            res.add_counterexamples([w for w, _ in counter[n_first:]])
            res.seconds = budget.elapsed()
            if decided:
                _conclude(enc, res, found, len(counter), open_loop_stage)
                if objective is not None and found is not None:
                    res.objective = _cost(enc, *found)
                    res.reason += (f"; objective {res.objective}, no more than that of any "
                                   f"{'affine strategy' if depth == 0 else 'tree of T_d'} of "
                                   f"worst-case robustness >= eps (optimal eps-CEGIS)")
            return res
        except SolverTimeout as exc:  # out of time outside the stages' own guards
            if res is None:
                res = _new_result(enc, eps, candidate, batch, len(thetas) + int(fast),
                                  lipschitz=False)
            res.verdict, res.reason, res.stop = (Verdict.UNKNOWN, f"budget: {exc}",
                                                 Stop(exc.stop))
            res.tree = res.v = res.K = res.controls = res.controls_exact = None
            res.verified = False
            res.oracle_calls, res.seconds = budget.calls, budget.elapsed()
            return res

def _nominal_w(enc: AffineEncoder) -> list[Fraction]:
    """The objective's nominal disturbances, flat in time order."""
    return [x for row in enc.problem.objective.nominal_disturbances(enc.problem) for x in row]


def _cost(enc: AffineEncoder, v, K) -> Fraction:
    """The exact nominal cost of theta (numbers): its inputs along the nominal disturbances,
    on the path whose cell holds them."""
    w = _nominal_w(enc)
    return enc.problem.objective.evaluate(enc.problem, enc.u_of(v, K, w, enc.path_of(w)))


def _hint_theta(enc: AffineEncoder, hint, n: int):
    """A hint ``(v, K)`` (the shapes of :func:`synth.exact.verify_affine`) as theta of the
    encoder's class (every node of a step plays it), exactly; gains on one-point
    disturbances fold into ``v``. ``None`` when it is not in the normalized class (a gain the
    class fixes at 0); InputError for bad shapes."""
    try:
        hv, hK = hint
        hv = [[to_fraction(x) for x in row] for row in hv]
        hK = [[[to_fraction(g) for g in r] for r in Kt] for Kt in hK]
    except (TypeError, ValueError) as exc:
        raise InputError(f"hint {n} must be a pair (v, K) of numbers: {exc}") from None
    H, n_u, n_w = enc.H, enc.n_u, enc.n_w
    if len(hv) != H or len(hK) != H or any(len(r) != n_u for r in hv) or any(
            len(Kt) != n_u or any(len(r) != t * n_w for r in Kt) for t, Kt in enumerate(hK)):
        raise InputError(f"hint {n}: expected v as {H} rows of {n_u} values and K[t] as "
                         f"{n_u} rows of t * {n_w} values")
    v, K = [], []
    for t in range(H):
        vrow = list(hv[t])
        krows = []
        for i in range(n_u):
            allowed = set(enc.gains[t][i])
            kv = {j: Fraction(0) for j in enc.gains[t][i]}
            for j, g in enumerate(hK[t][i]):
                if not g:
                    continue
                if j in allowed:
                    kv[j] = g
                elif enc.w_point[j] is not None:
                    vrow[i] += g * enc.w_point[j]
                else:
                    return None
            krows.append(kv)
        v.append({node: list(vrow) for node in enc.nodes[t]})
        K.append({node: [dict(kv) for kv in krows] for node in enc.nodes[t]})
    return v, K


def _lp_path(enc: AffineEncoder, eps: Fraction, budget: Budget):
    """The fast path with an objective: :func:`synth.linear.robust_affine`'s LP optimum as
    theta, if the exact check passes (one oracle call: :func:`synth.linear.
    certify_linear_affine`, else :func:`synth.exact.verify_affine`); else ``None``."""
    from ..linear import robust_affine

    got = robust_affine(enc.problem, eps)
    if got is None:
        return None
    from ..linear import certify_linear_affine

    theta = _hint_theta(enc, got, 0)
    if theta is None:
        return None
    if certify_linear_affine(enc.problem, *got):
        budget.take()  # the exact proof by LP duality in integers: one oracle call
        return theta
    return theta if enc._exact_check(*theta, budget) else None


def _first_counterexamples(enc: AffineEncoder, seed: int) -> list[Counterexample]:
    """:func:`initial_counterexamples` with their paths. (Its own function, so that the
    encoder is no closure variable of ``_solve``: it is then freed with the search, in the
    order Z3's later models were measured with.)"""
    return [(w, enc.path_of(w)) for w in initial_counterexamples(enc, seed)]


def _new_result(enc: AffineEncoder, eps: Fraction, candidate: str,
                batch: int, n_hints: int = 0, lipschitz: bool = True) -> AffineStrategy:
    """The result before the search: the sets' bounds and the constants of Thm. 1's bound
    (``L_theta``, the packing number ``N`` per stage, ``c N + 1`` calls per stage with ``c =
    2 + P + max(batch + n_p, 2 n_p)`` per round for ``n_p`` paths and ``P`` probes, plus
    ``1 + max(batch + n_p, 2 n_p)`` per hint, the LP's candidate counted as one). Without
    ``lipschitz`` (its computation ran out of time) only the sets' bounds."""
    H, n_w = enc.H, enc.n_w
    res = AffineStrategy(eps_exact=eps, horizon=H, n_u=enc.n_u, n_w=n_w, depth=enc.depth,
                         w_lo=tuple(tuple(s.lo for s in enc.W[t * n_w:(t + 1) * n_w])
                                    for t in range(H)),
                         w_hi=tuple(tuple(s.hi for s in enc.W[t * n_w:(t + 1) * n_w])
                                    for t in range(H)))
    if not lipschitz:
        return res
    L_u = res.lipschitz_u = enc.problem.lipschitz.L_u_exact
    stages = [True, False] if _reacts(enc) else [False]
    P = _PROBES if candidate == "probe" else 0
    n_paths = len(enc.paths)
    per_round = 2 + P + max(batch + n_paths, 2 * n_paths)
    L_by = {a: enc.lipschitz_theta(L_u, a) for a in stages}
    N_by = {a: enc.packing_number(L_by[a], eps, a) for a in stages}
    res.lipschitz_theta = L_by[stages[0]]
    res.lipschitz = float(res.lipschitz_theta)
    res.packing_number = N_by[stages[0]]
    res.oracle_call_bound = sum(per_round * N_by[a] + 1 for a in stages) + \
        n_hints * (1 + max(batch + n_paths, 2 * n_paths))
    return res


def _reacts(enc: AffineEncoder) -> bool:
    """Has the class anything but open-loop plans (a gain coordinate, or a split)?"""
    return enc.has_gains or enc.depth > 0


def _stages(search: _Search, counter: list[Counterexample], budget: Budget,
            res: AffineStrategy, batch: int, open_loop_stage: bool, hints: list = ()):
    """The affine stage, then (for a winner that reacts, when asked) the open-loop stage:
    ``(decided, winner)``, the winner ``(v, K)`` or None. A budget that runs out in the first
    stage leaves the search undecided (verdict "unknown"), in the second leaves
    ``open_loop_excluded`` None."""
    enc = search.enc
    try:
        incumbent = _try_hints(search, hints, counter, budget, res, batch)
        if incumbent is not None and not search.optimal:
            found = incumbent[0]  # without an objective the first winning hint is the answer
        else:
            found = _cegis(search, not _reacts(enc), counter, budget, res, batch, incumbent)
    except SolverTimeout as exc:
        res.verdict, res.reason, res.stop = Verdict.UNKNOWN, f"budget: {exc}", Stop(exc.stop)
        return False, None
    if found is None or enc.open_loop(*found) or not open_loop_stage:
        return True, found
    # Is reaction needed? The open-loop stage, seeded with every counterexample so far
    # (usually unsat at once); a plan it finds replaces the reactive strategy.
    try:
        plan = _cegis(search, True, counter, budget, res, batch)
    except SolverTimeout:
        res.open_loop_excluded = None
        return True, found
    res.open_loop_excluded = plan is None
    if plan is not None and search.optimal and _cost(enc, *plan) > _cost(enc, *found):
        return True, found  # a plan wins too, but the reactive winner is cheaper
    return True, (found if plan is None else plan)


def _try_hints(search: _Search, hints: list, counter: list[Counterexample], budget: Budget,
               res: AffineStrategy, batch: int):
    """The hints in order, each refuted or kept (one exact check, then its counterexamples,
    which join ``counter``): ``(theta, cost)`` of the cheapest winning one (without an
    objective, the first), or ``None``."""
    best = None
    for theta in hints:
        cost = _cost(search.enc, *theta) if search.optimal else None
        if best is not None and (not search.optimal or cost >= best[1]):
            continue
        res.iterations += 1
        ws = search.enc.refute(*theta, budget, batch)
        if not ws:
            best = (theta, cost)
        else:
            counter.extend(ws)
    return best


def _conclude(enc: AffineEncoder, res: AffineStrategy, found, n_counter: int,
              open_loop_stage: bool) -> None:
    """The verdict, the strategy and the reason of a decided search."""
    problem, depth = enc.problem, enc.depth
    what = ("affine causal strategy" if depth == 0 else
            f"tree of affine nodes of depth {depth} (splits at the midpoints of "
            f"{', '.join(_coord_name(problem, j) for j in enc.split)})")
    if found is None:
        res.verdict = Verdict.NONE
        cls = what if _reacts(enc) else ("open-loop plan (no gain coordinates: every "
                                         "disturbance before the last input is fixed)")
        res.reason = (f"the candidate query is unsat after {n_counter} counterexample(s): no "
                      f"{cls} has worst-case robustness >= eps = {res.eps_exact} (Lemma 2)")
        return
    v, K = found
    res.tree = enc.tree(v, K)
    res.verified = True  # the last round's proof is synth.exact's check (AffineEncoder.refute)
    plan = enc.open_loop(v, K)
    if plan or depth == 0:
        first = [next(iter(vt)) for vt in v]
        res.v = tuple(tuple(vt[n]) for vt, n in zip(v, first, strict=True))
        res.K = enc.dense([{(): Kt[n]} for Kt, n in zip(K, first, strict=True)])
    res.verdict = Verdict.DOMINANT if plan else Verdict.REACTIVE
    if plan:
        _conclude_plan(enc, res)
    elif res.open_loop_excluded:
        res.reason = (f"no open-loop plan has worst-case robustness >= eps; a reactive {what} "
                      f"wins")
    elif res.open_loop_excluded is False:
        res.reason = (f"a reactive {what} wins, cheaper than the best open-loop plan of margin "
                      f"eps")
    elif not open_loop_stage:
        res.reason = f"a reactive {what} wins (open-loop plans not asked: open_loop_stage=False)"
    else:
        res.reason = (f"a reactive {what} wins; the budget ran out before open-loop plans of "
                      f"margin eps were excluded")


def _conclude_plan(enc: AffineEncoder, res: AffineStrategy) -> None:
    """An open-loop plan won: the strategy is its chain (checked again for a tree, since the
    chain, not the verified tree, is returned)."""
    res.tree = res.chain()
    res.set_plan(res.v)
    if enc.depth > 0:
        from ..exact import verify_affine_tree

        if not verify_affine_tree(enc.problem, res.tree):
            raise InternalError(f"solve_affine_tree: the open-loop plan {res.v} passed as "
                                f"a tree but fails as a chain (a bug)")
    res.reason = "an open-loop plan wins (K = 0)"


def _coord_name(problem: Problem, j: int) -> str:
    n_w = problem.n_w
    return f"{problem.system.disturbances[j % n_w]}_{j // n_w}"


class _Search:
    """The candidate solver of one solve, shared by both stages: theta's variables (every
    node's ``v`` and gains), ``u in U for every w`` of each node's cell, and one guard per
    counterexample (each encoded once, on the path it refuted). The open-loop stage asks the
    same solver under the assumption "every gain 0 and one ``v`` per step", so its guards
    are the first stage's."""

    def __init__(self, enc: AffineEncoder, eps: Fraction, seed: int, candidate: str,
                 optimal: bool = False):
        self.enc, self.eps, self.candidate, self.optimal = enc, eps, candidate, optimal
        optimize = candidate == "margin" or optimal
        self.cand, self.v, self.K = enc.candidate_solver(seed, optimize)
        if optimal:  # optimal eps-CEGIS: minimize the nominal cost (candidate is "any")
            problem, w = enc.problem, _nominal_w(enc)
            cost, side = problem.objective.encode_nominal(
                problem, enc.u_of(self.v, self.K, w, enc.path_of(w)), prefix="obj")
            self.cand.add(*side)
            self.cand.minimize(cost)
        self.margin = None
        if candidate in ("margin", "probe"):
            self.margin = z3.Real("margin!")
            self.cand.add(self.margin >= CACHED.const(eps),
                          self.margin <= CACHED.const(_MARGIN_CAP))
            if optimize:
                self.cand.maximize(self.margin)
        zero = [k == 0 for Kt in self.K for rows in Kt.values() for kv in rows
                for k in kv.values()]
        for vt in self.v:
            rows = list(vt.values())
            zero += [x == y for r in rows[1:] for x, y in zip(rows[0], r, strict=True)]
        self.open_loop = z3.Bool("open-loop!")
        if zero:
            self.cand.add(z3.Implies(self.open_loop, z3.And(zero)))
        self.encoded = 0
        self.shared: dict = {}  # what the guards share (the term -margin)

    def encode(self, counter: list[Counterexample], budget: Budget | None = None) -> None:
        """One guard ``rho(phi, u(theta, w*), w*) >= margin`` (``>= eps`` without a margin
        variable, which is ``>= eps`` itself) per new counterexample, on its path. (Z3's
        models depend on the order in which terms are made and freed, and the loop's
        trajectories on those models: keep the lifetimes of ``tr`` and ``memo``.)"""
        enc, problem = self.enc, self.enc.problem
        for w, path in counter[self.encoded:]:
            if budget is not None:  # encoding many counterexamples outlasts a step's budget
                budget.check_clock(f"encoding counterexample {self.encoded + 1}")
            tr = symbolic_trace(problem.system, problem.x0, enc.u_of(self.v, self.K, w, path),
                                enc.rows(w), numbers=True, terms=CACHED)
            m = self.margin if self.margin is not None else self.eps
            memo = {k: v for k, v in self.shared.items()}  # a fresh memo per trace
            self.cand.add(guard(problem.formula, tr, m, memo))
            if "-m" in memo:
                self.shared["-m"] = memo["-m"]
            self.encoded += 1

    def theta(self, m: z3.ModelRef, open_loop: bool):
        """theta's values in the model ``m`` (every gain 0 in the open-loop stage)."""
        v = [{n: [model_value(m, x) for x in row] for n, row in vt.items()} for vt in self.v]
        K = [{n: [{j: Fraction(0) if open_loop else model_value(m, x) for j, x in kv.items()}
                  for kv in rows] for n, rows in Kt.items()} for Kt in self.K]
        return v, K


def _cegis(search: _Search, open_loop: bool, counter: list[Counterexample], budget: Budget,
           res: AffineStrategy, batch: int, incumbent=None):
    """Alg. 2 in theta-space for one stage (``open_loop``: gains fixed at 0, one ``v`` per
    step); appends the counterexamples it finds (with their paths) to ``counter`` (shared
    with the other stage) and returns ``(v, K)`` exact (per step, dicts keyed by node), or
    None when the candidate query is unsat. With an objective (``search.optimal``) each
    query returns its minimizer, and the ``incumbent`` ``(theta, cost)`` (a winning hint) is
    returned when the query is unsat or its optimum is no cheaper."""
    cand = search.cand
    assume = [search.open_loop] if open_loop else []
    while True:
        search.encode(counter, budget)
        if _cand_check(cand, budget, *assume) == z3.unsat:
            return None if incumbent is None else incumbent[0]
        m = cand.model()
        if incumbent is not None and incumbent[1] <= _cost(
                search.enc, *search.theta(m, open_loop)):
            return incumbent[0]
        if search.candidate == "probe" and res.iterations >= _PROBE_FROM:
            # only once the search needs several rounds (the first candidates often win
            # outright: probing them would be wasted)
            m = _probe(cand, search.margin, m, budget, assume)
        v, K = search.theta(m, open_loop)
        res.iterations += 1
        ws = search.enc.refute(v, K, budget, batch)
        if not ws:
            return v, K
        counter.extend(ws)


def _cand_check(cand, budget: Budget, *assumptions):
    ms = budget.take()
    cand.set("timeout", ms if ms is not None else 4294967295)
    r = cand.check(*assumptions)
    if r == z3.unknown:
        raise SolverTimeout.from_z3(f"candidate query: {cand.reason_unknown()}",
                                    cand.reason_unknown())
    return r


def _probe(cand, margin, model, budget: Budget, assume: list):
    """Raise the candidate's margin with at most ``_PROBES`` more queries (doubling, then
    bisection on sat/unsat): a cheap stand-in for maximizing it (the incremental solver is
    ~10x faster per query than Z3's Optimize here). Any model returned satisfies the
    candidate query, so the packing argument is unchanged."""
    lo = model_value(model, margin)
    hi = None
    for n in range(_PROBES):
        t = lo * 2 if hi is None else (lo + hi) / 2
        b = z3.Bool(f"probe!{budget.calls}!{n}")
        cand.add(z3.Implies(b, margin >= CACHED.const(t)))
        if _cand_check(cand, budget, b, *assume) == z3.sat:
            model, lo = cand.model(), max(t, model_value(cand.model(), margin))
        else:
            hi = t
    return model


# --------------------------------------------------------------------------- first guesses


def initial_counterexamples(enc: AffineEncoder, seed: int) -> list[list[Fraction]]:
    """The counterexamples the search starts from (no oracle call), without repeats: a
    seeded random point of ``W`` (:func:`sample`), its two :func:`corners` and the ``2 H``
    one-step :func:`impulses`. Any points of ``W`` keep the guarantees: their guards hold for
    every winning theta."""
    first: list[list[Fraction]] = []
    for w in [sample(enc, seed), *corners(enc), *impulses(enc)]:
        if w not in first:
            first.append(w)
    return first


def sample(enc: AffineEncoder, seed: int) -> list[Fraction]:
    """A seeded random point of ``W``: each coordinate at lo, mid or hi (a random choice of
    a finite set)."""
    rng = np.random.default_rng(seed)
    out = []
    for s, p in zip(enc.W, enc.w_point, strict=True):
        if p is not None:
            out.append(p)
        elif isinstance(s, Choices):
            out.append(s.values[int(rng.integers(len(s.values)))])
        else:
            out.append([s.lo, (s.lo + s.hi) / 2, s.hi][int(rng.integers(3))])
    return out


def corners(enc: AffineEncoder) -> list[list[Fraction]]:
    """The two corners of ``W``: every free coordinate at ``lo``, and at ``hi``."""
    return [[p if p is not None else getattr(s, side)
             for s, p in zip(enc.W, enc.w_point, strict=True)] for side in ("lo", "hi")]


def impulses(enc: AffineEncoder) -> list[list[Fraction]]:
    """The ``2 H`` one-step impulses: a corner with step ``t``'s disturbances at the other
    bound, for each ``t``."""
    n_w, out = enc.n_w, []
    for t in range(enc.H):
        for side, other in (("lo", "hi"), ("hi", "lo")):
            out.append([p if p is not None else getattr(s, other if j // n_w == t else side)
                        for j, (s, p) in enumerate(zip(enc.W, enc.w_point, strict=True))])
    return out
