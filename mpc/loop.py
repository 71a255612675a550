"""Receding-horizon control for ``G(phi)`` (paper Sec. 4, "Receding Horizon Controller").

Each step ``k`` the controller turns the observed state and the last executed steps into a
finite-horizon :class:`~synth.Problem` for ``G(G[-H,H] phi)`` (:func:`window_problem`): the
trajectory starts at the state observed ``hp`` steps ago, the executed inputs and
disturbances are fixed as degenerate boxes (``step_bounds``), ``phi`` must hold at every step
of the window that its own reads allow, and a terminal condition closes the window. "No
additional machinery is required" (the paper): the plan is consistent with what already
happened because the past is part of the problem.

The executed past is data
-------------------------
The assumption constrains only what the environment still chooses: it is hoisted over the
window's *future* instances (those that read a value chosen at or after the current step),
never over instances made only of executed values. A past that the model reproduces with
float noise (a stopped lead whose inferred speed is -3e-14) therefore cannot make the
assumption false and the window vacuous. The history is also cut to what ``phi`` can see:
a window keeps only the last ``hp = reads(phi)`` executed steps (none for a step-wise spec
such as the driving one), because an instance of ``phi`` that reads only the past is already
decided. Every certified step is, in addition, checked to be non-vacuous:
:func:`synth.exact.certify` proves that some disturbance sequence in ``W`` meets the
window's assumption given the past and the plan (``Certificate.assumption_satisfiable``).

The decision at each step (:class:`StepRecord.verdict`)
-------------------------------------------------------
1. ``"dominant"`` -- eps-cegis found an open-loop plan that wins against every disturbance
   sequence. The preferred first input followed by the safe maneuver, its blend with the
   safe input, the previous plan shifted, and the safe maneuver are tried first, as hints;
2. ``"reactive"`` -- when ``RHCConfig.reactive`` is on (the default), the first move of a
   verified affine causal strategy ``u_k = v_k + K_k . w_<k`` over the window (Sec. 4's
   causal strategies in the affine class of :mod:`synth.affine`): the loop applies only the
   first move, and the rest of the strategy is the proof that a causal continuation exists
   (see "The reactive tier" below). A spec with a feedback law (``Spec.feedback``, its
   reactive goal: the platoon's) tries its cheap reactive candidates *before* the open-loop
   tier, since they are its goal; solve_affine still comes after it;
3. ``"shifted"`` -- the previous plan shifted by one step with the safe maneuver appended;
4. ``"fallback"`` -- ``Spec.safe_action``, uncertified; the record says which tiers failed and
   why (``StepRecord.tiers``).

What is certified is what is executed: the applied input is a float, and the certificate of
a step is the plan whose first input is *that float's exact binary value*, checked by
:func:`synth.exact.certify` (an exact Z3 check sharing no encoding with the search, with the
non-vacuity check). A step whose float does not pass is not counted as certified.

Recursive feasibility
---------------------
Let the terminal condition ``T`` be read at the end of the planned part, and let the window
look ``M`` steps further ahead with the input fixed to ``Spec.tail`` (a constant maneuver the
terminal is stated for). Suppose, as for the driving spec (see :mod:`scenarios.library`),
that ``T`` is *invariant under the safe maneuver*: from every state satisfying ``T`` and the
guarantee, the safe action keeps the guarantee and ``T`` at the next step for every
disturbance allowed by the assumption. Then a certified step makes the next one certifiable:

*Claim.* If the plan ``(u_0, ..., u_{H-1})`` is certified at step ``k`` and the model is exact,
the shifted plan ``(u_1, ..., u_{H-1}, s)``, ``s`` the safe action at the end of the nominal
prediction, is certified at step ``k + 1``.

*Proof.* Fix any future disturbances allowed by the new window's assumption. Together with the
executed ``w_k`` (which met the assumption instance it was planned under, and lies in ``W``)
they are allowed by the old window's assumption, whose instances are a subset of the new
ones plus the instance now in the past. The old certificate gives the guarantee at steps
``k+1 .. k+H`` and ``T`` at ``k+H`` on this trajectory, which the shifted plan reproduces
exactly up to ``k+H`` (the old plan's inputs, the same disturbances). Invariance of ``T``
under ``s`` gives the guarantee and ``T`` at ``k+H+1``. So ``not phi`` is unsatisfiable
for the new window, and the same disturbances witness its assumption's satisfiability.
The safe action ``s`` must be a fixed input for all disturbances, which holds when it
depends only on the part of the state the disturbance cannot move (the ego's own speed).
(Float rounding of the world is outside the claim; the benchmark table in BENCHMARKS.md shows
its effect on zero-fallback runs.)

The reactive tier
-----------------
The tier tries affine causal strategies over the window, cheapest first (1 and 2 need a
``Spec.feedback`` law and come before the open-loop tier, 3 after it):

1. the *continuation* of the last reactive step's strategy (with a ``Spec.feedback`` law):
   its rows one step later, the disturbance just observed folded into the offsets
   (``v_k + K_k . w`` is a number once ``w`` is known), and a last planned row playing the
   feedback law ``u = F x + f`` on the predicted state (an affine function of the
   disturbances so far) -- the causal analogue of the shifted plan, one exact check;
2. the feedback law itself on every planned row (the reactive analogue of the safe plan);
3. :func:`synth.affine.solve_affine` (eps-complete CEGIS over the strategy's parameters,
   within the step's call and time budget).

The strategy's numbers are rounded to multiples of ``2**-20`` (floats with short
denominators: the exact check then takes ~20 ms instead of ~100 ms), its first move to the
nearest float, and that rounded strategy, whose first move is the applied float, is what
:func:`synth.exact.certify_affine` checks (u in U and the window's formula for every
disturbance sequence, and the assumption satisfiable: not vacuous); only if the rounding
breaks it is the exact strategy with the float first move checked instead. The certified
strategy is the one continued at the next step.

*Claim (recursive feasibility of the reactive tier).* Let the terminal ``T`` be robustly
invariant under the feedback law: from every state in ``T`` meeting the assumption, ``u = F x
+ f`` is in U, and for every disturbance the assumption allows the next state meets the
guarantee and ``T``. Then, the model being exact, a reactive step certified at ``k`` makes the
continuation certifiable at ``k + 1``: the old strategy's rows, fed with the observed ``w_k``,
give the guarantee up to ``k + H`` and ``T`` at ``k + H`` on every trajectory the new window
allows (as in the proof above), and the feedback row keeps the guarantee and ``T`` one step
further. (The continuation's first move, a rational, is rounded to a float; that moves the
trajectory by ~1e-16, which can break the claim only where the old certificate had no margin
at all. In the model-exact runs of ``tests/mpc/test_reactive_tier.py`` every step after the
first is the continuation.)

Z3's nested-quantifier query (:func:`synth.affine.nested_query`) would also prove that a
first move has a causal continuation, but it is several times slower on the platoon windows
(BENCHMARKS.md) and returns no strategy to continue, so the loop does not use it.

A per-step wall-clock budget turns a slow solve into the next option, never a stall; a step
where it binds is marked (``StepRecord.clock_bound``), because its outcome depends on the
machine. This layer knows nothing of highway-env: it sees a
:class:`~synth.systems.LinearSystem`, a :class:`Spec` and the observations.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from fractions import Fraction

import numpy as np

import synth
from synth.affine import solve_affine
from synth.arena import Session
from synth.exact import certify as exact_certify
from synth.exact import certify_affine, exact_value
from synth.results import Method, SolveOptions, Stop, Verdict
from synth.solvers.eps_cegis import EpsCegisOptions
from synth.solvers.memoryless import MemorylessOptions
from synth.stl import Always, Formula, Implies, conj, read_times
from synth.systems import Box, LinearSystem


class Decision(StrEnum):
    """What the loop applied at a step (``StepRecord.verdict``; see the module docstring)."""

    DOMINANT = "dominant"   # an open-loop plan verified against every disturbance
    REACTIVE = "reactive"   # the first move of a verified affine causal strategy
    SHIFTED = "shifted"     # the previous plan shifted, the safe maneuver appended, re-verified
    FALLBACK = "fallback"   # Spec.safe_action, uncertified


VERDICTS: tuple[Decision, ...] = tuple(Decision)
CERTIFIED: tuple[Decision, ...] = (Decision.DOMINANT, Decision.REACTIVE, Decision.SHIFTED)
MODEL_TOL = 1e-6  # relative mismatch of an observation the model must explain (observe)
_ROUND_BITS = 20  # a reactive strategy's numbers are rounded to multiples of 2**-20
_VERIFY_TIMEOUT_FACTOR = 20  # exact re-checks get this many step budgets before giving up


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
        The last-resort input when nothing is proven (for example full braking). For the
        recursive-feasibility claim of the module docstring it must not depend on the state
        coordinates the disturbance moves.
    assume : Formula, optional
        The step-wise assumption on the environment (for driving: the lead never reverses).
        Each window asks for ``G assume -> (G guarantee & terminal)`` with the assumption
        hoisted over the window's future instances: with the per-step implication an
        adversary could break the assumption for a few predicted steps (a lead reversing)
        and meet it again later, which no real lead does.
    judge : Formula, optional
        The step-wise formula the executed run is judged by, ``G(judge)``; default
        ``assume -> guarantee``. (Driving judges with a slackened assumption, see
        :mod:`scenarios.library`.)
    preferred : callable (x, H) -> (H, n_u) array, optional
        A plan whose first input is tried first (a goal such as a target speed); it is used
        only when it is proven safe.
    terminal : Formula, optional
        A formula required at the end of the planned part of each window (a terminal set for
        recursive feasibility); it constrains plans, not the executed run's verdict. With a
        ``tail`` it may read ahead: the window extends by as many steps as it reads.
    tail : (n_u,) array, optional
        The constant input of the look-ahead steps the terminal reads (for driving: full
        braking, a virtual maneuver the terminal is stated for; see :mod:`scenarios.library`).
    feedback : (F, f), optional
        An affine state feedback ``u = F x + f`` (F: n_u x n_x, f: n_u; exact numbers) the
        reactive tier appends to a continued strategy and tries as a strategy of its own
        (module docstring). With a terminal set that is robustly invariant under it (the
        platoon's, :mod:`scenarios.library`), a certified reactive step makes the next one
        certifiable.
    """

    guarantee: Formula
    bounds: Mapping[str, object]
    safe_action: Callable[[np.ndarray], np.ndarray]
    assume: Formula | None = None
    preferred: Callable[[np.ndarray, int], np.ndarray] | None = None
    terminal: Formula | None = None
    judge: Formula | None = None
    tail: tuple[float, ...] | None = None
    feedback: tuple | None = None

    @property
    def phi(self) -> Formula:
        """The step-wise specification the executed run must satisfy at every step."""
        if self.judge is not None:
            return self.judge
        return self.guarantee if self.assume is None else Implies(self.assume, self.guarantee)

    def lookahead(self, system: LinearSystem) -> int:
        """M: the steps after the planned part that the terminal reads (0 without a tail)."""
        if self.tail is None or self.terminal is None:
            return 0
        return _reads_players(self.terminal, system)

    def lookback(self, system: LinearSystem) -> int:
        """How many executed steps an instance of ``phi`` (or of the assumption) that also
        reads the present can reach back: older instances read only the past."""
        parts = [self.guarantee] + ([self.assume] if self.assume is not None else [])
        return max(_reads_players(f, system) for f in parts)

    def window_assumption(self, system: LinearSystem, hp: int, H: int) -> Formula | None:
        """``G assume`` over the future instances of a window with ``hp`` executed and
        ``H`` planned steps (and the look-ahead), or ``None`` when none touches the future."""
        if self.assume is None:
            return None
        N = hp + H + self.lookahead(system)
        first = _first_future_instance(self.assume, system, hp)
        last = N - _reads_players(self.assume, system)
        return Always(first, last, self.assume) if first <= last else None

    def window_formula(self, system: LinearSystem, hp: int, H: int) -> Formula:
        """The formula of a window of ``hp`` executed and ``H`` planned steps (states
        ``0 .. hp+H``, plus the terminal's look-ahead): ``G_future assume -> (G guarantee &
        terminal at the end of the plan)``."""
        end = hp + H
        parts = [Always(0, end - _reads_players(self.guarantee, system), self.guarantee)]
        if self.terminal is not None:
            tl = end if self.tail is not None else end - _reads_players(self.terminal, system)
            parts.append(Always(tl, tl, self.terminal))
        body = conj(*parts)
        assume = self.window_assumption(system, hp, H)
        return body if assume is None else Implies(assume, body)


