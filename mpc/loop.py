"""Receding-horizon control for ``G(phi)`` (paper Sec. 4, "Receding Horizon Controller").

Each step the controller turns the observed state and the last executed steps into a window
problem (:func:`mpc.spec.window_problem`: the executed past fixed, ``phi`` over the window, a
terminal condition at its end) and walks an ordered list of tiers
(:func:`mpc.tiers.order.tier_order`, built from the spec and the config), each returning a
typed outcome (:class:`mpc.tiers.base.Outcome`); the first that wins gives the step's input:

1. ``"reactive"``, first when the spec has a feedback law (:class:`mpc.tiers.reactive.
   FeedbackTier`: the last strategy continued, the feedback law);
2. ``"dominant"`` -- an open-loop plan that wins against every disturbance sequence
   (:mod:`mpc.tiers.dominant`, the goal, blended, shifted and safe plans as hints);
3. ``"reactive"`` -- the affine strategy search (:class:`mpc.tiers.reactive.SearchTier`), when
   ``RHCConfig.reactive`` is on (the default);
4. ``"shifted"`` -- the previous plan shifted by one step with the safe maneuver appended
   (:mod:`mpc.tiers.shifted`);
5. ``"fallback"`` -- ``Spec.safe_action``, uncertified (:mod:`mpc.tiers.fallback`).

With an objective and ``RHCConfig.reactive_depth >= 1`` a certified open-loop plan does not
win alone: the reactive search's certified rival (:meth:`mpc.tiers.reactive.SearchTier.
rival`: the branch plans, a depth-1 tree of two plans, else its first certified strategy)
is weighed against it by the objective's exact value along the nominal run, and the cheaper
is applied, the plan on a tie (within ``CHOICE_TOL``; ``StepRecord.compared``; docs/design.md,
section "Choosing
between a plan and a strategy").

What is certified is what is executed: the applied float's exact binary value, checked by
:mod:`synth.exact` (with the non-vacuity check). A window whose assumption admits no ball of
disturbances of radius ``RHCConfig.assume_width`` is nearly vacuous: no tier may certify it
and the fallback applies; each certified step records, once the next state is observed,
whether the executed disturbance was admitted by its assumption (``StepRecord.
assumption_held``; docs/design.md, section 'Meaningful certificates'). The spec's assumption
may read only what the environment chooses (refused otherwise when the loop is built).
Under an invariant terminal set a certified step makes the next one certifiable (proofs:
docs/design.md, sections 'Recursive feasibility' and 'Recursive feasibility of the reactive
tier'). The estimator (:mod:`mpc.estimator`) turns
each observation into the executed history. A per-step wall-clock budget turns a slow solve
into the next option, never a stall; a step where it binds is marked
(``StepRecord.clock_bound``), because its outcome depends on the machine. This layer knows
nothing of highway-env: it sees a :class:`~synth.systems.LinearSystem`, a :class:`Spec` and
the observations.

The loop's public names (:class:`Spec`, :func:`window_problem`, :class:`RHCConfig`,
:class:`Certificate`, :class:`StepRecord`, :class:`Decision`, ``VERDICTS``, ``CERTIFIED``,
``MODEL_TOL``) are importable from here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np

import synth
from synth.admitted import admits_ball, admits_prefix, check_env_only
from synth.errors import InternalError
from synth.exact import exact_value
from synth.linear import forget as forget_warm_lps
from synth.systems import LinearSystem

from .config import ADMIT_TOL, RHCConfig
from .estimator import MODEL_TOL, Estimator, Window
from .models import WindowModel, check_models
from .plans import Plans
from .records import (
    CERTIFIED,
    VERDICTS,
    Certificate,
    Compared,
    Decision,
    Failed,
    Failure,
    StepRecord,
)
from .spec import Spec, window_problem
from .strategy import nominal_cost
from .tiers.base import Memory, Step, Won
from .tiers.order import tier_order
from .tiers.reactive import SearchTier

#: A strategy replaces the certified plan only when its exact nominal cost is lower by more
#: than this fraction of the plan's (at least of 1): the candidates come from float LPs, whose
#: last bits make equal optima differ by ~1e-15 (docs/design.md, section
#: "Choosing between a plan and a strategy").
CHOICE_TOL = Fraction(1, 10**9)


@dataclass
class RecedingHorizon:
    """The receding-horizon controller. Call :meth:`reset` with the first observed state,
    then alternately :meth:`act` and :meth:`observe` the next state.

    ``models`` (optional): the model of each window, from the observed state
    (:mod:`mpc.models`: a :class:`~mpc.models.WindowModel` per step, used for the window
    problem, the plans, the tiers and the estimator's reading of that step; recorded as
    ``StepRecord.model``); ``system`` and ``spec`` then give the shapes and the tier order.
    Only for windows without executed history (a typed error otherwise)."""

    system: LinearSystem
    spec: Spec
    config: RHCConfig = field(default_factory=RHCConfig)
    models: Callable[[np.ndarray], WindowModel] | None = None

    def __post_init__(self) -> None:
        check_env_only(self.spec.assume, self.system)  # the environment's choices only
        if self.models is not None:
            check_models(self.system, self.spec, self.config.history, self.config.horizon)
        self.plans = Plans(self.system, self.spec)
        self._known: dict[int, tuple[WindowModel, Plans]] = {}  # per-window models seen
        self.estimator = Estimator(self.system, self.spec.bounds)
        self.tiers = tier_order(self.spec, self.config)
        self.reset(np.zeros(self.system.n_x))

    def reset(self, x0) -> None:
        """Start a run at the observed state ``x0`` (forgets all history, and the warm LPs
        of earlier runs: the same run chooses the same inputs in any process)."""
        forget_warm_lps()
        self.estimator.reset(x0)
        self.memory = Memory()
        self.records: list[StepRecord] = []
        self._certified: tuple | None = None  # the last certified step's (record, step)

    def window(self) -> Window:
        """The executed part of the current step's window: the last executed steps that
        ``phi`` can still see (``RHCConfig.history``, default its lookback; none for a
        step-wise spec), fewer since the start or a history cut."""
        keep = self.config.history
        if keep is None:
            keep = min(self.config.horizon, self.spec.lookback(self.system))
        return self.estimator.window(keep)

    def window_problem(self) -> synth.Problem:
        """The finite problem for G[-H,H] phi at the current step (:func:`window_problem`)."""
        w = self.window()
        system, spec, _, _ = self._model(self.estimator.xs[-1])
        return window_problem(system, spec, self.config.horizon, self.config.eps,
                              w.x_start, w.past_u, w.past_w)

    def _model(self, x) -> tuple[LinearSystem, Spec, Plans, dict | None]:
        """The system, spec, plans and label of the window at the observed ``x``: the run's,
        or ``models(x)``'s (checked once per model: its assumption reads only the
        environment's choices, its windows keep no history)."""
        if self.models is None:
            return self.system, self.spec, self.plans, None
        m = self.models(np.asarray(x, float))
        known = self._known.get(id(m))
        if known is None or known[0] is not m:
            check_env_only(m.spec.assume, m.system)
            check_models(m.system, m.spec, self.config.history, self.config.horizon)
            known = self._known[id(m)] = (m, Plans(m.system, m.spec))
        return m.system, m.spec, known[1], dict(m.label)

    def shifted_plan(self, x) -> tuple[list[tuple] | None, int]:
        """The last certified plan shifted to the observed ``x`` with the safe action
        appended (exact rows), and the row from which it follows the safe law."""
        m = self.memory
        return self.plans.shifted(m.plan, m.safe_from, x, self.config.horizon)

    def act(self, x) -> tuple[np.ndarray, StepRecord]:
        """Choose the input for the observed state ``x`` (which must be the state predicted
        by the last :meth:`observe`, or the reset state): the first tier that wins."""
        step = self._step(x)
        tiers = self.tiers
        narrow = self._narrow(step)
        if narrow is not None:  # no tier may certify: the fallback applies (with the reason)
            tiers = [t for t in self.tiers if t.decision == Decision.FALLBACK]
            seen = list(dict.fromkeys(t.decision for t in self.tiers
                                      if t.decision != Decision.FALLBACK))
            step.failures.extend(Failed(d, Failure.NARROW, narrow) for d in seen)
        for tier in tiers:
            outcome = tier.run(step)
            step.failures.extend(outcome.failures)
            if outcome.won is not None:
                if tier.decision == Decision.DOMINANT and self._compares(step):
                    return self._choose(step, outcome.won)
                return self._finish(step, tier.decision, outcome.won)
        raise InternalError("the tier order ends without a tier that always wins (fallback)")

    def observe(self, u, x_next, tol: float = MODEL_TOL) -> np.ndarray:
        """Record the applied input and the next observed state; returns the disturbance
        inferred from the model (:meth:`mpc.estimator.Estimator.observe`). A history cut
        also forgets the plans and the strategy that rested on the old history."""
        w, cut = self.estimator.observe(u, x_next, tol)
        if self._certified is not None:
            record, step = self._certified
            record.assumption_held = None if cut else self._admitted(step, w)
        self._certified = None
        if cut:
            self.memory.forget()
        return w

    def _compares(self, step: Step) -> bool:
        """Whether a certified open-loop plan is weighed against the reactive search's
        strategies: with an objective and trees allowed (``reactive_depth >= 1``; docs/
        design.md, section 'Choosing between a plan and a strategy')."""
        return (step.problem.objective is not None and self.config.reactive
                and self.config.reactive_depth >= 1)

    def _choose(self, step: Step, plan: Won) -> tuple[np.ndarray, StepRecord]:
        """The open-loop tier's certified ``plan`` against the reactive search's certified
        rival (:meth:`SearchTier.rival`, within what is left of the step's clock), by the
        objective's exact value along the nominal run: the rival is applied only when it is
        cheaper by more than ``CHOICE_TOL``, else the plan. Both are certified before they
        are weighed, so the applied one is as certified as the first tier's winner."""
        search = next(t for t in self.tiers if isinstance(t, SearchTier))
        rival = search.rival(step, self._warm(step, plan))
        step.failures.extend(rival.failures)
        problem = step.problem
        pool = [(Decision.DOMINANT, plan, None,
                 problem.objective.evaluate(problem, plan.certificate.controls))]
        if rival.won is not None:
            pool.append((Decision.REACTIVE, rival.won, rival.won.certificate.depth,
                         nominal_cost(problem, rival.won.played)))
        # the plan unless a strategy is cheaper by more than the LPs' float noise (a tie
        # keeps the plan, and with it the next step's shifted plan)
        bar = pool[0][3] - CHOICE_TOL * max(1, abs(pool[0][3]))
        best = min(range(len(pool)), key=lambda i: (pool[i][3] if i == 0 or pool[i][3] < bar
                                                    else pool[0][3], i))
        decision, won, _, _ = pool[best]
        u, record = self._finish(step, decision, won)
        record.compared = tuple(Compared(d, w.candidate, depth, cost, i == best,
                                         tuple(float(c) for c in w.u))
                                for i, (d, w, depth, cost) in enumerate(pool))
        return u, record

    def _warm(self, step: Step, plan: Won) -> list:
        """Full-window rows that warm-start the branch plans' nominal half: the goal
        (``Spec.preferred``) over the whole window, its first input then the safe maneuver,
        and the certified plan (which wins every half)."""
        out, H, plans = [], self.config.horizon, self.plans
        if self.spec.preferred is not None:
            goal = plans.clip(self.spec.preferred(step.x, H))
            out += [step.full(goal), step.full(plans.then_safe(step.x, goal[0], H))]
        return [*out, [tuple(r) for r in plan.certificate.controls]]

    def _narrow(self, step: Step) -> str | None:
        """Why the step's window is nearly vacuous -- its assumption admits no ball of
        disturbances of radius ``RHCConfig.assume_width`` (:func:`synth.admitted.
        admits_ball`; docs/design.md, section "Meaningful certificates") -- or ``None``."""
        r = self.config.assume_width
        if step.assumption is None or r == 0:
            return None
        try:
            ok = admits_ball(step.problem, step.assumption, Fraction(repr(float(r))),
                             free_from=step.window.hp, timeout_s=step.verify_timeout)
        except synth.SolverTimeout as exc:
            return f"nearly vacuous? the assumption's width check timed out ({exc})"
        if ok:
            step.admits = True  # a ball is admitted: the assumption is satisfiable
            return None
        return (f"nearly vacuous: the assumption admits no ball of disturbances of radius "
                f"{r:g} given the past (RHCConfig.assume_width)")

    def _admitted(self, step: Step, w) -> bool | None:
        """Whether the executed disturbance ``w`` (the model's reading of the step, up to
        ``ADMIT_TOL``) is a prefix of a sequence the certified ``step``'s window assumption
        admits."""
        hp = step.window.hp
        fixed = {(n, hp): exact_value(float(w[i]))
                 for i, n in enumerate(step.system.disturbances)}
        try:
            return admits_prefix(step.problem, step.assumption, fixed,
                                 tol=Fraction(repr(ADMIT_TOL)), timeout_s=step.verify_timeout)
        except synth.SolverTimeout:
            return None

    def _step(self, x) -> Step:
        t0 = time.perf_counter()
        system, spec, plans, label = self._model(x)
        if self.models is not None and self.estimator.system is not system:
            self.estimator.use(system, spec.bounds)  # this step's observation: its model
        w = self.window()
        H = self.config.horizon
        problem = window_problem(system, spec, H, self.config.eps, w.x_start,
                                 w.past_u, w.past_w)
        return Step(k=len(self.estimator.us), x=np.asarray(x, float), window=w,
                    problem=problem,
                    assumption=spec.window_assumption(system, w.hp, H),
                    spec=spec, config=self.config, plans=plans, memory=self.memory,
                    history=self.estimator, t0=t0, model=label)

    def _finish(self, step: Step, decision: Decision, won: Won) -> tuple[np.ndarray, StepRecord]:
        """The step's record, and what the next steps inherit from it."""
        record = StepRecord(step.k, won.u, decision, 0.0, step.calls, won.plan, note=won.note,
                            tiers=step.failures, certificate=won.certificate,
                            clock_bound=any(f.failure.clock_bound for f in step.failures),
                            candidate=won.candidate, model=step.model)
        m, hp, H = self.memory, step.window.hp, self.config.horizon
        m.played = won.played  # a continuation follows only the strategy just played
        if won.safe_from is not None:
            m.safe_from = won.safe_from
        cert = won.certificate
        m.plan = None if cert is None or cert.controls is None else \
            [tuple(r) for r in cert.controls[hp:hp + H]]
        record.latency_ms = (time.perf_counter() - step.t0) * 1000.0
        self.records.append(record)
        self._certified = (record, step) if cert is not None else None
        return record.u, record


__all__ = ["CERTIFIED", "MODEL_TOL", "VERDICTS", "Certificate", "Decision", "RHCConfig",
           "RecedingHorizon", "Spec", "StepRecord", "window_problem"]
