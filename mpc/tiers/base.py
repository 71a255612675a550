"""What every tier of the loop shares: the :class:`Tier` protocol, the per-step context
(:class:`Step`: the window, the budget and clock, the state kept across steps) and the typed
outcome (:class:`Outcome`: the failed attempts, each a :class:`~mpc.records.Failed` with its
:class:`~mpc.records.Failure`, then the winner, :class:`Won`, with its
:class:`~mpc.records.Candidate`; the three are defined with the record that keeps them and
re-exported here).

What is certified is what is executed: the applied input is a float, and the certificate of
a plan is the plan whose first input is *that float's exact binary value*, checked by
:func:`synth.linear.certify_linear` (an exact proof by LP duality in integers, for windows in
the linear fragment) or else :func:`synth.exact.certify` (an exact Z3 check); both share no
encoding with the search and prove non-vacuity (:meth:`Step.certify_plan`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

import synth
from synth.exact import certify as exact_certify
from synth.exact import exact_value
from synth.linear import certify_linear

from ..records import Candidate, Certificate, Decision, Failed, Failure

if TYPE_CHECKING:
    from ..config import RHCConfig
    from ..estimator import Estimator, Window
    from ..plans import Plans
    from ..spec import Spec
    from ..strategy import Played

VERIFY_TIMEOUT_FACTOR = 20  # exact re-checks get this many step budgets before giving up


@dataclass(frozen=True)
class Won:
    """The attempt that gives the step's input: the candidate, the applied ``u``, the float
    plan and its certificate (``None`` for the fallback), the human ``note``, and what the
    next steps inherit: ``safe_from`` (the row from which an open-loop plan follows the safe
    law) or ``played`` (a reactive step's strategy)."""

    candidate: Candidate
    u: np.ndarray
    plan: np.ndarray | None = None
    certificate: Certificate | None = None
    note: str = ""
    safe_from: int | None = None
    played: Played | None = None

    @classmethod
    def of_rows(cls, candidate: Candidate, rows, certificate: Certificate, **kw) -> Won:
        """The winner executing the first of the exact plan ``rows``."""
        plan = np.array([[float(v) for v in r] for r in rows], float)
        return cls(candidate, plan[0].copy(), plan, certificate, **kw)


@dataclass(frozen=True)
class Outcome:
    """What one tier did at one step: its failed attempts, in order, then the winner (or
    ``None``: the next tier runs)."""

    failures: tuple[Failed, ...] = ()
    won: Won | None = None


@dataclass
class Memory:
    """What the tiers keep across steps: the last certified open-loop ``plan`` (exact rows)
    and the row ``safe_from`` which it follows the safe law, the open-loop solver's ``warm``
    counterexamples and encoding ``cache``, and the last reactive strategy ``played``."""

    plan: list[tuple[Fraction, ...]] | None = None
    safe_from: int = 0
    warm: list[np.ndarray] = field(default_factory=list)
    cache: Any = None
    played: Played | None = None

    def forget(self) -> None:
        """After a history cut: nothing of the old model history carries over (the cache
        checks its own fit)."""
        self.plan, self.warm, self.played = None, [], None


@dataclass
class Step:
    """The context of one control step, shared by its tiers: the observed state ``x``, the
    window and its problem, the settings, the clock (``t0``) and the oracle calls spent so far,
    the failures so far, and the state kept across steps (``memory``, ``history``)."""

    k: int
    x: np.ndarray
    window: Window
    problem: synth.Problem
    assumption: Any
    spec: Spec
    config: RHCConfig
    plans: Plans
    memory: Memory
    history: Estimator
    t0: float = field(default_factory=time.perf_counter)
    calls: int = 0
    failures: list[Failed] = field(default_factory=list)
    hints_refuted: bool = False  # the open-loop solver refuted every hint (shifted included)
    model: dict | None = None  # the label of the window's model (mpc.models), when per window
    #: the assumption was shown to admit a ball of disturbances inside W (``RecedingHorizon.
    #: _narrow``, exact): it is satisfiable, whatever the controls (it reads none)
    admits: bool = False

    @property
    def system(self):
        return self.problem.system

    def left(self) -> float:
        """Seconds left of the step's wall-clock budget."""
        return self.config.budget - (time.perf_counter() - self.t0)

    @property
    def verify_timeout(self) -> float:
        """The time an exact re-check may take before it gives up [s]."""
        return VERIFY_TIMEOUT_FACTOR * self.config.budget

    def full(self, plan) -> list[tuple[Fraction, ...]]:
        """The executed past, a plan for the next H steps and the look-ahead, exact."""
        H, n_u = self.config.horizon, self.system.n_u
        past, tail = self._past_and_tail
        rows = [tuple(exact_value(v) for v in row)
                for row in np.asarray(plan, object).reshape(H, n_u)]
        return past + rows + tail

    @cached_property
    def _past_and_tail(self) -> tuple[list[tuple], list[tuple]]:
        """The executed past and the look-ahead as exact rows: the same for every plan of
        the step (:meth:`full`)."""
        def exact(rows):
            return [tuple(Fraction(float(v)) for v in row) for row in rows]
        return exact(self.window.past_u), exact(self.plans.tail)

    @cached_property
    def shifted(self) -> tuple[list[tuple] | None, int]:
        """The previous plan shifted with the safe action appended, and its ``safe_from``."""
        m = self.memory
        return self.plans.shifted(m.plan, m.safe_from, self.x, self.config.horizon)

    def certify_plan(self, rows, tier: Decision) -> tuple[Certificate, list] | Failed:
        """The certificate of executing the float of ``rows[0]`` (then ``rows[1:]``): exact
        and non-vacuous, with the rows as certified; or why not."""
        u0 = tuple(Fraction(float(v)) for v in rows[0])
        rows = [u0, *rows[1:]]
        controls = self.full(rows)
        try:  # the linear fragment's exact proof first (ms), Z3 where it has none
            ok, sat = certify_linear(self.problem, controls, self.assumption,
                                     satisfiable=self.admits) or \
                exact_certify(self.problem, controls, self.assumption,
                              timeout_s=self.verify_timeout)
        except synth.SolverTimeout as exc:
            return Failed(tier, Failure.of_stop(exc.stop), f"exact check timed out ({exc})")
        if not ok:
            return Failed(tier, Failure.NOT_CERTIFIED,
                          f"the executed float {_fmt(u0)} fails the exact check")
        if sat is False:
            return Failed(tier, Failure.VACUOUS,
                          "vacuous (the assumption cannot hold given the past)")
        w = self.window
        return Certificate.of(w.x_start, w.past_u, w.past_w, controls=tuple(controls),
                              assumption_satisfiable=sat), rows


class Tier(Protocol):
    """One option of the loop, tried in the order of :func:`mpc.tiers.tier_order`."""

    decision: Decision  # the verdict of a step it wins

    def run(self, step: Step) -> Outcome:
        """Try this tier's candidates at ``step`` (adding the oracle calls spent to
        ``step.calls``)."""


class Off:
    """A tier switched off: it fails at once with :attr:`Failure.OFF` (the record says so)."""

    def __init__(self, decision: Decision) -> None:
        self.decision = decision

    def run(self, step: Step) -> Outcome:
        return Outcome((Failed(self.decision, Failure.OFF, "off"),))


def _fmt(row) -> str:
    return "(" + ", ".join(str(v) for v in row) + ")"


__all__ = ["Candidate", "Failed", "Failure", "Memory", "Off", "Outcome", "Step", "Tier", "Won"]
