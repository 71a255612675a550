"""What the receding-horizon loop guarantees and the finite problem of one step (paper Sec. 4,
"Receding Horizon Controller"): :class:`Spec` and :func:`window_problem`.

Each step ``k`` the loop turns the observed state and the last executed steps into a finite
:class:`~synth.Problem` for ``G(G[-H,H] phi)``: the trajectory starts at the state observed
``hp`` steps ago, the executed inputs and disturbances are fixed as degenerate boxes
(``step_bounds``), ``phi`` must hold at every step of the window that its own reads allow, and
a terminal condition closes the window. "No additional machinery is required" (the paper):
the plan is consistent with what already happened because the past is part of the problem.

The assumption constrains only what the environment still chooses: it is hoisted over the
window's *future* instances (those that read a value chosen at or after the current step),
never over instances made only of executed values, so a past that the model reproduces with
float noise (a stopped lead whose inferred speed is -3e-14) cannot make it false and the
window vacuous (proof: docs/design.md, section 'The executed past is data').
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

import synth
from synth.exact import exact_value
from synth.objective import Objective
from synth.stl import Always, Formula, Implies, conj, read_times
from synth.systems import Box, LinearSystem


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
        recursive-feasibility claim (docs/design.md, section 'Recursive feasibility') it must
        not depend on the state coordinates the disturbance moves.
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
        (:mod:`mpc.tiers.reactive`). With a terminal set that is robustly invariant under it (the
        platoon's, :mod:`scenarios.library`), a certified reactive step makes the next one
        certifiable.
    objective : synth.objective.Objective, optional
        What the loop optimizes: each window minimizes it over its planned steps along the
        nominal run (:func:`window_problem`), and the dominant tier applies the first input
        of the objective-best certified plan (optimal eps-CEGIS, ``synth.solvers.eps_cegis``);
        ``preferred`` is then only a warm start. ``None``: the first certified hint is applied.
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
    objective: Objective | None = None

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
        return _memo(self, system, ("lookahead",),
                     lambda: _reads_players(self.terminal, system))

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
        return _memo(self, system, ("assume", hp, H),
                     lambda: self._window_assumption(system, hp, H))

    def _window_assumption(self, system: LinearSystem, hp: int, H: int) -> Formula | None:
        N = hp + H + self.lookahead(system)
        first = _first_future_instance(self.assume, system, hp)
        last = N - _reads_players(self.assume, system)
        return Always(first, last, self.assume) if first <= last else None

    def window_formula(self, system: LinearSystem, hp: int, H: int) -> Formula:
        """The formula of a window of ``hp`` executed and ``H`` planned steps (states
        ``0 .. hp+H``, plus the terminal's look-ahead): ``G_future assume -> (G guarantee &
        terminal at the end of the plan)``."""
        return _memo(self, system, ("formula", hp, H),
                     lambda: self._window_formula(system, hp, H))

    def _window_formula(self, system: LinearSystem, hp: int, H: int) -> Formula:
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
    """The finite problem for ``G[-H,H] phi`` at one step (module docstring): the window
    starts at ``x_start`` with the executed ``past_u`` (hp, n_u) and ``past_w`` (hp, n_w)
    fixed, then ``horizon`` free steps, then the terminal's look-ahead with the input fixed to
    ``spec.tail``. Floats enter as the binary numbers they are. A pure function of its
    arguments: the loop, the worst-case adversary and ``rhsim audit`` build their windows
    with it.

    What depends only on ``(system, spec, horizon, eps, hp)`` -- the window's formula, its
    objective, the checks of the formula, bounds and objective -- is made and checked once
    (a prototype problem, kept per layout); each call fills in the numbers
    (:meth:`synth.Problem.with_data`: ``x0`` and the step bounds, checked as the constructor
    checks them)."""
    past_u = np.asarray(past_u, float).reshape(-1, system.n_u)
    past_w = np.asarray(past_w, float).reshape(-1, system.n_w)
    hp = len(past_u)
    M = spec.lookahead(system)
    fixed = {}
    for t in range(hp):
        for i, n in enumerate(system.inputs):
            fixed[(n, t)] = _point(past_u[t, i])
        for i, n in enumerate(system.disturbances):
            fixed[(n, t)] = _point(past_w[t, i])
    x0 = [exact_value(v) for v in x_start]
    key = ("problem", horizon, type(eps), eps, hp)
    try:
        hash(key)
    except TypeError:  # not a number: the constructor says what is wrong
        key = None
    hit = None if key is None else _memo(spec, system, key, lambda: None)
    if hit is not None and hit[1] == _snapshot(spec.bounds):  # (changed in place: anew)
        proto = hit[0]
        fixed.update(hit[2])  # the look-ahead's inputs: the prototype's own (checked) sets
        return proto.with_data(x0, fixed)
    for t in range(hp + horizon, hp + horizon + M):
        for i, n in enumerate(system.inputs):
            fixed[(n, t)] = _point(spec.tail[i])
    objective = None if spec.objective is None else spec.objective.over(hp, hp + horizon)
    problem = synth.Problem(system=system, x0=x0, bounds=spec.bounds,
                            formula=spec.window_formula(system, hp, horizon),
                            horizon=hp + horizon + M, eps=eps, step_bounds=fixed,
                            objective=objective)
    if key is not None:
        tail = {k: problem.step_bounds[k] for t in range(hp + horizon, hp + horizon + M)
                for k in ((n, t) for n in system.inputs)}
        _memo_set(spec, system, key, (problem, _snapshot(spec.bounds), tail))
    return problem


def _snapshot(bounds) -> tuple:
    """The bounds mapping's contents as comparable values (a list or array as a tuple of
    its numbers, a choices table as its items): a prototype serves only the bounds it was
    checked with."""
    def norm(v):
        if isinstance(v, np.ndarray):
            return ("array", tuple(v.tolist()))
        if isinstance(v, (list, tuple)):
            return ("seq", tuple(norm(x) for x in v))
        if isinstance(v, Mapping):
            return ("map", tuple((k, norm(x)) for k, x in v.items()))
        return (type(v), v)
    return tuple((k, norm(v)) for k, v in bounds.items())


def _point(v) -> Box:
    """A float as the binary number it is (not its decimal repr), as a degenerate Box; the
    values a loop's past repeats step after step are made once (kept by value: numbers that
    compare equal are the same rational, -0.0 == 0.0 being 0)."""
    key = (type(v), v)  # (typed: True == 1, but a bool is refused)
    try:
        got = _POINTS.get(key)
    except TypeError:  # unhashable: not a number (exact_value says so)
        got = None
    if got is None:
        x = exact_value(v)
        got = Box(x, x)
        if len(_POINTS) >= _POINTS_MAX:
            _POINTS.clear()
        _POINTS[key] = got
    return got


_POINTS: dict = {}
_POINTS_MAX = 4096

#: Per (spec, system) and a key: what a window's layout determines (the look-ahead, the
#: window's formula and assumption, the prototype problem). Keyed by identity (a Spec holds
#: callables and mappings), each entry holding its spec and system so that neither id is
#: reused while it is kept.
_MEMO: dict = {}
_MEMO_MAX = 512


def _memo(spec, system, key: tuple, make):
    k = (id(spec), id(system), key)
    hit = _MEMO.get(k)
    if hit is not None and hit[0] is spec and hit[1] is system:
        return hit[2]
    value = make()
    if value is not None:
        _memo_set(spec, system, key, value)
    return value


def _memo_set(spec, system, key: tuple, value) -> None:
    if len(_MEMO) >= _MEMO_MAX:
        _MEMO.pop(next(iter(_MEMO)))
    _MEMO[(id(spec), id(system), key)] = (spec, system, value)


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


__all__ = ["Spec", "window_problem"]
