"""The affine strategy solver under the solver contract (:mod:`synth.solvers.base`):
:func:`synth.solvers.affine.solve_affine_tree` (Alg. 2 in the parameters of a tree of affine nodes;
depth 0: one affine causal law ``u_k = v_k + K_k . w_<k`` per step) as a
:class:`~synth.results.SynthResult` with a typed ``stop``, registered as ``"affine"`` for the
game "affine".

``SynthResult.tree`` is the strategy (a :class:`~synth.trees.DecisionTree` of affine nodes; at
depth 0 a chain whose node ``k`` plays ``v_k + K_k . w_<k``, :func:`strategy_rows`); for
"dominant" ``controls_exact``/``controls`` hold the open-loop plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from ..errors import InputTypeError, SolverTimeout
from ..problem import Problem
from ..results import GameKind, SynthResult, Verdict
from .affine import AffineOptions, solve_affine_tree
from .affine_result import AffineStrategy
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
                              open_loop_stage=getattr(o, "open_loop_stage", True))
        return _result(problem, r, timeout_s, getattr(o, "reverify", True))


def _result(problem: Problem, r: AffineStrategy, timeout_s, reverify: bool) -> SynthResult:
    """``r`` as a :class:`~synth.results.SynthResult` (the module docstring)."""
    from ..exact import verify

    H, n_w = r.horizon, r.n_w
    out = SynthResult(verdict=Verdict(r.verdict), method="affine-cegis", game="affine",
                      iterations=r.iterations, oracle_calls=r.oracle_calls,
                      seconds=r.seconds, oracle_call_bound=r.oracle_call_bound,
                      eps=float(r.eps), reason=r.reason, tree=r.tree, stop=r.stop,
                      lipschitz=None if r.lipschitz_theta is None else float(r.lipschitz_theta))
    out.counterexamples = [np.array([[float(x) for x in w[t * n_w:(t + 1) * n_w]]
                                     for t in range(H)], float).reshape(H, n_w)
                           for w in r.counterexamples]
    if r.verdict == "dominant" and r.v is not None:
        out.controls_exact = r.v
        out.controls = np.array([[float(x) for x in row] for row in r.v],
                                float).reshape(H, r.n_u)
        if all(Fraction(float(x)) == x for row in r.v for x in row):
            out.float_certified = True
        elif reverify:
            try:
                out.float_certified = verify(problem, out.controls, timeout_s=timeout_s)
            except SolverTimeout:
                out.float_certified = None
    return out


__all__ = ["AffineSolveOptions", "AffineSolver"]