def window_problem(system: LinearSystem, spec: Spec, horizon: int, eps, x_start,
                   past_u=(), past_w=()) -> synth.Problem:
    """The finite problem for ``G[-H,H] phi`` at one step (see the module doc): the window
    starts at ``x_start`` with the executed ``past_u`` (hp, n_u) and ``past_w`` (hp, n_w)
    fixed, then ``horizon`` free steps, then the terminal's look-ahead with the input fixed to
    ``spec.tail``. Floats enter as the binary numbers they are. A pure function of its
    arguments: the loop, the worst-case adversary and ``rhsim audit`` build their windows
    with it."""
    past_u = np.asarray(past_u, float).reshape(-1, system.n_u)
    past_w = np.asarray(past_w, float).reshape(-1, system.n_w)
    hp = len(past_u)
    M = spec.lookahead(system)
    fixed = {}

    def point(v) -> Box:  # a float as the binary number it is (not its decimal repr)
        return Box(exact_value(v), exact_value(v))

    for t in range(hp):
        for i, n in enumerate(system.inputs):
            fixed[(n, t)] = point(past_u[t, i])
        for i, n in enumerate(system.disturbances):
            fixed[(n, t)] = point(past_w[t, i])
    for t in range(hp + horizon, hp + horizon + M):
        for i, n in enumerate(system.inputs):
            fixed[(n, t)] = point(spec.tail[i])
    return synth.Problem(system=system, x0=[exact_value(v) for v in x_start], bounds=spec.bounds,
                         formula=spec.window_formula(system, hp, horizon),
                         horizon=hp + horizon + M, eps=eps, step_bounds=fixed)


