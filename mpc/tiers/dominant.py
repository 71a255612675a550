"""The open-loop tier (verdict "dominant"): the configured open-loop solver
(``RHCConfig.method``, eps-cegis by default, looked up in :mod:`synth.solvers.registry`) finds
a plan that wins against every disturbance sequence of the window, and the executed float is
certified exactly (:meth:`~mpc.tiers.base.Step.certify_plan`).

Only the first input of a plan is applied, so the hints, most preferred first, are each "a
first input, then the safe maneuver" (a backup plan that certifies the first input): the
goal's first input (``Spec.preferred``), its blend with the safe input, the previous plan
shifted with the safe maneuver appended, and the safe maneuver itself. The solver neither
re-verifies nor computes the worst-case robustness (``Offer.winner_only``): the certificate
re-checks the executed numbers. The last counterexamples of a win warm the next step's solve.

With an objective (``Spec.objective``) the tier first *chooses*: from each hint in turn as a
warm start, :func:`synth.linear.robust_plan` minimizes the objective over the plans that win
the window by the exact worst-case bound in the region that warm start selects (one LP), and
the optimum is certified exactly like any plan (the hints only warm-start it). When the
optimum misses a tight row in floats and fails its certificate, the warm start it improved
on is certified instead (recorded as that hint's candidate, not as the optimum). Where that
finds nothing (the window outside the linear fragment, no provably winning hint), the solver
runs as above without the objective. Every attempt reads the step's one clock: the hints stop
when it is spent, and the solver gets only what is left of it (docs/design.md, "The step's
wall-clock guard").
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from synth.linear import robust_plan
from synth.results import GameKind, Verdict
from synth.solvers import registry
from synth.solvers.base import Offer, Solver

from ..records import Decision
from .base import Candidate, Failed, Failure, Outcome, Step, Won


@dataclass(frozen=True)
class Hint:
    """A hint: the whole window's exact rows, what it is, and the row from which it follows
    the safe law."""

    rows: list
    candidate: Candidate
    safe_from: int


MIN_SOLVE_S = 1e-6  # [s] a solver's budget when the step's is spent: it stops at once


class DominantTier:
    decision = Decision.DOMINANT

    def __init__(self, method: str) -> None:
        self.solver: Solver = registry.get(method)

    def run(self, step: Step) -> Outcome:
        hints = _Lazy(self.hints(step))  # each built when first read: optimize needs few
        if step.problem.objective is not None:
            best = self.optimize(step, hints)
            if best is not None:
                return best
        hints = list(hints)
        res = self.solve(step, hints)
        step.calls += res.oracle_calls
        if res.verdict != Verdict.DOMINANT:
            if res.verdict == Verdict.NONE and "hints" in self.solver.uses():
                step.hints_refuted = True
            detail = f"{res.verdict} ({res.reason})" if res.reason else f"{res.verdict}"
            return Outcome((Failed(self.decision, Failure.of_result(res), detail),))
        hp, H = step.window.hp, step.config.horizon
        plan_rows = [tuple(r) for r in res.controls_exact[hp:hp + H]]
        got = step.certify_plan(plan_rows, self.decision)
        if isinstance(got, Failed):
            return Outcome((got,))
        cert, rows = got
        won = [h for h in hints if list(h.rows[hp:hp + H]) == plan_rows]
        first = won[0] if won else None
        return Outcome(won=Won.of_rows(
            first.candidate if first else Candidate.SEARCH, rows, cert,
            safe_from=first.safe_from if first else H))

    def optimize(self, step: Step, hints: Iterable[Hint]) -> Outcome | None:
        """The objective-best certified plan from the first hint that warm-starts one (module
        docstring), or ``None``."""
        hp, H = step.window.hp, step.config.horizon
        for h in hints:
            if step.left() <= 0:
                return None
            step.calls += 1
            plan = robust_plan(step.problem, h.rows)
            if plan is None:
                continue
            got = step.certify_plan([tuple(r) for r in plan[hp:hp + H]], self.decision)
            if not isinstance(got, Failed):
                cert, rows = got
                return Outcome(won=Won.of_rows(Candidate.OPTIMAL, rows, cert, safe_from=H))
            # the optimum missed a tight row in floats: the warm start it improved on
            warm_rows = [tuple(r) for r in h.rows[hp:hp + H]]
            if plan[hp:hp + H] != [list(r) for r in warm_rows]:
                got = step.certify_plan(warm_rows, self.decision)
                if not isinstance(got, Failed):
                    cert, rows = got
                    return Outcome(won=Won.of_rows(h.candidate, rows, cert,
                                                   safe_from=h.safe_from))
        return None

    def hints(self, step: Step) -> Iterator[Hint]:
        """The hints, most preferred first (module docstring)."""
        x, H, plans = step.x, step.config.horizon, step.plans
        if step.spec.preferred is not None:
            goal0 = plans.clip(step.spec.preferred(x, H))[0]
            yield Hint(step.full(plans.then_safe(x, goal0, H)), Candidate.GOAL, 1)
        safe = plans.safe_plan(x, H)  # only once the first hint is not enough
        if step.spec.preferred is not None:
            blend = 0.5 * (goal0 + safe[0])
            yield Hint(step.full(plans.then_safe(x, blend, H)), Candidate.BLEND, 1)
        shifted, shifted_safe_from = step.shifted
        if shifted is not None:
            yield Hint(step.full(shifted), Candidate.SHIFTED_HINT, shifted_safe_from)
        yield Hint(step.full(safe), Candidate.SAFE_PLAN, 0)

    def solve(self, step: Step, hints: list[Hint]):
        """The solver's answer for the window, with the hints, the warm counterexamples and
        the encoding cache; a win's last counterexamples warm the next step."""
        m, w, cfg = step.memory, step.window, step.config
        m.cache = self.solver.cache(step.problem, m.cache)  # once hp stops growing: once a run
        offer = Offer(hints=[h.rows for h in hints], warm=[np.vstack([w.past_w, c])
                                                           for c in m.warm],
                      max_calls=cfg.max_calls, cache=m.cache, winner_only=True)
        problem = step.problem if step.problem.objective is None else \
            step.problem.replace(objective=None)  # the objective had its chance (optimize)
        # the step's wall-clock guard: the solver gets what is left of it
        res = self.solver.solve(problem, GameKind.DOMINANT, cfg.eps,
                                timeout_s=max(step.left(), MIN_SOLVE_S),  # spent: at once
                                options=self.solver.options_from(offer))
        if res.verdict == Verdict.DOMINANT:
            n_w = step.system.n_w
            m.warm = [c.reshape(-1, n_w)[w.hp:] for c in res.counterexamples[-3:]]
        return res


class _Lazy:
    """An iterator's items, each computed when first read and kept for later passes."""

    def __init__(self, items: Iterator[Hint]) -> None:
        self._items, self._seen = items, []

    def __iter__(self) -> Iterator[Hint]:
        yield from self._seen
        for item in self._items:
            self._seen.append(item)
            yield item


__all__ = ["DominantTier", "Hint"]
