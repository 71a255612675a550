"""Receding-horizon control for ``G(phi)`` (paper Sec. 4, "Receding Horizon Controller").

Each step ``k`` the controller turns the observed state and the last ``H`` executed steps into
a finite-horizon :class:`~synth.Problem` for ``G(G[-H,H] phi)``: the trajectory starts at the
state observed ``Hp = min(H, k)`` steps ago, the executed inputs and disturbances are fixed as
degenerate boxes (``step_bounds``), and ``phi`` must hold at every step of the window that its
own horizon allows (with the assumption hoisted over the window, see :class:`Spec`). "No
additional machinery is required" (the paper): the plan is consistent
with what already happened because the past is part of the problem.

The decision at each step, recorded in :class:`StepRecord.verdict`:

1. ``"dominant"`` -- eps-cegis found an open-loop controller that wins against every
   disturbance sequence (verified exactly); its first input is applied. Plans made of the
   preferred first input (``Spec.preferred``, e.g. tracking a target speed) followed by the
   safe maneuver, and the previous plan shifted by one step, are tried first, as hints, so the
   loop pursues the goal whenever that is provably safe;
2. ``"reactive"`` -- when no dominant controller exists and ``RHCConfig.reactive`` is on, the
   root input of a verified causal decision tree (``synth.solve(game="reactive")``);
3. ``"shifted"`` -- the previous plan shifted by one step, if an exact check shows it still
   wins (it can, when eps-cegis ran out of time);
4. ``"fallback"`` -- ``Spec.safe_action`` (for driving: brake as hard as allowed without
   reversing).

A per-step wall-clock budget turns a slow solve into the next option, never a stall.
This layer knows nothing of highway-env: it sees a :class:`~synth.systems.LinearSystem`, a
:class:`Spec` and the observations.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

import synth
from synth.cegis import Session, verify_dominant
from synth.stl import Always, Formula, Implies, conj, read_times
from synth.systems import Box, LinearSystem

VERDICTS = ("dominant", "reactive", "shifted", "fallback")


@dataclass(frozen=True)
class Spec:
    """What the loop must guarantee, under which assumption, and what it prefers.

    Parameters
    ----------
    guarantee : Formula
        The step-wise guarantee (for driving: the gap and the speed limits).
    bounds : mapping name -> set
        Input and disturbance sets (``[lo, hi]`` or a Box) [the signals' units].
    safe_action : callable x -> (n_u,) array
        The last-resort input when nothing is proven (for example full braking).
    assume : Formula, optional
        The step-wise assumption on the environment (for driving: the lead never reverses).
        Each window asks for ``G assume -> (G guarantee & terminal)``, the assumption hoisted
        over the whole window: with the per-step implication an adversary could break the
        assumption for a few predicted steps (a lead reversing) and meet it again later,
        which no real lead does and which would make every plan look unsafe.
    judge : Formula, optional
        The step-wise formula the executed run is judged by, ``G(judge)``; default
        ``assume -> guarantee``. (Driving judges with a slackened assumption, see
        :mod:`scenarios.library`.)
    preferred : callable (x, H) -> (H, n_u) array, optional
        A plan whose first input is tried first (a goal such as a target speed); it is used
        only when it is proven safe.
    terminal : Formula, optional
        A formula required at the last step of each window (a terminal set for recursive
        feasibility); it constrains plans, not the executed run's verdict.
    """

    guarantee: Formula
    bounds: Mapping[str, object]
    safe_action: Callable[[np.ndarray], np.ndarray]
    assume: Formula | None = None
    preferred: Callable[[np.ndarray, int], np.ndarray] | None = None
    terminal: Formula | None = None
    judge: Formula | None = None

    @property
    def phi(self) -> Formula:
        """The step-wise specification the executed run must satisfy at every step."""
        if self.judge is not None:
            return self.judge
        return self.guarantee if self.assume is None else Implies(self.assume, self.guarantee)

    def window_formula(self, system: LinearSystem, N: int) -> Formula:
        """The formula of a window of ``N`` steps (states 0..N): ``G assume -> (G guarantee
        & terminal at the end)``, each G as long as its formula's reads allow."""

        def always(f):
            return Always(0, N - _reads_players(f, system), f)

        parts = [always(self.guarantee)]
        if self.terminal is not None:
            tl = N - _reads_players(self.terminal, system)
            parts.append(Always(tl, tl, self.terminal))
        body = conj(*parts)
        return body if self.assume is None else Implies(always(self.assume), body)


@dataclass(frozen=True)
class RHCConfig:
    """Receding-horizon settings: horizon H [steps], eps [robustness units], the per-step
    budgets -- ``max_calls`` oracle calls (deterministic: the same run on any machine) and
    ``budget`` seconds (a guard against stalls, which makes a run depend on the machine only
    when it triggers) --, the per-step synthesizer and whether to try reactive trees."""

    horizon: int = 10
    eps: float = 0.1
    budget: float = 0.5
    max_calls: int = 30
    method: str = "eps-cegis"
    reactive: bool = False
    history: int | None = None  # executed steps kept in each window (default: horizon)

    def __post_init__(self) -> None:
        if not isinstance(self.horizon, int) or self.horizon < 1:
            raise synth.InputError(f"horizon must be an integer >= 1, got {self.horizon!r}")
        if not self.eps > 0:
            raise synth.InputError(f"eps must be > 0, got {self.eps}")
        if not self.budget > 0:
            raise synth.InputError(f"budget must be > 0 seconds, got {self.budget}")
        if self.method not in synth.METHODS:
            raise synth.InputError(f"unknown method {self.method!r}; expected one of "
                                   f"{', '.join(synth.METHODS)}")


@dataclass
class StepRecord:
    """One control step: which option was used, at what cost, with what plan."""

    k: int
    u: np.ndarray
    verdict: str
    latency_ms: float
    oracle_calls: int
    plan: np.ndarray | None = None
    note: str = ""


@dataclass
class RecedingHorizon:
    """The receding-horizon controller. Call :meth:`reset` with the first observed state,
    then alternately :meth:`act` and :meth:`observe` the next state."""

    system: LinearSystem
    spec: Spec
    config: RHCConfig = field(default_factory=RHCConfig)

    def __post_init__(self) -> None:
        def limits(names):  # float (lo, hi) columns of the players' sets, once
            sets = [synth.systems.make_set(self.spec.bounds[n]) for n in names]
            return (np.array([float(st.lo) for st in sets]),
                    np.array([float(st.hi) for st in sets]))

        self._u_lim = limits(self.system.inputs)
        self._w_lim = limits(self.system.disturbances)
        self.reset(np.zeros(self.system.n_x))

    def reset(self, x0) -> None:
        """Start a run at the observed state ``x0`` (forgets all history)."""
        self.xs: list[np.ndarray] = [np.asarray(x0, float)]
        self.us: list[np.ndarray] = []
        self.ws: list[np.ndarray] = []
        self.anchor = 0  # first step whose history the model reproduces (see observe)
        self._plan: np.ndarray | None = None
        self._warm: list[np.ndarray] = []
        self.records: list[StepRecord] = []
        self._session: Session | None = None

    def _hp(self) -> int:
        keep = self.config.horizon if self.config.history is None else self.config.history
        return min(keep, len(self.us) - self.anchor)

    # ------------------------------------------------------------------ problem

    def window_problem(self) -> synth.Problem:
        """The finite problem for G[-H,H] phi at the current step (see the module doc)."""
        H = self.config.horizon
        k = len(self.us)
        hp = self._hp()
        N = hp + H
        x_start = self.xs[k - hp]
        sysm = self.system
        fixed = {}
        for t in range(hp):
            for i, n in enumerate(sysm.inputs):
                v = float(self.us[k - hp + t][i])
                fixed[(n, t)] = Box(v, v)
            for i, n in enumerate(sysm.disturbances):
                v = float(self.ws[k - hp + t][i])
                fixed[(n, t)] = Box(v, v)
        return synth.Problem(system=sysm, x0=[float(v) for v in x_start], bounds=self.spec.bounds,
                             formula=self.spec.window_formula(sysm, N), horizon=N,
                             eps=self.config.eps, step_bounds=fixed)

    # ------------------------------------------------------------------ control

    def act(self, x) -> tuple[np.ndarray, StepRecord]:
        """Choose the input for the observed state ``x`` (which must be the state predicted
        by the last :meth:`observe`, or the reset state)."""
        t0 = time.perf_counter()
        cfg, H = self.config, self.config.horizon
        k = len(self.us)
        hp = self._hp()
        problem = self.window_problem()
        x = np.asarray(x, float)
        past_u = np.array(self.us[k - hp:k], float).reshape(hp, self.system.n_u)
        past_w = np.array(self.ws[k - hp:k], float).reshape(hp, self.system.n_w)

        def full(plan):  # executed past + a plan for the next H steps
            return np.vstack([past_u, np.asarray(plan, float).reshape(H, self.system.n_u)])

        # Hints, most preferred first. Only the first input of a plan is applied, so each hint
        # is "a first input, then the safe maneuver" (a backup plan that certifies the first
        # input): the goal's first input, its blend with the safe input, the previous plan
        # shifted, and the safe maneuver itself. eps-cegis tries them before searching (a
        # refuted hint still yields a counterexample and a box), so the goal is pursued
        # whenever it is provably safe and the search is left for the hard steps.
        hints = []
        safe = self._safe_plan(x, H)
        if self.spec.preferred is not None:
            goal0 = self._clip(self.spec.preferred(x, H))[0]
            for first in (goal0, 0.5 * (goal0 + safe[0])):
                hints.append(full(self._then_safe(x, first, H)))
        shifted = self._shifted()
        if shifted is not None:
            hints.append(full(shifted))
        hints.append(full(safe))
        warm = [np.vstack([past_w, w]) for w in self._warm]
        calls = 0
        record = None
        extra = {}
        if cfg.method == "eps-cegis":
            if self._session is None or not self._session.compatible(problem):
                self._session = Session(problem)  # once hp stops growing: once per run
            extra = {"hints": hints, "warm": warm, "max_calls": cfg.max_calls,
                     "session": self._session}
        res = synth.solve(problem, method=cfg.method, eps=cfg.eps, timeout=cfg.budget,
                          worst_case_robustness=False, **extra)
        calls += res.oracle_calls
        if res.verdict == "dominant":
            plan = res.controls[hp:]
            self._warm = [c.reshape(-1, self.system.n_w)[hp:] for c in res.counterexamples[-3:]]
            record = StepRecord(k, plan[0].copy(), "dominant", 0.0, calls, plan)
        remaining = cfg.budget - (time.perf_counter() - t0)
        if record is None and cfg.reactive and remaining > 0:
            tree_res = synth.solve(problem, game="reactive", eps=cfg.eps, timeout=remaining)
            calls += tree_res.oracle_calls
            if tree_res.verdict in ("reactive", "dominant") and tree_res.tree is not None:
                u0 = np.asarray(tree_res.tree.policy(list(past_w)), float)
                record = StepRecord(k, u0, "reactive", 0.0, calls)
        remaining = cfg.budget - (time.perf_counter() - t0)
        # eps-cegis already tried the shifted plan as a hint, unless it stopped early
        tried = cfg.method == "eps-cegis" and res.verdict == "none"
        if record is None and shifted is not None and remaining > 0 and not tried:
            try:
                ok = verify_dominant(problem, full(shifted).tolist(), session=self._session,
                                     timeout_ms=max(1, int(remaining * 1000)))
            except synth.SolverTimeout:
                ok = False
            calls += 1
            if ok:
                record = StepRecord(k, shifted[0].copy(), "shifted", 0.0, calls, shifted)
        if record is None:
            u = self._clip(np.asarray(self.spec.safe_action(x), float).reshape(1, -1))[0]
            record = StepRecord(k, u, "fallback", 0.0, calls, note=res.reason or res.verdict)
        record.latency_ms = (time.perf_counter() - t0) * 1000.0
        self._plan = record.plan
        self.records.append(record)
        return record.u, record

    def observe(self, u, x_next, tol: float = 1e-6) -> np.ndarray:
        """Record the applied input and the next observed state; returns the disturbance
        inferred from the model (``C w = x' - A x - B u - c``, least squares).

        When the model with that disturbance does not reproduce ``x_next`` to ``tol`` (a
        cut-in changed the lead, or the world left the model's exact regime), the history is
        cut: the next window starts at ``x_next`` as a new initial state.
        """
        x = self.xs[-1]
        sysm = self.system
        u = np.asarray(u, float).reshape(sysm.n_u)
        x_next = np.asarray(x_next, float)
        resid = x_next - sysm.A @ x - sysm.B @ u - sysm.c
        w = np.linalg.lstsq(sysm.C, resid, rcond=None)[0] if sysm.n_w else np.zeros(0)
        w = self._clip_w(w)
        self.us.append(u)
        self.ws.append(w)
        self.xs.append(x_next)
        err = x_next - (sysm.A @ x + sysm.B @ u + sysm.C @ w + sysm.c)
        if np.max(np.abs(err), initial=0.0) > tol * (1 + np.max(np.abs(x_next))):
            self.anchor = len(self.us)
            self._plan, self._warm = None, []
        return w

    # ------------------------------------------------------------------ helpers

    def _safe_plan(self, x, H: int) -> np.ndarray:
        """``spec.safe_action`` applied along the nominal (w = 0) prediction."""
        return self._then_safe(x, None, H)

    def _then_safe(self, x, first, H: int) -> np.ndarray:
        """``first`` (or the safe action when ``None``), then ``spec.safe_action`` along the
        nominal (w = 0) prediction: an (H, n_u) plan."""
        sysm = self.system
        plan = np.zeros((H, sysm.n_u))
        xk = np.asarray(x, float)
        for t in range(H):
            a = first if (t == 0 and first is not None) else self.spec.safe_action(xk)
            plan[t] = self._clip(np.asarray(a, float).reshape(1, -1))[0]
            xk = sysm.A @ xk + sysm.B @ plan[t] + sysm.c
        return plan

    def _shifted(self) -> np.ndarray | None:
        if self._plan is None:
            return None
        p = np.asarray(self._plan, float)
        return np.vstack([p[1:], p[-1:]])

    def _clip(self, plan) -> np.ndarray:
        """An (H, n_u) plan clipped into the input sets."""
        return np.clip(np.array(plan, float, ndmin=2), *self._u_lim)

    def _clip_w(self, w) -> np.ndarray:
        return np.clip(np.array(w, float), *self._w_lim)


def _reads_players(phi: Formula, system: LinearSystem) -> int:
    """How many steps before the window's end phi's last evaluation must be: its horizon for
    states, one more if it reads an input or disturbance at its last step."""
    players = set(system.inputs) | set(system.disturbances)
    need = 0
    for p, ts in read_times(phi).items():
        last = max(ts)
        extra = 1 if any(n in players for n in p.signals) else 0
        need = max(need, last + extra)
    return need