@dataclass(frozen=True)
class RHCConfig:
    """Receding-horizon settings: horizon H [steps], eps [robustness units], the per-step
    budgets -- ``max_calls`` oracle calls (deterministic: the same run on any machine) and
    ``budget`` seconds (a guard against stalls, which makes a run depend on the machine when
    it binds; such steps are marked) --, the per-step synthesizer and whether to try the
    reactive tier (affine causal strategies) when no open-loop plan is certified."""

    horizon: int = 10
    eps: float = 0.1
    budget: float = 0.5
    max_calls: int = 30
    method: str = "eps-cegis"
    reactive: bool = True
    history: int | None = None  # executed steps kept in each window (default: phi's reach)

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
        if self.history is not None and (not isinstance(self.history, int) or self.history < 0):
            raise synth.InputError(f"history must be an integer >= 0, got {self.history!r}")


@dataclass(frozen=True)
class Certificate:
    """What a certified step rests on, enough to re-check it from the record alone.

    ``x_start`` (n_x floats), ``past_u`` (hp, n_u) and ``past_w`` (hp, n_w) define the window
    (:func:`window_problem`); ``controls`` is the window's whole input sequence as exact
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

    ``tiers`` says, in order, what each tier tried and how it ended (``"dominant: none
    (...)"``, ``"shifted: refuted"``, ...); ``clock_bound`` is True when the wall-clock guard
    changed the outcome (a tier ran out of time or was skipped for lack of it)."""

    k: int
    u: np.ndarray
    verdict: str
    latency_ms: float
    oracle_calls: int
    plan: np.ndarray | None = None
    note: str = ""
    tiers: list[str] = field(default_factory=list)
    certificate: Certificate | None = None
    clock_bound: bool = False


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
        M = self.spec.lookahead(self.system)
        self._tail = (np.tile(np.asarray(self.spec.tail, float), (M, 1)) if M
                      else np.zeros((0, self.system.n_u)))
        self.reset(np.zeros(self.system.n_x))

    def reset(self, x0) -> None:
        """Start a run at the observed state ``x0`` (forgets all history)."""
        self.xs: list[np.ndarray] = [np.asarray(x0, float)]
        self.us: list[np.ndarray] = []
        self.ws: list[np.ndarray] = []
        self.anchor = 0  # first step whose history the model reproduces (see observe)
        self._plan: list[tuple[Fraction, ...]] | None = None  # exact, H rows
        self._safe_from = 0  # rows of _plan from this index on follow the safe action
        self._warm: list[np.ndarray] = []
        self.records: list[StepRecord] = []
        self._session: Session | None = None
        self._strategy = None  # (window start, v, K) of the last reactive step, exact

    def _hp(self) -> int:
        keep = self.config.history
        if keep is None:
            keep = min(self.config.horizon, self.spec.lookback(self.system))
        return min(keep, len(self.us) - self.anchor)

    # ------------------------------------------------------------------ problem

    def _window(self):
        k, hp = len(self.us), self._hp()
        x_start = self.xs[k - hp]
        past_u = np.array(self.us[k - hp:k], float).reshape(hp, self.system.n_u)
        past_w = np.array(self.ws[k - hp:k], float).reshape(hp, self.system.n_w)
        return x_start, past_u, past_w

    def window_problem(self) -> synth.Problem:
        """The finite problem for G[-H,H] phi at the current step (see the module doc)."""
        x_start, past_u, past_w = self._window()
        return window_problem(self.system, self.spec, self.config.horizon, self.config.eps,
                              x_start, past_u, past_w)

    # ------------------------------------------------------------------ control

    def act(self, x) -> tuple[np.ndarray, StepRecord]:
        """Choose the input for the observed state ``x`` (which must be the state predicted
        by the last :meth:`observe`, or the reset state)."""
        t0 = time.perf_counter()
        cfg, H = self.config, self.config.horizon
        k = len(self.us)
        x_start, past_u, past_w = self._window()
        hp = len(past_u)
        problem = window_problem(self.system, self.spec, H, cfg.eps, x_start, past_u, past_w)
        assumption = self.spec.window_assumption(self.system, hp, H)
        x = np.asarray(x, float)
        past_exact = [tuple(Fraction(float(v)) for v in row) for row in past_u]
        tail_exact = [tuple(Fraction(float(v)) for v in row) for row in self._tail]

        def full(plan):  # executed past + a plan for the next H steps + the look-ahead, exact
            rows = [tuple(exact_value(v) for v in row) for row in np.asarray(plan, object)
                    .reshape(H, self.system.n_u)]
            return past_exact + rows + tail_exact

        def left() -> float:
            return cfg.budget - (time.perf_counter() - t0)

        tiers: list[str] = []
        clock = False
        calls = 0

        def certify(plan_rows, verdict):
            """The certificate of executing the float of ``plan_rows[0]``: exact and
            non-vacuous, or ``None`` (the reason goes to ``tiers``)."""
            nonlocal clock
            u0 = tuple(Fraction(float(v)) for v in plan_rows[0])
            rows = [u0, *plan_rows[1:]]
            controls = full(rows)
            timeout = _VERIFY_TIMEOUT_FACTOR * cfg.budget
            try:
                ok, sat = exact_certify(problem, controls, assumption, timeout_s=timeout)
            except synth.SolverTimeout as exc:
                clock = True
                tiers.append(f"{verdict}: exact check timed out ({exc})")
                return None
            if not ok:
                tiers.append(f"{verdict}: the executed float {_fmt(u0)} fails the exact check")
                return None
            if sat is False:
                tiers.append(f"{verdict}: vacuous (the assumption cannot hold given the past)")
                return None
            return Certificate.of(x_start, past_u, past_w, controls=tuple(controls),
                                  assumption_satisfiable=sat), rows

        # Hints, most preferred first. Only the first input of a plan is applied, so each hint
        # is "a first input, then the safe maneuver" (a backup plan that certifies the first
        # input): the goal's first input, its blend with the safe input, the previous plan
        # shifted with the safe maneuver appended, and the safe maneuver itself.
        def make_hints():  # (hints, safe_from): safe_from, the row from which a hint is the
            hints, safe_from = [], []  # safe law; built only when the open-loop tier runs
            safe = self._safe_plan(x, H)
            if self.spec.preferred is not None:
                goal0 = self._clip(self.spec.preferred(x, H))[0]
                for first in (goal0, 0.5 * (goal0 + safe[0])):
                    hints.append(full(self._then_safe(x, first, H)))
                    safe_from.append(1)
            if shifted is not None:
                hints.append(full(shifted))
                safe_from.append(shifted_safe_from)
            hints.append(full(safe))
            safe_from.append(0)
            return hints, safe_from

        shifted, shifted_safe_from = self._shifted(x)
        warm = [np.vstack([past_w, w]) for w in self._warm]
        record, res = None, None

        def reactive(search: bool):
            nonlocal calls, clock
            got, used, bound = self._reactive(k, problem, assumption, x_start, past_u, past_w,
                                              left, tiers, search)
            calls += used
            clock = clock or bound
            if got is not None:
                got.oracle_calls = calls
            return got

        if cfg.reactive and self.spec.feedback is not None:
            record = reactive(search=False)  # the spec's reactive goal comes first
        if record is None:
            hints, safe_from = make_hints()
            res = self._dominant(problem, hints, warm, hp)
            calls += res.oracle_calls
        # the certificate below re-checks the executed numbers with synth.exact.certify, so
        # the solver neither re-verifies nor computes the worst-case robustness
        if res is None:
            pass
        elif res.verdict == Verdict.DOMINANT:
            plan_rows = [tuple(r) for r in res.controls_exact[hp:hp + H]]
            got = certify(plan_rows, Decision.DOMINANT)
            if got is not None:
                cert, rows = got
                record = self._record(k, rows, Decision.DOMINANT, calls, cert)
                won = [i for i, h in enumerate(hints) if list(h[hp:hp + H]) == plan_rows]
                self._safe_from = safe_from[won[0]] if won else H
        else:
            if res.verdict == Verdict.UNKNOWN and res.stop != Stop.CALLS:
                clock = True
            tiers.append(f"dominant: {res.verdict} ({res.reason})" if res.reason
                         else f"dominant: {res.verdict}")
        if record is None:
            if not cfg.reactive:
                tiers.append("reactive: off")
            else:
                record = reactive(search=True)
        if record is None:
            # eps-cegis already tried the shifted plan as a hint, unless it stopped early
            tried = cfg.method == Method.EPS_CEGIS and res is not None \
                and res.verdict == Verdict.NONE
            if shifted is None:
                tiers.append("shifted: no previous plan")
            elif tried:
                tiers.append("shifted: refuted (tried as a hint)")
            else:
                calls += 1
                got = certify([tuple(exact_value(v) for v in r) for r in shifted],
                              Decision.SHIFTED)
                if got is not None:
                    cert, rows = got
                    record = self._record(k, rows, Decision.SHIFTED, calls, cert)
                    self._safe_from = shifted_safe_from
        if record is None:
            u = self._clip(np.asarray(self.spec.safe_action(x), float).reshape(1, -1))[0]
            record = StepRecord(k, u, Decision.FALLBACK, 0.0, calls, note="; ".join(tiers))
        record.tiers = tiers
        record.clock_bound = clock
        if record.verdict != Decision.REACTIVE:
            self._strategy = None  # a continuation follows only the strategy just played
        record.latency_ms = (time.perf_counter() - t0) * 1000.0
        self._plan = None if record.certificate is None or record.certificate.controls is None \
            else [tuple(r) for r in record.certificate.controls[hp:hp + H]]
        self.records.append(record)
        return record.u, record

    def _dominant(self, problem, hints, warm, hp: int):
        """The open-loop tier's solve (``cfg.method``, with the hints and the warm
        counterexamples for eps-cegis). The certificate re-checks the executed numbers with
        synth.exact.certify, so the solver neither re-verifies nor computes the worst-case
        robustness. The last counterexamples warm the next step's solve."""
        cfg = self.config
        if cfg.method == Method.EPS_CEGIS:
            if self._session is None or not self._session.compatible(problem):
                self._session = Session(problem)  # once hp stops growing: once per run
            options = EpsCegisOptions(hints=hints, warm=warm, max_calls=cfg.max_calls,
                                      session=self._session, reverify=False,
                                      worst_case_robustness=False)
        elif cfg.method == Method.MEMORYLESS:
            options = MemorylessOptions(reverify=False, worst_case_robustness=False)
        else:
            options = SolveOptions(reverify=False, worst_case_robustness=False)
        res = synth.solve(problem, method=cfg.method, eps=cfg.eps, timeout_s=cfg.budget,
                          options=options)
        if res.verdict == Verdict.DOMINANT:
            self._warm = [c.reshape(-1, self.system.n_w)[hp:] for c in res.counterexamples[-3:]]
        return res

    def _record(self, k, rows, verdict, calls, cert) -> StepRecord:
        plan = np.array([[float(v) for v in r] for r in rows], float)
        return StepRecord(k, plan[0].copy(), verdict, 0.0, calls, plan, certificate=cert)

    def _reactive(self, k, problem, assumption, x_start, past_u, past_w, left, tiers,
                  search: bool):
        """The reactive tier (module docstring): ``(record or None, oracle calls, clock
        bound)``; ``search=False``: the continuation and the feedback law only, ``True``:
        solve_affine only. The strategy kept for the next step's continuation is the
        certified one."""
        cfg = self.config
        hp, start, N = len(past_u), k - len(past_u), problem.horizon
        calls, bound = 0, False
        timeout = _VERIFY_TIMEOUT_FACTOR * cfg.budget

        def candidates():  # (what, (v, K)), cheapest first; solve_affine last
            nonlocal calls, bound
            if not search:
                cont = self._continuation(start, k, N, x_start, past_w)
                if cont is not None:
                    yield "continued the last strategy", cont
                yield "the feedback law", self._with_feedback(
                    *self._rows_fixed(hp, N, past_u), x_start, past_w)
                return
            if left() <= 0:
                tiers.append("reactive: no time left")
                bound = True
                return
            # a winning strategy is all the step needs (the open-loop tier has its own solver)
            res = solve_affine(problem, cfg.eps, timeout_s=left(), max_calls=cfg.max_calls,
                               open_loop_stage=False)
            calls += res.oracle_calls
            if res.v is None:
                tiers.append(f"reactive: {res.verdict} ({res.reason})")
                bound = res.verdict == "unknown" and res.stop != Stop.CALLS
                return
            yield (f"affine strategy, {res.verdict}",
                   ([list(r) for r in res.v], [[list(r) for r in Kk] for Kk in res.K]))

        for what, (v, K) in candidates():
            calls += 1
            try:
                got = self._certify_strategy(problem, assumption, v, K, past_w, timeout)
            except synth.SolverTimeout as exc:
                bound = True
                tiers.append(f"reactive ({what}): exact check timed out ({exc})")
                continue
            if isinstance(got, str):
                tiers.append(f"reactive ({what}): {got}")
                continue
            (v, K), sat = got
            self._strategy = (start, v, K)
            cert = Certificate.of(x_start, past_u, past_w, controls=None,
                                  assumption_satisfiable=sat, strategy=_strategy_json(v, K))
            plan = np.array([[float(c) for c in row] for row in v[hp:hp + cfg.horizon]])
            return (StepRecord(k, plan[0].copy(), Decision.REACTIVE, 0.0, calls, plan,
                               note=what, certificate=cert), calls, bound)
        self._strategy = None
        return None, calls, bound

    def _rows_fixed(self, hp: int, N: int, past_u):
        """Rows of a window strategy with the executed past and the look-ahead filled in
        (``None`` offsets where the plan goes) and zero gains."""
        n_u, n_w = self.system.n_u, self.system.n_w
        v: list = [[exact_value(x) for x in row] for row in past_u]
        v += [None] * (N - hp - len(self._tail))
        v += [[exact_value(x) for x in row] for row in self._tail]
        K = [[[Fraction(0)] * (t * n_w) for _ in range(n_u)] for t in range(N)]
        return v, K

    def _with_feedback(self, v, K, x_start, past_w):
        """Fill the rows ``v[t] is None`` with ``Spec.feedback``'s law on
        the predicted state, an affine form of the free disturbances (those after the
        executed past): ``u_t = F x_t + f``, exactly."""
        sysm, (F, f) = self.system, self.spec.feedback
        n_x, n_u, n_w, hp = sysm.n_x, sysm.n_u, sysm.n_w, len(past_w)
        zero = Fraction(0)
        # x as (constant, {column: coefficient}) per coordinate; columns index w flattened
        x = [(exact_value(c), {}) for c in x_start]
        for t in range(len(v)):
            if v[t] is None:
                row_v, row_K = [], []
                for i in range(n_u):
                    const = exact_value(f[i]) + sum((exact_value(F[i][r]) * x[r][0]
                                                     for r in range(n_x)), zero)
                    gains = [zero] * (t * n_w)
                    for r in range(n_x):
                        Fi = exact_value(F[i][r])
                        for j, g in x[r][1].items():
                            gains[j] += Fi * g
                    row_v.append(const)
                    row_K.append(gains)
                v[t], K[t] = row_v, row_K
            if t + 1 == len(v):
                break
            w_known = [exact_value(c) for c in past_w[t]] if t < hp else None
            nxt = []
            for r in range(n_x):
                const = sysm.c_exact[r] + sum((sysm.A_exact[r][q] * x[q][0]
                                               for q in range(n_x)), zero)
                coef: dict[int, Fraction] = {}
                for q in range(n_x):
                    for j, g in x[q][1].items():
                        coef[j] = coef.get(j, zero) + sysm.A_exact[r][q] * g
                for i in range(n_u):
                    b = sysm.B_exact[r][i]
                    const += b * v[t][i]
                    for j, g in enumerate(K[t][i]):
                        if g:
                            coef[j] = coef.get(j, zero) + b * g
                for i in range(n_w):
                    cw = sysm.C_exact[r][i]
                    if w_known is not None:
                        const += cw * w_known[i]
                    elif cw:
                        j = t * n_w + i
                        coef[j] = coef.get(j, zero) + cw
                nxt.append((const, coef))
            x = nxt
        return v, K

    def _certify_strategy(self, problem, assumption, v, K, past_w, timeout):
        """The strategy ``(v, K)`` whose first planned move is a float: rounded to multiples
        of ``2**-20`` (floats) elsewhere, else exact with only that move rounded, checked by
        :func:`synth.exact.certify_affine`. ``((v, K), satisfiable)`` or why it failed."""
        hp = len(past_w)
        w_past = [exact_value(x) for row in past_w for x in row]
        move = [v[hp][i] + sum((g * x for g, x in zip(K[hp][i], w_past, strict=True)),
                               Fraction(0)) for i in range(self.system.n_u)]
        u0 = [exact_value(c) for c in self._clip(np.array([[float(c) for c in move]]))[0]]

        def with_move(vv, KK):  # the first planned move is the float u0, exactly
            vv = [list(r) for r in vv]
            KK = [[list(r) for r in Kk] for Kk in KK]
            vv[hp] = list(u0)
            KK[hp] = [[Fraction(0)] * len(r) for r in KK[hp]]
            return vv, KK

        rounded = ([[_dyadic(c) for c in r] for r in v], [[[_dyadic(g) for g in r] for r in Kk]
                                                         for Kk in K])
        why = "fails the exact check"
        for cand in (with_move(*rounded), with_move(v, K)):
            won, sat = certify_affine(problem, *cand, assumption, timeout_s=timeout)
            if won and sat is not False:
                return cand, sat
            why = "vacuous (the assumption cannot hold given the past)" if won else why
        return f"the strategy with the executed float {_fmt(u0)} {why}"

    def _continuation(self, start: int, k: int, N: int, x_start, past_w):
        """The last reactive step's strategy seen from the window starting at step ``start``
        with ``N`` rows at the current step ``k``, its new planned rows playing
        ``Spec.feedback`` (module docstring); ``None`` without one.

        Row ``t`` (absolute time ``a = start + t``) is the old planned row of the same time;
        gains on disturbances already observed (before ``k``) fold into the offset; executed
        rows are the executed inputs and the look-ahead rows the tail."""
        if self._strategy is None:
            return None
        s_old, v_old, K_old = self._strategy
        n_u, n_w = self.system.n_u, self.system.n_w
        hp = len(past_w)
        if k <= s_old or start < s_old:  # a new run, or a window moved back (never: see observe)
            return None
        v, K = self._rows_fixed(hp, N, self.us[start:k])
        plan_end_old = len(v_old) - len(self._tail)  # old rows after this are the tail
        for t in range(hp, N - len(self._tail)):
            r = start + t - s_old
            if r >= plan_end_old:
                break  # rows from here on: the feedback law
            row_v = list(v_old[r])
            row_K = [[Fraction(0)] * (t * n_w) for _ in range(n_u)]
            for i in range(n_u):
                for j, g in enumerate(K_old[r][i]):
                    if not g:
                        continue
                    b = s_old + j // n_w  # the disturbance's absolute time
                    if b < k:
                        row_v[i] += g * exact_value(self.ws[b][j % n_w])
                    else:
                        row_K[i][(b - start) * n_w + j % n_w] = g
            v[t], K[t] = row_v, row_K
        return self._with_feedback(v, K, x_start, past_w)

    def observe(self, u, x_next, tol: float = MODEL_TOL) -> np.ndarray:
        """Record the applied input and the next observed state; returns the disturbance
        inferred from the model (``C w = x' - A x - B u - c``, least squares, clipped into
        ``W``).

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
            self._plan, self._warm, self._strategy = None, [], None
        return w

    # ------------------------------------------------------------------ helpers

    def _safe_plan(self, x, H: int) -> np.ndarray:
        """``spec.safe_action`` applied along the nominal (w = 0) prediction."""
        return self._then_safe(x, None, H)

    def _then_safe(self, x, first, H: int) -> np.ndarray:
        """``first`` (or the safe action when ``None``), then ``spec.safe_action`` along the
        nominal (w = 0) prediction: an (H, n_u) plan.

        The prediction is exact (rationals from the observed floats): the safe action's
        stopping input is matched to the speed it stops, and a float prediction's absolute
        error (1e-16 of the speed it started from) would exceed the creep speed that the
        stopping input leaves after two steps, reversing the car by 1e-17 m/s."""
        plan = np.zeros((H, self.system.n_u))
        xk = [exact_value(v) for v in x]
        for t in range(H):
            a = first if (t == 0 and first is not None) else \
                self.spec.safe_action(np.array([float(v) for v in xk]))
            plan[t] = self._clip(np.asarray(a, float).reshape(1, -1))[0]
            xk = self._step_nominal(xk, plan[t])
        return plan

    def _step_nominal(self, x: list[Fraction], u) -> list[Fraction]:
        """The model's next state with w = 0, exactly."""
        sysm = self.system
        uu = [exact_value(v) for v in u]
        return [sum((a * xi for a, xi in zip(sysm.A_exact[r], x, strict=True)), Fraction(0))
                + sum((b * ui for b, ui in zip(sysm.B_exact[r], uu, strict=True)), Fraction(0))
                + sysm.c_exact[r] for r in range(sysm.n_x)]

    def _shifted(self, x) -> tuple[list[tuple] | None, int]:
        """The previous plan without its executed first input, with the safe action appended
        (the recursive-feasibility candidate of the module docstring), exact, and the row
        from which it follows the safe law.

        The rows that followed the safe action are recomputed along the nominal (w = 0)
        prediction from ``x``: in a model-exact world that reproduces them exactly (the
        safe action depends only on what the disturbance cannot move), and in a world with
        float noise in the observation it keeps, e.g., a stopping input matched to the speed
        actually reached, where a stale one could reverse the car by 1e-16 m/s."""
        if self._plan is None:
            return None, 0
        H = self.config.horizon
        keep = max(self._safe_from - 1, 0)
        rest = [tuple(r) for r in self._plan[1:1 + keep]]
        xk = [exact_value(v) for v in x]
        for row in rest:
            xk = self._step_nominal(xk, row)
        rows = rest + [tuple(Fraction(float(v)) for v in r)
                       for r in self._then_safe(xk, None, H - len(rest))]
        return rows, keep

    def _clip(self, plan) -> np.ndarray:
        """An (H, n_u) plan clipped into the input sets."""
        return np.clip(np.array(plan, float, ndmin=2), *self._u_lim)

    def _clip_w(self, w) -> np.ndarray:
        return np.clip(np.array(w, float), *self._w_lim)


