"""memoryless: the bounded-round scheme of Raman et al. that the paper compares with. It keeps
only the latest counterexamples and discards nothing, so it may oscillate; it answers
"unknown" when its round limit is hit (neither complete nor, without the limit, terminating).
"""

from __future__ import annotations

from dataclasses import dataclass

import z3

from ..arena import Arena, Budget, candidate_solver, check, initial_counterexample, model_ctrl
from ..oracles import Adversary, refute
from ..results import SolveOptions, Stop, SynthResult, Verdict
from ..smt import holds
from ..validate import check_options_int

# Raman et al.'s round limit as the default (the baseline's answer is "unknown" after it).
DEFAULT_MAX_ROUNDS = 20


@dataclass(frozen=True, kw_only=True)
class MemorylessOptions(SolveOptions):
    """``max_rounds``: the round limit; ``memory``: how many latest counterexamples a
    candidate must beat."""

    max_rounds: int = DEFAULT_MAX_ROUNDS
    memory: int = 1

    def __post_init__(self) -> None:
        check_options_int("max_rounds", self.max_rounds)
        check_options_int("memory", self.memory)


def solve_memoryless(arena: Arena, eps, budget: Budget, res: SynthResult,
                     options: MemorylessOptions, seed: int) -> None:
    """Raman et al.'s bounded scheme: beat the latest ``memory`` counterexamples, remove
    nothing, stop after ``max_rounds`` with "unknown" (no margin: ``eps`` is ``None``)."""
    max_rounds, memory = options.max_rounds, options.memory
    res.oracle_call_bound = 2 * max_rounds
    adv = Adversary(arena)
    recent = [initial_counterexample(arena, seed)]
    for _ in range(max_rounds):
        cand = candidate_solver(arena)
        for w in recent[-memory:]:
            cand.add(holds(arena.phi, arena.sym_trace(arena.ctrl_flat, w)))
        res.oracle_calls += 1
        if check(cand, budget) == z3.unsat:
            res.verdict = Verdict.NONE
            res.reason = "no input beats even the latest counterexamples"
            return
        u = model_ctrl(arena, cand)
        res.iterations += 1
        w = refute(arena, adv, u, budget, res)
        if w is None:
            return
        recent.append(w)
    res.verdict, res.stop = Verdict.UNKNOWN, Stop.CALLS
    res.reason = f"round limit {max_rounds} reached without a decision"


__all__ = ["MemorylessOptions", "solve_memoryless"]
