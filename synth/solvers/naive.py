"""naive: the paper's Alg. 1. FindSat against the latest counterexample and remove exactly
the refuted candidate. Complete and terminating for finite input sets only (each round removes
one of finitely many candidates), which is why it takes no boxes.
"""

from __future__ import annotations

import z3

from ..arena import (
    Arena,
    Budget,
    candidate_solver,
    check,
    initial_counterexample,
    model_ctrl,
)
from ..errors import SynthError
from ..oracles import Adversary, refute
from ..results import SynthResult, Verdict
from ..smt import holds
from ..systems import Choices


def solve_naive(arena: Arena, eps, budget: Budget, res: SynthResult, options, seed: int) -> None:
    """Alg. 1: FindSat against the latest counterexample, remove exactly the refuted u (the
    solver contract's signature, :data:`synth.solvers.open_loop.Run`: no margin, no tuning)."""
    if not all(isinstance(s, Choices) or s.lo == s.hi for s in arena.ctrl_sets):
        raise SynthError("method 'naive' (Alg. 1) needs finite input sets ({ choices = [...] }); "
                         "use 'eps-cegis' for boxes")
    n = 1
    for s in arena.ctrl_sets:
        n *= len(s.values) if isinstance(s, Choices) else 1
    res.oracle_call_bound = 2 * n + 1
    adv = Adversary(arena)
    cand = candidate_solver(arena)
    w = initial_counterexample(arena, seed)
    while True:
        cand.push()
        try:
            cand.add(holds(arena.phi, arena.sym_trace(arena.ctrl_flat, w)))
            res.oracle_calls += 1
            r = check(cand, budget)
            u = model_ctrl(arena, cand) if r == z3.sat else None
        finally:
            cand.pop()
        if u is None:
            res.verdict = Verdict.NONE
            res.reason = "every input was refuted by some counterexample (Alg. 1)"
            return
        res.iterations += 1
        w = refute(arena, adv, u, budget, res)
        if w is None:
            return
        cand.add(arena.outside_box(u, None))


__all__ = ["solve_naive"]
