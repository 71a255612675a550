"""The affine strategy solver under the solver contract (:mod:`synth.solvers.base`):
:func:`synth.solvers.affine.solve_affine_tree` (Alg. 2 in the parameters of a tree of affine nodes;
depth 0: one affine causal law ``u_k = v_k + K_k . w_<k`` per step) as a
:class:`~synth.results.SynthResult` with a typed ``stop``, registered as ``"affine"`` for the
game "affine".

``SynthResult.tree`` is the strategy (a :class:`~synth.trees.DecisionTree` of affine nodes; at
depth 0 a chain whose node ``k`` plays ``v_k + K_k . w_<k``, :func:`strategy_rows`); for
"dominant" ``controls_exact``/``controls`` hold the open-loop plan. With an objective the
solve is optimal eps-CEGIS in theta (``SynthResult.objective`` the exact nominal cost; at
depth 0 first the LP fast path unless ``AffineOptions.lp`` is False), and
``AffineOptions.hints`` are its incumbents (docs/design.md, section "Optimal eps-CEGIS in
theta: affine strategies and trees").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from ..errors import InputTypeError
from ..problem import Problem
from ..results import GameKind, SynthResult
from .affine import AffineOptions, _float_certified, solve_affine_tree
from .base import Offer, Solver


@dataclass(frozen=True, kw_only=True)
class AffineSolveOptions(AffineOptions):
    """:class:`~synth.solvers.affine.AffineOptions` plus what a caller that checks the answer
    itself may skip: ``open_loop_stage`` (ask whether a plan without gains also wins, see
    :func:`synth.solvers.affine.solve_affine`) and ``reverify`` (check the floats of a
    dominant plan, ``float_certified``)."""

    open_loop_stage: bool = True
    reverify: bool = True


class AffineSolver(Solver):
    """``synth.solve(game="affine")`` and the receding-horizon loop's strategy search."""

    name = "affine"
    games = (GameKind.AFFINE,)
    options_type = AffineSolveOptions

    def check_options(self, options: Any) -> AffineOptions:
        if options is None:
            return AffineSolveOptions()
        if not isinstance(options, AffineOptions):
            raise InputTypeError(f"game 'affine' takes options of type AffineOptions, got "
                                 f"{type(options).__name__}")
        return options

    def uses(self) -> frozenset[str]:
        return frozenset({"max_calls"})

    def options_from(self, offer: Offer) -> AffineSolveOptions:
        return AffineSolveOptions(max_calls=offer.max_calls,
                                  open_loop_stage=not offer.winner_only,
                                  reverify=not offer.winner_only)

    def solve(self, problem: Problem, game: GameKind = GameKind.AFFINE, eps=None, *,
              timeout_s: float | None = None, options: Any = None,
              seed: int = 0) -> SynthResult:
        o = self.check_options(options)
        r = solve_affine_tree(problem, o.depth, eps, timeout_s=timeout_s,
                              max_calls=o.max_calls, seed=seed, candidate=o.candidate,
                              batch=o.batch,
                              open_loop_stage=getattr(o, "open_loop_stage", True),
                              hints=o.hints, lp=o.lp)
        if getattr(o, "reverify", True) and r.controls_exact is not None:
            r.float_certified = _float_certified(problem, r, timeout_s)
        return r.result()


__all__ = ["AffineSolveOptions", "AffineSolver"]