def _dyadic(c: Fraction, bits: int = _ROUND_BITS) -> Fraction:
    """``c`` to the nearest multiple of ``2**-bits``: a binary float, with a short
    denominator (exact checks slow down on 53-bit ones: 100 ms instead of 5 ms per window)."""
    return Fraction(round(c * 2**bits), 2**bits)


def _strategy_json(v, K) -> dict:
    """An affine strategy as JSON: exact rationals as strings (``str(Fraction)``)."""
    return {"v": [[str(c) for c in row] for row in v],
            "K": [[[str(g) for g in r] for r in Kk] for Kk in K]}


def _fmt(row: Sequence[Fraction]) -> str:
    return "(" + ", ".join(str(v) for v in row) + ")"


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


def _first_future_instance(phi: Formula, system: LinearSystem, hp: int) -> int:
    """The first time ``t`` at which an instance of ``phi`` reads a value not yet executed
    when ``hp`` steps are: a state at step ``> hp`` or an input/disturbance at step ``>= hp``.
    Earlier instances read only the executed past (data)."""
    players = set(system.inputs) | set(system.disturbances)
    first = None
    for p, ts in read_times(phi).items():
        for s in ts:
            t = hp - s if any(n in players for n in p.signals) else hp + 1 - s
            first = t if first is None else min(first, t)
    return max(0, hp + 1 if first is None else first)
