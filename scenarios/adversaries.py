"""Seeded adversaries: the lead car's acceleration, chosen each policy step.

An adversary is any object with ``reset(seed)`` and ``__call__(k, obs, plan) -> float``
(:class:`Adversary`). ``k`` is the policy step index, ``obs`` the current observation
``(gap [m], v_ego [m/s], v_lead [m/s])`` and ``plan`` the ego's currently planned input
sequence (shape (H,) [m/s^2]) or None; the adversaries here ignore ``plan``.

Every adversary returns an acceleration inside its ``bounds`` that never makes the lead reverse
within the step: ``w >= -v_lead / T`` (so the lead stops exactly at the end of the step at the
latest and the world's linear model stays exact), and ``w <= (v_max - v_lead) / T`` (so the
lead stays under highway-env's soft MAX_SPEED, 40 m/s, where the model is also exact); see
:func:`feasible_accel`. All randomness goes through ``numpy.random.default_rng(seed)`` held by
the instance and re-created by ``reset``; there is no global state, so the same seed gives the
same sequence of commands for the same observations.

Build one by name with :func:`make_adversary`; the registry :data:`ADVERSARIES` maps names to
factories ``factory(bounds, period, **params) -> Adversary``.

Hook for ``worst-case``: it will pick ``w`` by asking the synthesizer's counterexample oracle
for the disturbance that falsifies the ego's ``plan`` (hence the ``plan`` argument). It is not
implemented here; when it is, register it with ``register_adversary("worst-case", factory)``.
Until then :func:`make_adversary` says so explicitly instead of "unknown name".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from mpc.loop import window_problem
from synth.errors import BoundsError, ProblemError
from synth.oracles import worst_disturbance

__all__ = [
    "ADVERSARIES",
    "Adversary",
    "AdversaryFactory",
    "HardBrake",
    "RandomAccel",
    "StopAndGo",
    "feasible_accel",
    "make_adversary",
    "register_adversary",
]

# The worst-case adversary's time limit per step for its oracle query [ms] (it then brakes).
WORST_CASE_STEP_TIMEOUT_MS = 2000
V_MAX = 40.0  # [m/s] highway-env's Vehicle.MAX_SPEED (soft): above it the model is not exact


@runtime_checkable
class Adversary(Protocol):
    """Chooses the lead's acceleration [m/s^2] each policy step."""

    def reset(self, seed: int) -> None:
        """Start a new episode; all randomness is re-drawn from ``default_rng(seed)``."""
        ...

    def __call__(self, k: int, obs: np.ndarray, plan: Sequence[float] | None) -> float:
        """The lead's acceleration for step ``k`` given ``obs = (gap, v, vl)``."""
        ...


AdversaryFactory = Callable[..., Adversary]


def feasible_accel(w: float, v_lead: float, bounds: tuple[float, float], period: float,
                   v_max: float = V_MAX, v_min: float = 0.0) -> float:
    """Clip ``w`` [m/s^2] to ``bounds`` and to ``[(v_min - v_lead)/T, (v_max - v_lead)/T]``.

    With ``bounds`` containing 0 and ``v_min <= v_lead <= v_max`` the result keeps the lead's
    speed in ``[v_min, v_max]`` over the step (with ``v_min = 0``: it never reverses); a speed
    outside that range is not pushed back, only kept from moving further out.
    """
    lo, hi = bounds
    v = max(float(v_lead), 0.0)
    lo = max(lo, min((v_min - v) / period, 0.0))
    hi = min(hi, max((v_max - v) / period, 0.0))
    return float(min(max(float(w), lo), hi))


def _check(bounds: tuple[float, float], period: float) -> tuple[tuple[float, float], float]:
    try:
        lo, hi = (float(b) for b in bounds)
    except (TypeError, ValueError) as e:
        raise BoundsError(f"adversary bounds must be a pair (lo, hi) [m/s^2], got {bounds!r}"
                          ) from e
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= 0.0 <= hi and lo < hi):
        raise BoundsError(f"adversary bounds must be finite with lo <= 0 <= hi, lo < hi "
                          f"[m/s^2], got {bounds!r}")
    if not (math.isfinite(period) and period > 0):
        raise ProblemError(f"period must be a positive duration [s], got {period!r}",
                           key="period")
    return (lo, hi), float(period)


