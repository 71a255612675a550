"""The fallback tier (verdict "fallback"): ``Spec.safe_action`` at the observed state,
uncertified; the record's ``tiers`` say which tiers failed and why, and its ``note`` repeats
them as text. It always wins, so it ends every tier order."""

from __future__ import annotations

from ..records import Decision
from .base import Candidate, Outcome, Step, Won


class FallbackTier:
    decision = Decision.FALLBACK

    def run(self, step: Step) -> Outcome:
        u = step.plans.safe_action(step.x)
        return Outcome(won=Won(Candidate.SAFE_ACTION, u, note="; ".join(step.failures)))


__all__ = ["FallbackTier"]
