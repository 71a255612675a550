"""What the loop applied at each step and what it rests on: :class:`Decision`,
:class:`Certificate`, :class:`StepRecord`."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from fractions import Fraction
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .tiers.base import Candidate, Failed


class Decision(StrEnum):
    """What the loop applied at a step (``StepRecord.verdict``), one per tier kind (the
    tiers are tried in the order of :func:`mpc.tiers.tier_order`)."""

    DOMINANT = "dominant"   # an open-loop plan verified against every disturbance
    REACTIVE = "reactive"   # the first move of a verified affine causal strategy
    SHIFTED = "shifted"     # the previous plan shifted, the safe maneuver appended, re-verified
    FALLBACK = "fallback"   # Spec.safe_action, uncertified


VERDICTS: tuple[Decision, ...] = tuple(Decision)
CERTIFIED: tuple[Decision, ...] = (Decision.DOMINANT, Decision.REACTIVE, Decision.SHIFTED)


@dataclass(frozen=True)
class Certificate:
    """What a certified step rests on, enough to re-check it from the record alone.

    ``x_start`` (n_x floats), ``past_u`` (hp, n_u) and ``past_w`` (hp, n_w) define the window
    (:func:`mpc.spec.window_problem`); ``controls`` is the window's whole input sequence as exact
    rationals (past, plan, look-ahead) whose first planned input is the applied float.
    It passed :func:`synth.exact.certify` (the exact check), and ``assumption_satisfiable``
    is that function's non-vacuity answer (``None``: the window assumes nothing). A reactive
    step keeps its strategy in ``strategy`` instead (``controls`` is ``None``): ``{"v": rows,
    "K": matrices}`` over the whole window, exact rationals as strings, checked by
    :func:`synth.exact.certify_affine`; its move at the first planned step (the past
    disturbances are known) is the applied float.
    """

    x_start: tuple[float, ...]
    past_u: tuple[tuple[float, ...], ...]
    past_w: tuple[tuple[float, ...], ...]
    controls: tuple[tuple[Fraction, ...], ...] | None
    assumption_satisfiable: bool | None
    strategy: dict | None = None

    @classmethod
    def of(cls, x_start, past_u: np.ndarray, past_w: np.ndarray, **proof) -> Certificate:
        """A certificate of the window ``(x_start, past_u, past_w)`` (arrays), as floats."""
        return cls(x_start=tuple(float(v) for v in x_start),
                   past_u=tuple(tuple(r) for r in past_u.tolist()),
                   past_w=tuple(tuple(r) for r in past_w.tolist()), **proof)

    def to_json(self) -> dict:
        return {
            "x_start": list(self.x_start),
            "past_u": [list(r) for r in self.past_u],
            "past_w": [list(r) for r in self.past_w],
            "controls": None if self.controls is None else
            [[str(c) for c in row] for row in self.controls],
            "assumption_satisfiable": self.assumption_satisfiable,
            "strategy": self.strategy,
        }


@dataclass
class StepRecord:
    """One control step: which option was used, at what cost, with what plan and proof.

    ``tiers`` lists, in order, every attempt that failed before the applied one, typed
    (:class:`~mpc.tiers.base.Failed`: its tier, the :class:`~mpc.tiers.base.Failure` and the
    candidate); each is also its human-readable text (``"dominant: none (...)"``,
    ``"shifted: no previous plan"``), which is what ``certificates.jsonl`` stores.
    ``candidate`` says which candidate of the applied tier won
    (:class:`~mpc.tiers.base.Candidate`); ``note`` is human text only (the winning reactive
    candidate, or why a fallback step fell back). ``clock_bound`` is True when the
    wall-clock guard changed the outcome (a tier ran out of time or was skipped for lack of
    it)."""

    k: int
    u: np.ndarray
    verdict: str
    latency_ms: float
    oracle_calls: int
    plan: np.ndarray | None = None
    note: str = ""
    tiers: list[Failed] = field(default_factory=list)
    certificate: Certificate | None = None
    clock_bound: bool = False
    candidate: Candidate | None = None


__all__ = ["CERTIFIED", "VERDICTS", "Certificate", "Decision", "StepRecord"]