def _steps(name: str, r: tuple[int, int]) -> tuple[int, int]:
    a, b = (int(x) for x in r)
    if not 0 <= a <= b:
        raise ProblemError(f"{name} must be a step range (lo, hi) with 0 <= lo <= hi, got {r!r}",
                           key=name)
    return a, b


@dataclass(slots=True)
class HardBrake:
    """Cruise (``w = 0``) until a seeded step ``k_brake``, then full braking (``bounds[0]``,
    clamped so the lead stops without reversing) for the rest of the episode.

    ``k_brake`` is uniform on the integers of ``brake_steps`` (inclusive) [policy steps].
    """

    bounds: tuple[float, float]  # [m/s^2]
    period: float  # [s] T
    brake_steps: tuple[int, int] = (5, 25)  # [policy steps]
    v_max: float = V_MAX  # [m/s]
    v_min: float = 0.0  # [m/s]
    k_brake: int = field(init=False, default=-1)

    def __post_init__(self) -> None:
        self.bounds, self.period = _check(self.bounds, self.period)
        self.brake_steps = _steps("brake_steps", self.brake_steps)
        self.reset(0)

    def reset(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        lo, hi = self.brake_steps
        self.k_brake = int(rng.integers(lo, hi + 1))

    def __call__(self, k: int, obs: np.ndarray, plan: Sequence[float] | None = None) -> float:
        w = self.bounds[0] if k >= self.k_brake else 0.0
        return feasible_accel(w, obs[2], self.bounds, self.period, self.v_max, self.v_min)


@dataclass(slots=True)
class StopAndGo:
    """Alternating phases of full braking (``bounds[0]``) and full acceleration
    (``bounds[1]``), starting with braking after a seeded cruise.

    The first phase starts at a seeded step in ``start_steps``; each phase lasts a seeded
    number of policy steps in ``phase_steps`` (both inclusive ranges, drawn once per phase from
    the instance's generator, in order). The command is clamped by :func:`feasible_accel`, so a
    long braking phase ends in a standstill rather than reversing.
    """

    bounds: tuple[float, float]  # [m/s^2]
    period: float  # [s] T
    start_steps: tuple[int, int] = (0, 10)  # [policy steps]
    phase_steps: tuple[int, int] = (5, 15)  # [policy steps]
    v_max: float = V_MAX  # [m/s]
    v_min: float = 0.0  # [m/s]
    _rng: np.random.Generator = field(init=False, repr=False, default=None)
    _switches: list[int] = field(init=False, repr=False, default_factory=list)

    def __post_init__(self) -> None:
        self.bounds, self.period = _check(self.bounds, self.period)
        self.start_steps = _steps("start_steps", self.start_steps)
        self.phase_steps = _steps("phase_steps", self.phase_steps)
        if self.phase_steps[0] < 1:
            raise ProblemError(f"phase_steps must be >= 1, got {self.phase_steps!r}",
                               key="phase_steps")
        self.reset(0)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)
        lo, hi = self.start_steps
        self._switches = [int(self._rng.integers(lo, hi + 1))]  # start of phase i

    def _phase(self, k: int) -> int:
        """Index of the phase containing step k (-1 = the initial cruise)."""
        lo, hi = self.phase_steps
        while self._switches[-1] <= k:  # draw phases lazily, always in the same order
            self._switches.append(self._switches[-1] + int(self._rng.integers(lo, hi + 1)))
        return sum(1 for s in self._switches if s <= k) - 1

    def __call__(self, k: int, obs: np.ndarray, plan: Sequence[float] | None = None) -> float:
        i = self._phase(k)
        w = 0.0 if i < 0 else (self.bounds[0] if i % 2 == 0 else self.bounds[1])
        return feasible_accel(w, obs[2], self.bounds, self.period, self.v_max, self.v_min)


