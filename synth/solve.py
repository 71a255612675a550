"""The entry point :func:`solve`: synthesize a controller for a :class:`~synth.problem.Problem`
with one of the methods of :mod:`synth.solvers.registry` (the reactive hierarchy of Sec. 4,
``game="reactive"``, is :func:`synth.solvers.reactive.solve_reactive`)."""

from __future__ import annotations

from . import validate
from .errors import InputTypeError
from .problem import Problem
from .results import ALL_GAMES, GameKind, Method, SolveOptions, SynthResult
from .solvers import registry
from .solvers.affine import AffineOptions
from .solvers.reactive import ReactiveOptions, solve_reactive


def solve(problem: Problem, method: Method | str = Method.EPS_CEGIS,
          game: GameKind | str = GameKind.DOMINANT, eps: float | None = None, *,
          timeout_s: float | None = None,
          options: SolveOptions | ReactiveOptions | AffineOptions | None = None,
          seed: int = 0) -> SynthResult:
    """Synthesize a dominant controller (or, for ``game="reactive"``, a causal decision tree;
    for ``game="affine"``, a tree of affine nodes) for ``problem``.

    Parameters
    ----------
    method : {"eps-cegis", "naive", "memoryless", "z3-direct"} (:class:`~synth.results.Method`)
        The open-loop algorithm, a name of :func:`synth.solvers.registry.names` deciding
        ``game`` (ignored by ``game="reactive"``, whose options choose the sub-queries'
        method, and by ``game="affine"``).
    game : {"dominant", "env-dominant", "reactive", "affine"} (:class:`~synth.results.GameKind`)
        "env-dominant" asks for the environment's dominant strategy (``exists w forall u: not
        phi``, end of Sec. 3); "reactive" builds a causal decision tree (Sec. 4,
        :mod:`synth.solvers.reactive`); "affine" a tree of affine nodes ``u_k = v + gain .
        w_seen`` of ``AffineOptions.depth`` bisection levels by Alg. 2 in the nodes'
        parameters (the registry's ``"affine"`` solver,
        :class:`synth.solvers.affine_entry.AffineSolver`; depth 0: one affine law per step;
        "none" is eps-complete for that class, Lemma 2). ``method`` is ignored.
    eps : float, optional
        Robustness margin (> 0); default ``problem.eps``, else 0.1. For ``z3-direct`` an
        explicit eps asks the eps-strengthened question (worst-case robustness >= eps).
    timeout_s : float, optional
        Wall-clock budget [s] for the whole call; exceeding it gives verdict "unknown".
    options : optional
        The chosen solver's tuning: :class:`~synth.solvers.eps_cegis.EpsCegisOptions`,
        :class:`~synth.solvers.memoryless.MemorylessOptions`,
        :class:`~synth.results.SolveOptions` (naive, z3-direct) or
        :class:`~synth.solvers.reactive.ReactiveOptions` (``game="reactive"``),
        :class:`~synth.solvers.affine.AffineOptions` (``game="affine"``); default: that type's
        defaults.
    seed : int
        Seeds the initial counterexample (Alg. 2 line 4, ``w* ~ W``).
    """
    if not isinstance(problem, Problem):
        raise InputTypeError(f"problem must be a synth.Problem, got {type(problem).__name__}")
    validate.check_solve_args(method=method, game=game, eps=eps, timeout_s=timeout_s,
                              seed=seed, methods=registry.names(), games=ALL_GAMES)
    if game == GameKind.REACTIVE:
        return solve_reactive(problem, eps=eps, timeout_s=timeout_s, options=options)
    solver = registry.for_game(game, str(method))
    return solver.solve(problem, GameKind(game), eps, timeout_s=timeout_s, options=options,
                        seed=seed)


__all__ = ["solve"]
