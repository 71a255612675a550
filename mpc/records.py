"""What the loop applied at each step and what it rests on: :class:`Decision`, the typed
outcome of a tier's attempt (:class:`Failure`, :class:`Candidate`, :class:`Failed`),
:class:`Certificate`, :class:`StepRecord`."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from fractions import Fraction

import numpy as np

from synth.results import Stop, SynthResult, Verdict


class Decision(StrEnum):
    """What the loop applied at a step (``StepRecord.verdict``), one per tier kind (the
    tiers are tried in the order of :func:`mpc.tiers.tier_order`)."""

    DOMINANT = "dominant"   # an open-loop plan verified against every disturbance
    REACTIVE = "reactive"   # the first move of a verified affine causal strategy
    SHIFTED = "shifted"     # the previous plan shifted, the safe maneuver appended, re-verified
    FALLBACK = "fallback"   # Spec.safe_action, uncertified


VERDICTS: tuple[Decision, ...] = tuple(Decision)
CERTIFIED: tuple[Decision, ...] = (Decision.DOMINANT, Decision.REACTIVE, Decision.SHIFTED)


class Failure(StrEnum):
    """Why a tier's attempt did not give the step's input."""

    REFUTED = "refuted"            # the solver proved no candidate of the tier wins
    CALLS = "calls"                # the oracle-call budget ran out (deterministic)
    TIME = "time"                  # the wall-clock budget ran out, or there was none left
    GAVE_UP = "gave-up"            # Z3 answered "unknown" for another reason
    VACUOUS = "vacuous"            # it wins only because the assumption cannot hold
    NARROW = "nearly-vacuous"      # the assumption admits no disturbance ball of the width
    NOT_CERTIFIED = "not-certified"  # the executed float fails the exact check
    NOTHING = "nothing-to-try"     # no candidate (no previous plan)
    OFF = "off"                    # the tier is switched off (RHCConfig.reactive)

    @classmethod
    def of_stop(cls, stop: Stop | str) -> Failure:
        """The failure of a solve that stopped for ``stop`` without a verdict."""
        return {Stop.CALLS: cls.CALLS, Stop.TIME: cls.TIME}.get(Stop(stop), cls.GAVE_UP)

    @classmethod
    def of_result(cls, res: SynthResult) -> Failure:
        """A solve without a winner: "none" is refuted, "unknown" its stop reason."""
        return cls.REFUTED if res.verdict == Verdict.NONE else cls.of_stop(res.stop)

    @property
    def clock_bound(self) -> bool:
        """Whether this failure depends on the machine (the wall clock decided it)."""
        return self in (Failure.TIME, Failure.GAVE_UP)


class Candidate(StrEnum):
    """Which candidate of a tier gave the step's input."""

    GOAL = "goal hint"            # dominant: the preferred first input, then the safe maneuver
    BLEND = "blend hint"          # dominant: its blend with the safe input, then safe
    SHIFTED_HINT = "shifted hint"  # dominant: the previous plan shifted, as a hint
    SAFE_PLAN = "safe plan"       # dominant: the safe maneuver itself
    SEARCH = "searched plan"      # dominant: the solver's own candidate (no hint)
    OPTIMAL = "objective-best plan"  # dominant: Spec.objective minimized (synth.linear)
    CONTINUED = "continued strategy"  # reactive: the last strategy continued
    FEEDBACK = "feedback law"     # reactive: Spec.feedback on every planned row
    AFFINE = "affine search"      # reactive: solve_affine's strategy
    OPTIMAL_STRATEGY = "objective-best strategy"  # reactive: Spec.objective minimized
    BRANCH_PLANS = "branch plans"  # reactive: a depth-1 tree of two plans (robust_plan each)
    SHIFTED = "shifted plan"      # shifted: the previous plan shifted, re-verified
    SAFE_ACTION = "safe action"   # fallback: Spec.safe_action, uncertified