@dataclass(slots=True)
class RandomAccel:
    """Independent uniform accelerations on ``bounds`` each step (then :func:`feasible_accel`).

    One draw per call, so the sequence depends only on the seed and the number of calls.
    """

    bounds: tuple[float, float]  # [m/s^2]
    period: float  # [s] T
    v_max: float = V_MAX  # [m/s]
    v_min: float = 0.0  # [m/s]
    _rng: np.random.Generator = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        self.bounds, self.period = _check(self.bounds, self.period)
        self.reset(0)

    def reset(self, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def __call__(self, k: int, obs: np.ndarray, plan: Sequence[float] | None = None) -> float:
        w = self._rng.uniform(*self.bounds)
        return feasible_accel(w, obs[2], self.bounds, self.period, self.v_max, self.v_min)


class WorstCase:
    """Each step, the lead acceleration of the disturbance sequence that most lowers the
    robustness of the ego's current plan over the next H steps -- found with the
    synthesizer's own optimization oracle (:func:`synth.oracles.worst_disturbance`).

    Needs the controller's plan; with no plan (a fallback step) it assumes the ego repeats its
    last input. Kept within the lead's bounds and never reversing (``feasible_accel``).
    """

    def __init__(self, bounds, period, *, system, spec, horizon: int, ego_bounds,
                 timeout_ms: int = WORST_CASE_STEP_TIMEOUT_MS, v_max: float = V_MAX,
                 v_min: float = 0.0):
        self.bounds, self.period = tuple(bounds), float(period)
        self.v_min, self.v_max = float(v_min), float(v_max)
        self.system, self.H = system, int(horizon)
        self.timeout_ms = timeout_ms
        # the lead's goal is the run's spec: the guarantee over the next H steps (the
        # controller's terminal condition and its look-ahead are the controller's device),
        # over the ego's and the lead's own bounds
        self.spec = dataclasses.replace(spec, terminal=None, tail=None,
                                        bounds={"a": ego_bounds, "al": list(self.bounds)})

    def reset(self, seed: int) -> None:  # deterministic: the oracle has no randomness
        self._last_u = 0.0

    def __call__(self, k, obs, plan) -> float:
        H = self.H
        if plan is None:
            plan = np.full((H, 1), self._last_u)
        plan = np.asarray(plan, float).reshape(-1, 1)[:H]
        if len(plan) < H:
            plan = np.vstack([plan, np.repeat(plan[-1:], H - len(plan), axis=0)])
        self._last_u = float(plan[0, 0])
        problem = window_problem(self.system, self.spec, H, None, obs)
        w, _ = worst_disturbance(problem, plan, timeout_ms=self.timeout_ms)
        w0 = self.bounds[0] if w is None else float(w[0, 0])
        return feasible_accel(w0, obs[2], self.bounds, self.period, self.v_max, self.v_min)


def _worst_case(bounds, period, **params) -> Adversary:
    """``worst-case``: the synthesizer's optimization oracle against the ego's plan
    (:class:`WorstCase`; the episode passes the model and the spec it needs)."""
    needed = ("system", "spec", "horizon", "ego_bounds")
    missing = [k for k in needed if k not in params]
    if missing:
        raise ProblemError(f"adversary 'worst-case' needs the controller's model and spec: "
                           f"missing {', '.join(missing)} (scenarios.episode.build_adversary "
                           f"passes them)", key="adversary")
    return WorstCase(bounds, period, **params)


ADVERSARIES: dict[str, AdversaryFactory] = {
    "hard-brake": HardBrake,
    "stop-and-go": StopAndGo,
    "random": RandomAccel,
    "worst-case": _worst_case,
}
"""Registered adversaries: name -> ``factory(bounds, period, **params)``."""


def register_adversary(name: str, factory: AdversaryFactory) -> None:
    """Add (or replace) a named adversary factory ``factory(bounds, period, **params)``."""
    if not isinstance(name, str) or not name:
        raise ProblemError(f"adversary name must be a non-empty string, got {name!r}",
                           key="adversary")
    ADVERSARIES[name] = factory


def make_adversary(name: str, bounds: tuple[float, float], period: float, *,
                   seed: int | None = None, **params) -> Adversary:
    """Build the adversary registered as ``name`` (see :data:`ADVERSARIES`), reset to ``seed``
    when given.

    Raises
    ------
    ProblemError (a ValueError)
        for an unknown name (the message lists the known ones), or a planned but unimplemented
        one such as ``worst-case``.
    """
    factory = ADVERSARIES.get(name)
    if factory is None:
        known = ", ".join(sorted(ADVERSARIES))
        raise ProblemError(f"unknown adversary {name!r}; known adversaries: {known}",
                           key="adversary")
    adv = factory(bounds, period, **params)
    if seed is not None:
        adv.reset(seed)
    return adv
