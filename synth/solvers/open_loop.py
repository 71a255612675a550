"""The open-loop games ("dominant": ``exists u forall w: phi``; "env-dominant": ``exists w
forall u: not phi``, the players swapped as at the end of the paper's Sec. 3) under the solver
contract (:mod:`synth.solvers.base`): :class:`OpenLoopSolver` runs one algorithm on the arena,
then re-verifies a dominant answer exactly and fills in its statistics. The four algorithms
(eps-cegis, naive, memoryless, z3-direct) are registered in :mod:`synth.solvers.registry`;
:func:`synth.solve` looks them up there, and the reactive solver asks its sub-games here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from fractions import Fraction
from typing import Any

import numpy as np

from ..arena import Arena, Budget, Session
from ..errors import InternalError, SolverTimeout, SynthError
from ..oracles import WORST_CASE_TIMEOUT_MS, verify_dominant, worst_case
from ..problem import Problem
from ..results import GameKind, Method, SolveOptions, Stop, SynthResult, Verdict
from ..stl import to_fraction
from . import registry
from .base import Offer, Solver

# The margin when neither the call nor the problem gives one.
DEFAULT_EPS = Fraction(1, 10)

#: What one algorithm does on the arena: ``run(arena, eps, budget, res, options, seed)`` fills
#: in ``res`` (eps is ``None`` when the method decides the exact Boolean question).
Run = Callable[[Arena, Fraction | None, Budget, SynthResult, Any, int], None]

# Offer fields and the option names that take them (an options type takes those it has).
_OFFERED = {"hints": "hints", "warm": "warm", "max_calls": "max_calls", "cache": "session"}


class Margin(StrEnum):
    """When eps is the margin a "none" is complete for (``SynthResult.eps``)."""

    ALWAYS = "always"      # eps-cegis: the problem's or the default eps when none is given
    EXPLICIT = "explicit"  # z3-direct: the eps-strengthened question only for an explicit eps
    NEVER = "never"        # naive, memoryless: the exact Boolean question


@dataclass(frozen=True)
class OpenLoopSolver(Solver):
    """An open-loop algorithm: its name, options type, ``run`` and :class:`Margin`."""

    name: str
    options_type: type
    run: Run
    margin: Margin
    games: tuple[GameKind, ...] = (GameKind.DOMINANT, GameKind.ENV_DOMINANT)

    def solve(self, problem: Problem, game: GameKind, eps=None, *,
              timeout_s: float | None = None, options: Any = None,
              seed: int = 0) -> SynthResult:
        return solve_open_loop(problem, Method(self.name), game, eps, timeout_s=timeout_s,
                               options=options, seed=seed)

    def uses(self) -> frozenset[str]:
        have = {f.name for f in dataclasses.fields(self.options_type)}
        return frozenset(k for k, name in _OFFERED.items() if name in have)

    def options_from(self, offer: Offer) -> Any:
        kw = {_OFFERED[k]: getattr(offer, k) for k in self.uses()}
        if offer.winner_only:  # the caller checks what it executes itself
            kw.update(reverify=False, worst_case_robustness=False)
        return self.options_type(**kw)

    def cache(self, problem: Problem, previous: Any = None) -> Any:
        if "cache" not in self.uses():
            return None
        if previous is not None and previous.compatible(problem):
            return previous
        return Session(problem)


def options_for(method: Method, options: SolveOptions | None) -> SolveOptions:
    """``options``, or the method's defaults; a wrong options type is an error."""
    return _solver(method).check_options(options)


def _solver(method: Method) -> OpenLoopSolver:
    solver = registry.get(str(method))
    if not isinstance(solver, OpenLoopSolver):
        raise InternalError(f"{method!r} is not an open-loop solver")
    return solver


def solve_open_loop(problem: Problem, method: Method, game: GameKind, eps, *,
                    timeout_s: float | None, options: SolveOptions | None,
                    seed: int) -> SynthResult:
    """One open-loop game solved by ``method`` (arguments as :func:`synth.solve`, checked)."""
    method, game = Method(method), GameKind(game)
    solver = _solver(method)
    opts = solver.check_options(options)
    explicit_eps = eps is not None
    eps_f = margin_and_budget(problem, eps, timeout_s)
    max_calls = getattr(opts, "max_calls", None)
    session = getattr(opts, "session", None)
    budget = Budget(timeout_s, max_calls)  # started before the encoding: it bounds the call
    # eps is the margin a "none" is complete for: eps-cegis and the eps-strengthened z3-direct
    # have one; naive, memoryless and plain z3-direct decide the exact Boolean question.
    has_eps = solver.margin == Margin.ALWAYS or (solver.margin == Margin.EXPLICIT
                                                 and explicit_eps)
    res = SynthResult(verdict=Verdict.UNKNOWN, method=method, game=game,
                      eps=float(eps_f) if has_eps else None)
    with budget.guard():  # the encodings too stop at the deadline (synth.clock)
        try:
            arena = Arena(problem, "u" if game == GameKind.DOMINANT else "w", session)
            res.lipschitz = arena.L
            solver.run(arena, eps_f if has_eps else None, budget, res, opts, seed)
        except SolverTimeout as exc:
            res.verdict, res.stop = Verdict.UNKNOWN, Stop(exc.stop)
            res.reason = f"solver gave up: {exc}" + ("" if timeout_s is None else
                                                      f" (budget {timeout_s:.3g} s)")
            res.controls = res.controls_exact = res.float_certified = None
        if res.verdict == Verdict.DOMINANT:
            try:
                _finish_dominant(arena, res, budget, opts.worst_case_robustness, opts.reverify)
            except SolverTimeout as exc:
                res.verdict, res.stop = Verdict.UNKNOWN, Stop(exc.stop)
                res.reason = (f"found a controller but its re-verification ran out of time: "
                              f"{exc}")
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
    if want_wc:  # a statistic: out of time (in Z3 or in its encoding) it stays None
        try:
            res.robustness = worst_case(arena, flat,
                                        timeout_ms=budget.ms_left() or WORST_CASE_TIMEOUT_MS)
        except SolverTimeout:
            res.robustness = None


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


__all__ = ["DEFAULT_EPS", "Margin", "OpenLoopSolver", "margin_and_budget", "options_for",
           "solve_open_loop"]