class Failed(str):
    """One failed attempt, typed (``tier``, ``failure``, ``candidate``) and, as a string, its
    human-readable text ``"<tier> (<label>): <detail>"`` (what ``certificates.jsonl``
    stores; :meth:`to_json`)."""

    tier: Decision
    failure: Failure
    candidate: Candidate | None

    def __new__(cls, tier: Decision, failure: Failure, detail: str, *,
                candidate: Candidate | None = None, label: str = "") -> Failed:
        head = f"{tier} ({label})" if label else str(tier)
        self = super().__new__(cls, f"{head}: {detail}")
        self.tier, self.failure, self.candidate = Decision(tier), Failure(failure), candidate
        return self

    def __reduce__(self):
        return _failed, (str(self), self.tier, self.failure, self.candidate)

    def to_json(self) -> str:
        return str(self)


def _failed(text: str, tier, failure, candidate) -> Failed:
    """Unpickle a :class:`Failed` (its text kept as it was)."""
    self = str.__new__(Failed, text)
    self.tier, self.failure, self.candidate = tier, failure, candidate
    return self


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
    disturbances are known) is the applied float. A tree of affine nodes (the reactive tier's
    branching strategies) is ``{"tree": node}`` (:func:`mpc.strategy.tree_json`), checked path
    by path. ``depth`` is the strategy's bisection levels: 0 for an affine chain ``(v, K)``,
    ``d`` for a tree of ``T_d`` (``2**d`` paths), ``None`` for a plan.
    """

    x_start: tuple[float, ...]
    past_u: tuple[tuple[float, ...], ...]
    past_w: tuple[tuple[float, ...], ...]
    controls: tuple[tuple[Fraction, ...], ...] | None
    assumption_satisfiable: bool | None
    strategy: dict | None = None
    depth: int | None = None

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
            "depth": self.depth,
        }


@dataclass(frozen=True)
class Compared:
    """One certified candidate a step compared by the objective (docs/design.md, section
    'Choosing between a plan and a strategy'): its ``tier`` and ``candidate``, the
    strategy's ``depth`` (``None`` for a plan), its exact ``cost`` along the nominal run
    (:meth:`synth.objective.Objective.evaluate`; for a strategy the path the nominal
    disturbances take, :func:`mpc.strategy.nominal_cost`), whether it was ``applied``, and
    its first move ``u`` (the float it would apply)."""

    tier: Decision
    candidate: Candidate
    depth: int | None
    cost: Fraction
    applied: bool
    u: tuple[float, ...] = ()

    def to_json(self) -> dict:
        return {"tier": str(self.tier), "candidate": str(self.candidate), "depth": self.depth,
                "cost": str(self.cost), "cost_float": float(self.cost), "applied": self.applied,
                "u": list(self.u)}


@dataclass
class StepRecord:
    """One control step: which option was used, at what cost, with what plan and proof.

    ``tiers`` lists, in order, every attempt that failed before the applied one, typed
    (:class:`Failed`: its tier, the :class:`Failure` and the
    candidate); each is also its human-readable text (``"dominant: none (...)"``,
    ``"shifted: no previous plan"``), which is what ``certificates.jsonl`` stores.
    ``candidate`` says which candidate of the applied tier won
    (:class:`Candidate`); ``note`` is human text only (the winning reactive
    candidate, or why a fallback step fell back). ``clock_bound`` is True when the
    wall-clock guard changed the outcome (a tier ran out of time or was skipped for lack of
    it). ``assumption_held`` is filled in when the next state is observed, for a certified
    step: whether the executed disturbance was admitted by the assumption the step was
    certified under (some continuation of it meets the window's assumption:
    :func:`synth.admitted.admits_prefix`). ``False`` means the certificate does not cover what
    happened; ``None``: not certified, not yet observed (the last step), the model did not
    explain the step (a history cut) or the check was undecided.

    ``compared`` (empty unless the step compared: an objective, ``reactive_depth >= 1`` and
    a certified open-loop plan) lists the certified candidates weighed by the objective,
    the open-loop plan first, each with its exact nominal cost (:class:`Compared`); the
    reactive search's failed attempts of such a step are in ``tiers`` too.

    ``model`` is the label of the window's model (:class:`mpc.models.WindowModel`) when the
    loop has one per window (``None``: the run's one model): the model the step's window, its
    certificate and the reading of its observation used."""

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
    assumption_held: bool | None = None
    compared: tuple[Compared, ...] = ()
    model: dict | None = None


__all__ = ["CERTIFIED", "VERDICTS", "Candidate", "Certificate", "Compared", "Decision", "Failed",
           "Failure", "StepRecord"]
