"""The shifted tier (verdict "shifted"): the previous certified plan shifted by one step with
the safe maneuver appended (:meth:`mpc.plans.Plans.shifted`), re-certified exactly. With a
terminal set invariant under the safe maneuver and an exact model, a certified step makes this
candidate certifiable at the next step (proof: docs/design.md, section 'Recursive
feasibility'). When the open-loop solver already refuted it as a hint, it is not checked
again.
"""

from __future__ import annotations

from synth.exact import exact_value

from ..records import Decision
from .base import Candidate, Failed, Failure, Outcome, Step, Won


class ShiftedTier:
    decision = Decision.SHIFTED

    def run(self, step: Step) -> Outcome:
        shifted, safe_from = step.shifted
        if shifted is None:
            return Outcome((Failed(self.decision, Failure.NOTHING, "no previous plan"),))
        if step.hints_refuted:
            return Outcome((Failed(self.decision, Failure.REFUTED, "refuted (tried as a hint)"),))
        step.calls += 1
        got = step.certify_plan([tuple(exact_value(v) for v in r) for r in shifted],
                                self.decision)
        if isinstance(got, Failed):
            return Outcome((got,))
        cert, rows = got
        return Outcome(won=Won.of_rows(Candidate.SHIFTED, rows, cert, safe_from=safe_from))


__all__ = ["ShiftedTier"]
