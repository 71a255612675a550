"""The open-loop games ("dominant": ``exists u forall w: phi``; "env-dominant": ``exists w
forall u: not phi``, the players swapped as at the end of the paper's Sec. 3): run one of the
four algorithms on the arena, then re-verify a dominant answer exactly and fill in its
statistics. :func:`synth.solve` dispatches here; the reactive solver asks its sub-games here.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from ..arena import Arena, Budget
from ..errors import InputTypeError, InternalError, SolverTimeout, SynthError
from ..oracles import WORST_CASE_TIMEOUT_MS, verify_dominant, worst_case
from ..problem import Problem
from ..results import GameKind, Method, SolveOptions, Stop, SynthResult, Verdict
from ..stl import to_fraction
from .eps_cegis import EpsCegisOptions, solve_eps_cegis
from .memoryless import MemorylessOptions, solve_memoryless
from .naive import solve_naive
from .z3_direct import solve_z3_direct

# The margin when neither the call nor the problem gives one.
DEFAULT_EPS = Fraction(1, 10)

# The options type of each method (naive and z3-direct have only the common ones).
OPTIONS: dict[Method, type[SolveOptions]] = {
    Method.EPS_CEGIS: EpsCegisOptions,
    Method.NAIVE: SolveOptions,
    Method.MEMORYLESS: MemorylessOptions,
    Method.Z3_DIRECT: SolveOptions,
}


def options_for(method: Method, options: SolveOptions | None) -> SolveOptions:
    """``options``, or the method's defaults; a wrong options type is an error."""
    kind = OPTIONS[Method(method)]
    if options is None:
        return kind()
    if type(options) is not kind:
        raise InputTypeError(f"method {str(method)!r} takes options of type {kind.__name__}, "
                             f"got {type(options).__name__}")
    return options


def solve_open_loop(problem: Problem, method: Method, game: GameKind, eps, *,
                    timeout_s: float | None, options: SolveOptions | None,
                    seed: int) -> SynthResult:
    """One open-loop game solved by ``method`` (arguments as :func:`synth.solve`, checked)."""
    method, game = Method(method), GameKind(game)
    opts = options_for(method, options)
    explicit_eps = eps is not None
    eps_f = margin_and_budget(problem, eps, timeout_s)
    max_calls = getattr(opts, "max_calls", None)
    session = getattr(opts, "session", None)
    budget = Budget(timeout_s, max_calls)  # started before the encoding: it bounds the call
    arena = Arena(problem, "u" if game == GameKind.DOMINANT else "w", session)
    # eps is the margin a "none" is complete for: eps-cegis and the eps-strengthened z3-direct
    # have one; naive, memoryless and plain z3-direct decide the exact Boolean question.
    has_eps = method == Method.EPS_CEGIS or (method == Method.Z3_DIRECT and explicit_eps)
    res = SynthResult(verdict=Verdict.UNKNOWN, method=method, game=game,
                      eps=float(eps_f) if has_eps else None, lipschitz=arena.L)
    try:
        if method == Method.EPS_CEGIS:
            solve_eps_cegis(arena, eps_f, budget, res, opts, seed)
        elif method == Method.NAIVE:
            solve_naive(arena, budget, res, seed=seed)
        elif method == Method.MEMORYLESS:
            solve_memoryless(arena, budget, res, opts, seed=seed)
        else:
            solve_z3_direct(arena, eps_f if explicit_eps else None, budget, res)
    except SolverTimeout as exc:
        res.verdict, res.stop = Verdict.UNKNOWN, Stop(exc.stop)
        res.reason = f"solver gave up: {exc} (budget {timeout_s} s)"
        res.controls = res.controls_exact = res.float_certified = None
    if res.verdict == Verdict.DOMINANT:
        try:
            _finish_dominant(arena, res, budget, opts.worst_case_robustness, opts.reverify)
        except SolverTimeout as exc:
            res.verdict, res.stop = Verdict.UNKNOWN, Stop(exc.stop)
            res.reason = f"found a controller but its re-verification ran out of time: {exc}"
            res.controls = res.controls_exact = res.float_certified = None
    res.seconds = budget.elapsed()
    return res


def margin_and_budget(problem: Problem, eps, timeout_s) -> Fraction:
    """The eps a solve works with (the argument, else the problem's, else
    :data:`DEFAULT_EPS`), checked together with the time budget: both must be > 0."""
    if eps is None:
        eps = problem.eps if problem.eps is not None else DEFAULT_EPS
    eps_f = to_fraction(eps)
    if eps_f <= 0:
        raise SynthError(f"eps must be > 0, got {eps}")
    if timeout_s is not None and timeout_s <= 0:
        raise SynthError(f"timeout must be > 0 seconds, got {timeout_s}")
    return eps_f


def _finish_dominant(arena: Arena, res: SynthResult, budget: Budget, want_wc: bool,
                     reverify: bool = True) -> None:
    """Re-verify the controller exactly with a fresh solver, then fill in its statistics."""
    H = arena.problem.horizon
    flat = [c for row in res.controls_exact for c in row]
    if reverify:
        ok = verify_dominant(arena.problem, res.controls_exact, arena.controller,
                             timeout_ms=budget.ms_left(), session=arena.session)
        if not ok:
            raise InternalError("a controller failed its exact re-verification")
    res.controls = np.array([float(c) for c in flat], float).reshape(H, arena.n_ctrl)
    if reverify:  # a caller that skips the re-check certifies what it executes itself
        res.float_certified = _certify_floats(arena, res, budget)
    if want_wc:
        res.robustness = worst_case(arena, flat,
                                    timeout_ms=budget.ms_left() or WORST_CASE_TIMEOUT_MS)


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


__all__ = ["DEFAULT_EPS", "OPTIONS", "margin_and_budget", "options_for", "solve_open_loop"]
