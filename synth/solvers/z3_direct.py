"""z3-direct: the whole ``exists u . forall w`` question handed to Z3 as one quantified query
(``ForAll``), the reference the other solvers are measured against. With an explicit eps it asks
the eps-strengthened question (worst-case robustness >= eps)."""

from __future__ import annotations

from fractions import Fraction

import z3

from ..arena import Arena, Budget, check, set_dominant
from ..results import SynthResult, Verdict
from ..smt import at_least, holds, in_set, value_of


def solve_z3_direct(arena: Arena, eps: Fraction | None, budget: Budget,
                    res: SynthResult, options=None, seed: int = 0) -> None:
    """``exists u . forall w in W . phi`` (or ``rho >= eps``) as one quantified Z3 query (no
    tuning, no sampling: ``options`` and ``seed`` are unused)."""
    s = z3.Solver()
    s.add(*in_set(arena.ctrl_flat, arena.ctrl_sets))
    tr = arena.sym_trace(arena.ctrl_flat, arena.adv_flat)
    body = holds(arena.phi, tr) if eps is None else at_least(arena.phi, tr, eps)
    if arena.adv_flat:
        s.add(z3.ForAll(arena.adv_flat,
                        z3.Implies(z3.And(in_set(arena.adv_flat, arena.adv_sets)), body)))
    else:
        s.add(body)
    res.iterations = 1
    res.oracle_calls = 1
    if check(s, budget) == z3.unsat:
        res.verdict = Verdict.NONE
        res.reason = ("Z3 proved no controller is dominant" if eps is None else
                      f"Z3 proved no controller has worst-case robustness >= {float(eps)}")
        return
    m = s.model()
    set_dominant(arena, res, [value_of(m, v) for v in arena.ctrl_flat])


__all__ = ["solve_z3_direct"]
