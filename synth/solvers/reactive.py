"""The reactive synthesizer of the paper's Sec. 4: a causal decision tree built by walking the
game graph D (:mod:`synth.games`) stage by stage, each stage's games answered by the open-loop
solvers (:mod:`synth.solvers.open_loop`), the tree checked exactly
(:func:`synth.oracles.verify_tree`) before it is returned.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import z3

from ..arena import Budget
from ..clock import ticker
from ..errors import InputError, InputTypeError, InternalError, SolverTimeout
from ..games import Game, dominant, exists_u, forall_w, k_reactive
from ..lipschitz import predicate_gradient
from ..oracles import verify_dominant, verify_tree
from ..problem import Problem
from ..results import METHODS, GameKind, Method, SolveOptions, Stop, SynthResult, Verdict
from ..smt import at_least, holds, in_set, q, symbolic_trace, value_of
from ..stl import read_times
from ..systems import Box, Choices
from ..trees import Branch, DecisionTree
from .eps_cegis import EpsCegisOptions
from .memoryless import MemorylessOptions
from .open_loop import margin_and_budget, solve_open_loop

CELL_MODES = ("complete", "paper")
# Iterative deepening tries at most 1, 2, .., MAX_DEEPENING_LEVEL bisections per cell, then
# runs without a limit (the complete search).
MAX_DEEPENING_LEVEL = 12


@dataclass(frozen=True, kw_only=True)
class ReactiveOptions:
    """The tuning of the reactive solver (see :func:`solve_reactive`).

    cells : {"complete", "paper"}
        Smallest cell widths: split the margin so a "none" is complete for eps (default), or
        the paper's ``R = eps / L`` (fewer splits, weaker completeness).
    method : Method, optional
        The sub-queries' method (default: naive when every set is finite, else eps-cegis).
    deepen : bool
        Iterative deepening on the splitting resolution.
    reactivity : int, optional
        The tunability knob, a level of the paper's hierarchy of games (Sec. 4): the number
        ``k`` of revealed stages, i.e. the game :func:`synth.games.k_reactive`
        ``∃u0 ∀w0 .. ∃u_{k-1} ∀w_{k-1} ∃u_k .. ∃u_{H-1} ∀w_k .. ∀w_{H-1}``: ``u_j`` may depend
        on ``w_0..w_{j-1}`` for ``j <= k``, and the stages ``>= k`` are one dominant
        (open-loop) query from there. ``0`` is the open loop (the dominant game only), ``H -
        1`` and ``None`` (default) are fully causal (the walk of D unrestricted). The returned
        tree branches only at depths ``< k`` (a chain below depth ``k``), and a "none" is
        relative to the level: no strategy of the game with ``k`` reveals (more reactivity
        may still win). Must be ``<= H - 1`` (checked by :func:`solve_reactive`).
    """

    cells: str = "complete"
    method: Method | None = None
    deepen: bool = True
    reactivity: int | None = None

    def __post_init__(self) -> None:
        if self.cells not in CELL_MODES:
            raise InputError(f"cells must be 'complete' or 'paper', got {self.cells!r}")
        if self.method is not None and self.method not in METHODS:
            raise InputError(f"unknown method {self.method!r}; expected one of "
                             f"{', '.join(METHODS)}")
        r = self.reactivity
        if r is not None and (not isinstance(r, int) or isinstance(r, bool) or r < 0):
            raise InputError(f"reactivity must be None or an integer >= 0 (the number of "
                             f"revealed stages), got {r!r}")


@dataclass
class _Ctx:
    problem: Problem
    eps: Fraction
    m: Fraction                      # margin of every sub-query
    exact: bool                      # every set finite: Boolean oracles, exact search
    budget: Budget
    method: str
    lu: list[Fraction]               # L of rho w.r.t. the block u_k (inf-norm)
    lw: list[list[Fraction]]         # L of rho w.r.t. the single coordinate w_{k,i}
    r_u: list[Fraction | None]       # exclusion radius around a failed u_k (None: everything)
    R_w: list[list[Fraction | None]]  # smallest cell width per coordinate (None: never split)
    options: SolveOptions | None      # of every sub-query (None: the method's defaults)
    res: SynthResult
    reactivity: int = 0               # branch on w_j only for j < reactivity
    log: list[tuple[int, str, bool, str]] = field(default_factory=list)
    stages: int = 0
    level: int | None = None         # at most this many bisections per cell (None: no limit)
    blocked: bool = False            # a split was refused only because of ``level``

    def remaining(self) -> float | None:
        if self.budget.deadline is None:
            return None
        left = self.budget.deadline - time.perf_counter()
        if left <= 0:
            raise SolverTimeout("time budget exhausted")
        return left

    def sub_problem(self, fixed_u: Sequence[Sequence[Fraction]],
                    cells: Sequence[Sequence[Box | Choices]]) -> Problem:
        p = self.problem
        sb = dict(p.step_bounds)
        for t, row in enumerate(fixed_u):
            for n, v in zip(p.system.inputs, row, strict=True):
                sb[(n, t)] = Box(v, v)
        for t, cell in enumerate(cells):
            for n, s in zip(p.system.disturbances, cell, strict=True):
                sb[(n, t)] = s
        sub = p.replace(step_bounds=sb)
        sub.__dict__["lipschitz"] = p.lipschitz  # independent of the sets: reuse (cached_property)
        return sub

    def query(self, sub: Problem, game: str) -> SynthResult:
        r = solve_open_loop(sub, self.method, game, self.m, timeout_s=self.remaining(),
                            options=self.options, seed=0)
        self.res.oracle_calls += r.oracle_calls
        self.res.iterations += 1
        if r.verdict == Verdict.UNKNOWN:
            raise SolverTimeout(f"a {game} sub-query gave up: {r.reason}", stop=r.stop)
        return r


def _block_lipschitz(problem: Problem) -> tuple[list[Fraction], list[list[Fraction]]]:
    """Exact Lipschitz constants of ``rho(phi)`` w.r.t. each block ``u_k`` (inf-norm: the
    1-norm of the gradient's block, maximized over the (predicate, step) reads) and w.r.t.
    each single coordinate ``w_{k,i}`` (the largest ``|gradient entry|``)."""
    sysm, H = problem.system, problem.horizon
    nu, nw = sysm.n_u, sysm.n_w
    lu = [Fraction(0)] * H
    lw = [[Fraction(0)] * nw for _ in range(H)]
    # a read at a time, within the solve's budget (synth.clock)
    clock = ticker("computing the Lipschitz constants")
    for p, steps in read_times(problem.formula).items():
        for s in steps:
            if clock is not None:
                clock.tick()
            g = predicate_gradient(p, sysm, H, s)
            for k in range(H):
                lu[k] = max(lu[k], sum((abs(x) for x in g.g_u[k * nu:(k + 1) * nu]), Fraction(0)))
                for i in range(nw):
                    lw[k][i] = max(lw[k][i], abs(g.g_w[k * nw + i]))
    return lu, lw


def _is_finite(s) -> bool:
    return isinstance(s, Choices) or s.lo == s.hi


def solve_reactive(problem: Problem, eps=None, *, timeout_s: float | None = None,
                   options: ReactiveOptions | None = None) -> SynthResult:
    """Synthesize a causal decision tree (the paper's Sec. 4) for ``problem``.

    Verdicts: "dominant" (a chain wins: ``tree`` is a chain and ``controls`` holds it),
    "reactive" (only a branching tree was found), "none" (see *Guarantees*), "unknown" (a
    sub-query or the budget ``timeout_s`` ran out; the statistics so far are kept).

    Algorithm
    ---------
    A depth-first walk of D, one decision at a time: at stage ``k`` the past is a *prefix*,
    ``u_0..u_{k-1}`` fixed and ``w_0..w_{k-1}`` restricted to cells, i.e. the sub-problem
    ``problem.replace(step_bounds=...)``; the remaining game over ``u_k.., w_k..`` starts at
    its own ``a_0``:

    1. ``(u_k, ∃u_k ∀w_k..w_{H-1} ∃u_{k+1}..)`` -- the easier non-causal game prunes and
       proposes ``u_k``. A CEGIS loop: Z3 proposes ``u_k``; the *response game* ``∀w ∃u_{k+1}..
       phi`` with ``u_k`` fixed is answered as ``not (∃w ∀u_{k+1}.. not phi)``, an
       env-dominant open-loop query (end of the paper's Sec. 3). A dominant
       ``w*`` for the environment refutes ``u_k`` exactly; it is generalized by requiring of
       later candidates ``∃u'_{k+1}..: rho(u_<k, u_k, u', w*) >= m`` (fresh copies ``u'`` per
       counterexample), which removes at least the open box of radius ``m / L_{u_k}`` around
       the refuted candidate. No candidate left: edge PathToBot, this prefix is lost.
    2. A surviving ``u_k``: edge UpdateDom. The extensions of the dominant fragment are taken
       in one query, ``∃u_k..u_{H-1} ∀w_k..``: a dominant continuation (a *chain*) ends the
       stage (PathToCont). So dominant stretches stay chains, and at stage 0 a dominant
       controller gives verdict "dominant".
    3. Otherwise edge UpdateReact, ``reveal``: the tree branches on ``w_k`` and stage ``k+1``
       is solved per cell with ``u_k`` fixed. Cells are split adaptively: the whole set is
       tried first, a cell is bisected (finite sets: their sorted list halved, down to single
       choices) only when its sub-game fails, down to the smallest width ``R_{k,i}``. When a
       cell of the smallest size fails, the candidate ``u_k`` fails and the box of radius
       ``r_k`` around it is removed (finite inputs: the point); back to step 1.
    4. At the last stage ``H-1`` only the dominant query is left (``w_{H-1}`` is never seen).

    The knob ``options.reactivity = k`` (the paper's hierarchy: the game with ``k`` reveals,
    :func:`synth.games.k_reactive`) stops the branching at stage ``k``: from there step 4
    applies, one dominant query ``∃u_k .. ∃u_{H-1} ∀w_k ..`` under the prefix, so the tree is
    a chain below depth ``k``. ``k = 0`` asks only the first dominant query (the open loop);
    ``None`` (default) and ``H - 1`` are the unrestricted walk.

    ``_Ctx.log`` records each step as ``(k, game asked, ⟦q⟧, rule)`` with the rule of D that
    the answer applies (UpdateDom, UpdateReact, PathToCont, PathToBot; ``DominantFirst`` for
    the failed opening dominant query, which is a shortcut, not an edge of D); the counts per
    rule end ``SynthResult.reason``.

    Every sub-query uses the open-loop solvers (:mod:`synth.solvers.open_loop`) with margin
    ``m``: ``naive`` (Alg. 1, exact Boolean) when every set is finite, else ``eps-cegis``
    (Alg. 2/3, candidate memory "all").

    Cell sizes and eps-completeness
    -------------------------------
    By default (``cells="complete"``) sub-queries use ``m = eps / 2`` and each branching
    stage may lose ``eps / (4 (H - 1))`` to the removed ``u_k`` box and as much to the cells:
    ``R_{k,i} = eps / (2 (H-1) n_w L_{w_k,i})``, ``r_k = eps / (4 (H-1) L_{u_k})``;
    ``cells="paper"`` uses the paper's ``R_{k,i} = eps / L_{w_k,i}`` (fewer splits, weaker
    completeness). The margin a "none" is complete for, ``m + sum_k (L_{u_k} r_k + sum_i
    L_{w_k,i} R_{k,i} / 2)``, is reported as ``SynthResult.eps`` (``eps`` by default). Proof:
    docs/design.md, section 'Reactive cell sizes and eps-completeness'.

    Guarantees
    ----------
    * **Soundness (exact).** Every returned tree passes :func:`synth.oracles.verify_tree` (exact Z3:
      one query per leaf plus coverage of ``W`` at every node) before it is returned.
    * **"none", finite sets (exact).** All oracles are Boolean and the search exhausts every
      choice and every cell: no causal controller exists at all.
    * **"none", boxes (eps-approximate).** No causal strategy (``u_k`` any function of
      ``w_0..w_{k-1}``) has worst-case robustness ``>= SynthResult.eps`` (proof: docs/design.md,
      section 'Reactive cell sizes and eps-completeness').
    * **Termination.** Candidates at a stage are pairwise ``min(m / L_{u_k}, r_k)`` apart and
      cells have a smallest width, so each stage asks finitely many sub-queries; each
      sub-query terminates (Thm. 1). The walk of D within a stage takes at most ``2(H - k)``
      transitions (checked on the pure D in the tests); the tree's branching is what the
      splitting needs, which is not bounded by ``2H`` oracle calls.
    * The tree is causal by construction: ``u_k`` is chosen before ``w_k`` is branched on.

    ``deepen`` (default True) runs the search with at most 1, 2, .. bisections per cell and
    stage, then without a limit: a coarse tree is found without first refining hopeless cells
    down to ``R_min``; a level that fails without refusing a split is final (so the
    guarantees above are unchanged). ``options.method`` overrides the sub-query method.
    """
    options = _checked_options(options)
    eps = margin_and_budget(problem, eps, timeout_s)
    H = problem.horizon
    reactivity = H - 1 if options.reactivity is None else options.reactivity
    if reactivity > H - 1:
        raise InputError(f"reactivity must be in 0..{H - 1} (H - 1 = fully causal) for "
                         f"horizon {H}, got {reactivity}")
    exact = all(_is_finite(problem.set_at(n, t)) for t in range(H)
                for n in (*problem.system.inputs, *problem.system.disturbances))
    method = options.method
    if method is None:
        method = "naive" if exact else "eps-cegis"
    budget = Budget(timeout_s)
    res = SynthResult(verdict=Verdict.UNKNOWN, method=f"reactive/{method}", game="reactive")
    with budget.guard():  # the encodings (and the Lipschitz reads) stop at the deadline
        try:
            res.lipschitz = float(problem.lipschitz.L_w)
            lu, lw = _block_lipschitz(problem)
        except SolverTimeout as exc:
            res.verdict, res.stop = Verdict.UNKNOWN, Stop(exc.stop)
            res.reason = f"{exc}" + (
                "" if timeout_s is None else f" (budget {timeout_s:.3g} s)")
            res.seconds = budget.elapsed()
            return res
        m, r_u, R_w, complete_for = _cell_sizes(problem, eps, options.cells, lu, lw, exact)
        res.eps = None if exact else float(complete_for)
        ctx = _Ctx(problem, eps, m, exact, budget, method, lu, lw, r_u, R_w,
                   _sub_options(method), res, reactivity=reactivity)
        try:
            tree, why = _search(ctx, options.deepen)
            if tree is None:
                _none(ctx, why, complete_for)
            else:
                _verified(ctx, tree)
        except SolverTimeout as exc:
            res.verdict, res.reason = (Verdict.UNKNOWN,
                                       f"{exc}" + ("" if timeout_s is None else
                                                   f" (budget {timeout_s:.3g} s)")
                                       + f"; {_stats(ctx)}")
            res.stop = Stop(exc.stop)
            res.tree = res.controls = res.controls_exact = None
    res.seconds = budget.elapsed()
    return res


def _checked_options(options) -> ReactiveOptions:
    options = ReactiveOptions() if options is None else options
    if not isinstance(options, ReactiveOptions):
        raise InputTypeError(f"game 'reactive' takes options of type ReactiveOptions, got "
                             f"{type(options).__name__}")
    return options


def _cell_sizes(problem: Problem, eps: Fraction, cells: str, lu, lw, exact: bool):
    """``(m, r_u, R_w, complete_for)``: the sub-queries' margin, the exclusion radius per
    stage, the smallest cell width per coordinate and the margin a "none" is complete for,
    ``m + sum_k (L_{u_k} r_k + sum_i L_{w_k,i} R_{k,i} / 2)`` (proof: docs/design.md,
    section 'Reactive cell sizes and eps-completeness')."""
    H, nw = problem.horizon, problem.system.n_w
    m, delta = (eps, Fraction(0)) if H == 1 else (eps / 2, eps / (4 * (H - 1)))
    r_u: list[Fraction | None] = []
    R_w: list[list[Fraction | None]] = []
    complete_for = m
    for k in range(H):
        r_u.append(None if lu[k] == 0 else delta / lu[k])
        row: list[Fraction | None] = []
        for i in range(nw):
            if lw[k][i] == 0:
                row.append(None)
            elif cells == "paper":
                row.append(eps / lw[k][i])
            else:
                row.append(2 * delta / (nw * lw[k][i]))
        R_w.append(row)
        if k < H - 1 and not exact:
            complete_for += delta + sum((lw[k][i] * R / 2 for i, R in enumerate(row)
                                         if R is not None), Fraction(0))
    return m, r_u, R_w, complete_for


def _sub_options(method) -> SolveOptions:
    """Every sub-query's options: candidate memory "all" (eps-cegis), no worst-case
    robustness (unused)."""
    if method == Method.EPS_CEGIS:
        return EpsCegisOptions(candidate="all", worst_case_robustness=False)
    if method == Method.MEMORYLESS:
        return MemorylessOptions(worst_case_robustness=False)
    return SolveOptions(worst_case_robustness=False)


def _search(ctx: _Ctx, deepen: bool):
    """The dominant query first, then the walk of D with iterative deepening: ``(tree or
    None, why not)``.

    The paper's order (Sec. 4 opens with "Failing to find a dominant strategy"): a winning
    open-loop controller is the chain, found without the pruning games of the walk
    (measured: car following H = 6..10, 0.1-0.3 s instead of 1.5-6 s). Deepening on the
    splitting resolution finds a coarse tree without first refining a hopeless cell down to
    R_min; a failure at a level where no split was refused is final, and the last level has
    no limit (the complete search)."""
    problem, H = ctx.problem, ctx.problem.horizon
    dom = ctx.query(problem, GameKind.DOMINANT)
    won = dom.verdict == Verdict.DOMINANT
    ctx.log.append((0, str(dominant(H)), won, "PathToCont" if won else "DominantFirst"))
    if won:
        W = [[problem.set_at(n, k) for n in problem.system.disturbances] for k in range(H)]
        return DecisionTree.chain(dom.controls_exact, W), ""
    if ctx.reactivity == 0:
        # the open loop: the dominant game is the whole level, no walk of D
        ctx.log[-1] = (0, str(dominant(H)), False, "PathToBot")
        return None, "no open-loop (dominant) controller, and reactivity 0 asks for no reveal"
    tree, why = None, ""
    level = 1 if deepen else None
    while tree is None:
        ctx.level, ctx.blocked = level, False
        tree, why = _stage(ctx, [], [], 0)
        if tree is not None or not ctx.blocked:
            break
        level = level + 1 if level < MAX_DEEPENING_LEVEL else None
    return tree, why


def _none(ctx: _Ctx, why: str, complete_for: Fraction) -> None:
    """Verdict "none" with the claim it is complete for."""
    res, H, reactivity = ctx.res, ctx.problem.horizon, ctx.reactivity
    res.verdict = Verdict.NONE
    claim = ("exactly (finite sets, Boolean oracles, exhaustive search)" if ctx.exact else
             f"for margin {float(complete_for):g}: no causal strategy has worst-case "
             f"robustness >= {float(complete_for):g}")
    if reactivity < H - 1:
        claim += (f", among the strategies with at most {reactivity} revealed stages "
                  f"(the game {k_reactive(H, reactivity)}; more reactivity may win)")
    res.reason = f"{why}; complete {claim}; {_stats(ctx)}"


def _verified(ctx: _Ctx, tree: DecisionTree) -> None:
    """The tree checked exactly (:func:`synth.oracles.verify_tree`) and returned: verdict
    "dominant" for a chain (re-verified as controls), else "reactive"; "unknown" when the
    check runs out of time."""
    problem, res, budget = ctx.problem, ctx.res, ctx.budget
    why_not: list[str] = []
    if not verify_tree(tree, problem, timeout_ms=budget.ms_left(), reason=why_not):
        if budget.expired():
            res.verdict, res.stop = Verdict.UNKNOWN, Stop.TIME
            res.reason = "time budget exhausted while verifying the tree"
            return
        raise InternalError(f"a synthesized tree failed verification: {why_not}")
    res.tree = tree
    if tree.is_chain():
        res.verdict = Verdict.DOMINANT
        res.controls_exact = tree.chain_controls()
        if not verify_dominant(problem, res.controls_exact, "u", timeout_ms=budget.ms_left()):
            raise InternalError("a dominant chain failed its exact re-verification")
        res.controls = np.array([[float(v) for v in row] for row in res.controls_exact],
                                float).reshape(problem.horizon, problem.n_u)
    else:
        res.verdict = Verdict.REACTIVE
    res.reason = (f"causal decision tree with {tree.size} nodes, {tree.leaves} leaves, verified "
                  f"exactly; {_stats(ctx)}")


def _stats(ctx: _Ctx) -> str:
    rules: dict[str, int] = {}
    for _k, _g, _lab, rule in ctx.log:
        rules[rule] = rules.get(rule, 0) + 1
    steps = ", ".join(f"{r} {n}" for r, n in rules.items())
    knob = ("" if ctx.reactivity >= ctx.problem.horizon - 1 else
            f", reactivity {ctx.reactivity} of {ctx.problem.horizon - 1}")
    return (f"{ctx.stages} stage sub-games, {len(ctx.res.counterexamples)} pruning "
            f"counterexamples; rules applied: {steps or 'none'}{knob}")


def _rest_dominant(k: int, H: int) -> str:
    """The dominant game of the stages ``k..H-1``: ``∃u_k .. ∃u_{H-1} ∀w_k .. ∀w_{H-1}``."""
    return str(Game(tuple(exists_u(t) for t in range(k, H))
                    + tuple(forall_w(t) for t in range(k, H))))


def _rest_a0(k: int, H: int) -> str:
    """The ``a_0`` game of the stages ``k..H-1``: ``∃u_k ∀w_k .. ∀w_{H-1} ∃u_{k+1} ..``."""
    return str(Game((exists_u(k),) + tuple(forall_w(t) for t in range(k, H))
                    + tuple(exists_u(t) for t in range(k + 1, H))))


def _stage(ctx: _Ctx, fixed_u: list, cells: list, k: int):
    """Solve the remaining game from stage ``k`` under the prefix; (tree or None, reason)."""
    p = ctx.problem
    H, sysm = p.horizon, p.system
    ctx.stages += 1
    sub = ctx.sub_problem(fixed_u, cells)
    if k == H - 1 or k >= ctx.reactivity:
        return _last_stage(ctx, sub, k)
    u_sets = [p.set_at(n, k) for n in sysm.inputs]
    u_vars = [z3.Real(f"s{ctx.stages}_u{k}_{n}") for n in sysm.inputs]
    cand = z3.Solver()
    cand.add(*in_set(u_vars, u_sets))
    n_cex = 0
    dominant_checked = False
    while True:
        a = _candidate(ctx, cand, u_vars, k)
        if a is None:
            ctx.log.append((k, _rest_a0(k, H), False, "PathToBot"))
            return None, (f"no u{k} survives the non-causal game ∃u{k} ∀w ∃u{k + 1}.. and the "
                          f"branching search (stage {k})" if k else
                          "no u0 survives the non-causal game ∃u0 ∀w0.. ∃u1.. and the "
                          "branching search")
        # the response game with u_k = a fixed: ∀w ∃u_{k+1}.. phi, via env-dominant "none"
        env = ctx.query(ctx.sub_problem([*fixed_u, a], cells), GameKind.ENV_DOMINANT)
        if env.verdict == Verdict.DOMINANT:
            n_cex += 1
            _generalize(ctx, cand, fixed_u, u_vars, env.controls_exact, k, n_cex)
            continue
        ctx.log.append((k, _rest_a0(k, H), True, "UpdateDom"))
        if not dominant_checked:
            dominant_checked = True
            d = ctx.query(sub, GameKind.DOMINANT)
            if d.verdict == Verdict.DOMINANT:
                ctx.log.append((k, _rest_dominant(k, H), True, "PathToCont"))
                W = [[p.set_at(n, t) for n in sysm.disturbances] for t in range(H)]
                return DecisionTree.chain(d.controls_exact[k:], W[k:]), ""
            ctx.log.append((k, _rest_dominant(k, H), False, "UpdateReact"))
        branches = _branch(ctx, [*fixed_u, a], cells, k)
        if branches is not None:
            return DecisionTree(a, tuple(branches)), ""
        # the candidate failed on a smallest cell: remove it (finite: the point) and go on
        cand.add(_outside(u_vars, u_sets, a, ctx.r_u[k]))


def _last_stage(ctx: _Ctx, sub: Problem, k: int):
    """The last stage (``w_{H-1}`` is never seen), or the knob: no reveal from stage ``k``
    on, the rest is one dominant query (a causal game: ⟦q⟧ true is PathToCont, false
    PathToBot)."""
    p, H = ctx.problem, ctx.problem.horizon
    r = ctx.query(sub, GameKind.DOMINANT)
    won = r.verdict == Verdict.DOMINANT
    ctx.log.append((k, _rest_dominant(k, H), won, "PathToCont" if won else "PathToBot"))
    if won:
        W = [[p.set_at(n, t) for n in p.system.disturbances] for t in range(H)]
        return DecisionTree.chain(r.controls_exact[k:], W[k:]), ""
    if k == H - 1:
        return None, f"no u{k} wins the last step under the prefix"
    return None, (f"no open-loop continuation u{k}..u{H - 1} under the prefix, and "
                  f"reactivity {ctx.reactivity} reveals no w_j with j >= {ctx.reactivity}")


def _candidate(ctx: _Ctx, cand, u_vars, k: int) -> tuple[Fraction, ...] | None:
    """The next candidate ``u_k`` (one oracle call), or None when none is left."""
    ctx.remaining()
    ms = ctx.budget.ms_left()
    if ms is not None:
        cand.set("timeout", ms)
    ctx.res.oracle_calls += 1
    r = cand.check()
    if r == z3.unknown:
        raise SolverTimeout.from_z3(f"candidate query gave up: {cand.reason_unknown()}",
                                    cand.reason_unknown())
    if r == z3.unsat:
        return None
    mdl = cand.model()
    return tuple(value_of(mdl, v) for v in u_vars)


def _generalize(ctx: _Ctx, cand, fixed_u, u_vars, w_star, k: int, n_cex: int) -> None:
    """A dominant ``w*`` of the environment refutes the candidate: later candidates must
    have a continuation (fresh copies ``u'`` of ``u_{k+1}..``) that wins against ``w*`` with
    margin ``m``, which removes at least the open box of radius ``m / L_{u_k}`` around it."""
    p = ctx.problem
    H, sysm = p.horizon, p.system
    ctx.res.counterexamples.append(np.array([[float(x) for x in row] for row in w_star]))
    later = [[p.set_at(n, t) for n in sysm.inputs] for t in range(k + 1, H)]
    copies = [[z3.Real(f"s{ctx.stages}_c{n_cex}_u{t}_{n}") for n in sysm.inputs]
              for t in range(k + 1, H)]
    for row, sets in zip(copies, later, strict=True):
        cand.add(*in_set(row, sets))
    U = [list(r_) for r_ in fixed_u] + [u_vars] + copies
    tr = symbolic_trace(sysm, list(p.x0), U, [list(r_) for r_ in w_star])
    cand.add(holds(p.formula, tr) if ctx.exact else at_least(p.formula, tr, ctx.m))


def _branch(ctx: _Ctx, fixed_u: list, cells: list, k: int):
    """Branches on ``w_k`` covering ``W_k`` with a subtree each, or None."""
    p = ctx.problem
    W_k = tuple(p.set_at(n, k) for n in p.system.disturbances)
    todo = [(W_k, 0)]
    done = []
    while todo:
        C, depth = todo.pop(0)
        child, _ = _stage(ctx, fixed_u, [*cells, C], k + 1)
        if child is not None:
            done.append(Branch(tuple(s.lo for s in C), tuple(s.hi for s in C), child))
            continue
        parts = _split(C, ctx.R_w[k])
        if parts is None:
            return None
        if ctx.level is not None and depth >= ctx.level:
            ctx.blocked = True
            return None
        todo[0:0] = [(c, depth + 1) for c in parts]
    done.sort(key=lambda b: b.lo)
    return done


def _split(C: tuple, R: Sequence[Fraction | None]):
    """Bisect a cell: a finite coordinate with several values first (its sorted list halved),
    else the box coordinate widest relative to its smallest width ``R_i``; None when no
    coordinate may be split further."""
    for i, s in enumerate(C):
        if isinstance(s, Choices) and len(s.values) > 1:
            h = len(s.values) // 2
            return [C[:i] + (Choices(s.values[:h]),) + C[i + 1:],
                    C[:i] + (Choices(s.values[h:]),) + C[i + 1:]]
    best, ratio = None, Fraction(1)
    for i, s in enumerate(C):
        if isinstance(s, Box) and R[i] is not None and s.width > R[i]:
            r = s.width / R[i]
            if r > ratio:
                best, ratio = i, r
    if best is None:
        return None
    s = C[best]
    mid = (s.lo + s.hi) / 2
    return [C[:best] + (Box(s.lo, mid),) + C[best + 1:],
            C[:best] + (Box(mid, s.hi),) + C[best + 1:]]


def _outside(vars_, sets, a, radius: Fraction | None):
    """Not in the open inf-norm box of ``radius`` around ``a`` (finite or fixed coordinates:
    not equal to ``a``; ``radius`` None: nothing is left)."""
    lits = []
    for v, s, c in zip(vars_, sets, a, strict=True):
        if _is_finite(s):
            lits.append(v != q(c))
        elif radius is None:
            continue
        else:
            lits.extend([v <= q(c - radius), v >= q(c + radius)])
    if radius is None and not all(_is_finite(s) for s in sets):
        return z3.BoolVal(False)
    return z3.Or(lits) if lits else z3.BoolVal(False)


__all__ = ["ReactiveOptions", "solve_reactive"]
