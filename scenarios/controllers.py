"""The ego's controllers behind one interface, and user code in the loop.

Every controller an episode runs is an :class:`EgoController`: ``reset(x0, seed)`` before the
first step, ``act(x) -> Action`` each step (the command ``u`` and what the step produced: its
verdict, latency, oracle calls, the plan the adversary may read and, for the receding-horizon
loop, its :class:`mpc.loop.StepRecord`) and ``observe(u_applied, x_next)`` after the world
moved. :class:`RhcController` adapts :class:`mpc.loop.RecedingHorizon`, :class:`IdmController`
is highway-env's IDM and :class:`UserController` wraps your own object;
:func:`make_controller` builds any of them by name.

Your own ego controller or lead adversary is named on the command line:

``rhsim run follow --controller my_ctrl.py:LQR`` (or ``--controller package.module:attr``)
loads ``attr`` from the file or module. It may be

- a **class** or a **factory function**: called as ``attr(scenario)`` when it takes one
  argument (a :class:`scenarios.library.Scenario`, with the bounds ``a_min``, ``a_max``, the
  period ``scenario.period`` [s], ``d_safe``, ...) or as ``attr()`` when it takes none;
- an **instance** (any other object), used as it is.

The object must satisfy :class:`Controller`: ``act(observation) -> acceleration`` with the
observation the numpy array ``(gap [m], v [m/s], vl [m/s])`` the ego sees and the acceleration
in m/s^2; ``reset(seed)`` is optional and called at the start of each episode, and so is
``observe(u_applied, observation)``, called after each step with the command as applied and
the next observation. The command is clipped to ``[a_min, a_max]``; a non-finite command is an
error naming the controller.

``--adversary my_adv.py:Lead`` works the same way for the lead; the object satisfies
:class:`scenarios.adversaries.Adversary`: ``reset(seed)`` and ``__call__(k, obs, plan) ->
acceleration`` (``k`` the policy step, ``obs`` as above, ``plan`` always ``None`` for a user
controller, else the ego's planned inputs). Its command is clipped to ``[al_min, al_max]`` and
to what keeps the lead from reversing (:func:`scenarios.adversaries.feasible_accel`).

A user controller's steps carry the verdict ``"user"``: nothing about them is certified, and
``rhsim audit`` counts them as uncertified. The run's summary names what ran (``controller``
and ``adversary`` are the references as given).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from synth.errors import ProblemError

__all__ = ["Action", "Controller", "EgoController", "IdmController", "RhcController",
           "UserController", "is_user_ref", "load_object", "make_controller",
           "make_user_adversary", "make_user_controller"]

#: The verdict of every step a user controller decides (uncertified).
USER_VERDICT = "user"
#: The verdict of every step the IDM baseline decides (uncertified).
IDM_VERDICT = "idm"
#: The bundled controllers by name (anything else with a colon is user code).
CONTROLLERS = ("rhc", "idm")


@dataclass(frozen=True)
class Action:
    """One step of an :class:`EgoController`: the command and what deciding it produced."""

    u: float  # [m/s^2] the commanded ego acceleration (the world clips it to the bounds)
    verdict: str  # mpc.loop.Decision for the receding-horizon loop, else "idm" / "user"
    latency_ms: float  # [ms] the time act() took
    oracle_calls: int = 0
    plan: np.ndarray | None = None  # the planned inputs the adversary may read
    note: str = ""  # why the step fell back, if it did
    record: Any = None  # the mpc.loop.StepRecord of a receding-horizon step


@runtime_checkable
class EgoController(Protocol):
    """The one interface every ego controller of an episode implements (module docstring)."""

    def reset(self, x0: np.ndarray, seed: int) -> None:
        """Start an episode at the observed state ``x0``."""
        ...

    def act(self, x: np.ndarray) -> Action:
        """The command for the observed state ``x = (gap, v, vl)``."""
        ...

    def observe(self, u_applied: float, x_next: np.ndarray) -> None:
        """The command as the world applied it and the state it led to."""
        ...


@runtime_checkable
class Controller(Protocol):
    """What your own ego controller implements: ``act((gap, v, vl)) -> acceleration
    [m/s^2]``.

    Optionally ``reset(seed: int) -> None``, called before each episode, and
    ``observe(u_applied, observation) -> None``, called after each step (not part of the
    runtime check, so a plain object with ``act`` qualifies). :class:`UserController` makes
    it an :class:`EgoController`."""

    def act(self, observation: np.ndarray) -> float:
        """The ego's acceleration [m/s^2] for the observation ``(gap [m], v [m/s], vl
        [m/s])``."""
        ...


def is_user_ref(name: str) -> bool:
    """``module:attr`` or ``path/to/file.py:attr`` (bundled names have no colon)."""
    return isinstance(name, str) and ":" in name


def _module_from_file(path: Path, flag: str):
    path = path.resolve()
    if not path.is_file():
        raise ProblemError(f"{flag}: {path} is not a file", key=flag.lstrip("-"))
    digest = hashlib.sha256(str(path).encode()).hexdigest()[:12]
    name = f"rhsim_user_{path.stem}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ProblemError(f"{flag}: cannot load {path} as Python", key=flag.lstrip("-"))
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # so the user's classes pickle (sweep workers load it the same)
    try:
        spec.loader.exec_module(mod)
    except Exception as exc:
        del sys.modules[name]
        raise ProblemError(f"{flag}: importing {path} failed: {type(exc).__name__}: {exc}",
                           key=flag.lstrip("-")) from exc
    return mod


def load_object(ref: str, flag: str = "--controller") -> Any:
    """The attribute ``attr`` of ``module:attr`` or ``path/to/file.py:attr``."""
    where, sep, attr = str(ref).rpartition(":")
    key = flag.lstrip("-")
    if not sep or not where or not attr.isidentifier():
        raise ProblemError(f"{flag} {ref!r}: expected module:attr or path/to/file.py:attr",
                           key=key)
    if where.endswith(".py") or "/" in where or Path(where).is_file():
        mod = _module_from_file(Path(where), flag)
    else:
        try:
            mod = importlib.import_module(where)
        except ImportError as exc:
            raise ProblemError(f"{flag} {ref!r}: cannot import {where!r}: {exc}",
                               key=key) from None
    try:
        return getattr(mod, attr)
    except AttributeError:
        raise ProblemError(f"{flag} {ref!r}: {where} has no attribute {attr!r}",
                           key=key) from None


def _instantiate(obj, scenario, flag: str):
    """Call a class or factory with ``(scenario)`` or ``()``; return anything else as is."""
    if not (inspect.isclass(obj) or inspect.isfunction(obj) or inspect.ismethod(obj)):
        return obj
    try:
        sig = inspect.signature(obj)
        sig.bind(scenario)
        args = (scenario,)
    except TypeError:
        args = ()
    except ValueError:  # no signature (a builtin): try without arguments
        args = ()
    try:
        return obj(*args)
    except Exception as exc:
        raise ProblemError(f"{flag}: building {getattr(obj, '__name__', obj)!r} failed: "
                           f"{type(exc).__name__}: {exc}", key=flag.lstrip("-")) from exc


def _timed(fn, x) -> tuple[float, float]:
    """``fn(x)`` and the milliseconds it took."""
    t0 = time.perf_counter()
    u = fn(x)
    return u, (time.perf_counter() - t0) * 1000


class RhcController:
    """:class:`mpc.loop.RecedingHorizon` as an :class:`EgoController`: every step certified
    (or counted as a fallback) by the loop's tiers. The loop is built at :meth:`reset`."""

    def __init__(self, system, spec, config):
        self.system, self.spec, self.config = system, spec, config
        self.rhc = None

    def reset(self, x0, seed: int) -> None:
        from mpc.loop import RecedingHorizon

        self.rhc = RecedingHorizon(self.system, self.spec, self.config)
        self.rhc.reset(x0)

    def act(self, x) -> Action:
        u, rec = self.rhc.act(x)
        return Action(u=float(u[0]), verdict=rec.verdict, latency_ms=rec.latency_ms,
                      oracle_calls=rec.oracle_calls, plan=rec.plan, note=rec.note, record=rec)

    def observe(self, u_applied: float, x_next) -> None:
        self.rhc.observe(u_applied, x_next)


class IdmController:
    """highway-env's Intelligent Driver Model for the ego (the baseline a user compares
    with): ``IDMVehicle.acceleration`` with its default parameters and target speed
    ``scenario.v_target``, clipped to the ego's bounds. It reads highway-env's vehicles, so it
    needs the plant ``highway`` (``world`` a :class:`scenarios.highway.World`)."""

    def __init__(self, scenario, world):
        self.world, self.scenario = world, scenario
        self.idm = None

    def reset(self, x0, seed: int) -> None:
        from highway_env.vehicle.behavior import IDMVehicle

        env = self.world.env
        self.idm = IDMVehicle(env.road, env.vehicle.position, 0.0, env.vehicle.speed,
                              target_speed=self.scenario.v_target)

    def _accel(self, x) -> float:
        env = self.world.env
        ego = env.vehicle
        ego.target_speed = self.scenario.v_target
        a = float(self.idm.acceleration(ego_vehicle=ego, front_vehicle=env.lead))
        return float(np.clip(a, self.scenario.a_min, self.scenario.a_max))

    def act(self, x) -> Action:
        u, ms = _timed(self._accel, x)
        return Action(u=u, verdict=IDM_VERDICT, latency_ms=ms)

    def observe(self, u_applied: float, x_next) -> None:
        pass


class UserController:
    """A loaded :class:`Controller` as an :class:`EgoController`, with the loop's checks:
    reset, clip, finite."""

    def __init__(self, ref: str, scenario):
        self.ref, self.scenario = ref, scenario
        self.inner = _instantiate(load_object(ref, "--controller"), scenario, "--controller")
        if not callable(getattr(self.inner, "act", None)):
            raise ProblemError(f"--controller {ref!r}: the object "
                               f"({type(self.inner).__name__}) has no act(observation) method "
                               "(see scenarios.controllers.Controller)", key="controller")

    def reset(self, x0, seed: int) -> None:
        reset = getattr(self.inner, "reset", None)
        if callable(reset):
            reset(seed)

    def _accel(self, x) -> float:
        try:
            a = float(np.asarray(self.inner.act(np.array(x, dtype=float))).reshape(-1)[0])
        except (TypeError, ValueError, IndexError) as exc:
            raise ProblemError(f"--controller {self.ref!r}: act() must return a number [m/s^2]"
                               f": {exc}", key="controller") from None
        if not math.isfinite(a):
            raise ProblemError(f"--controller {self.ref!r}: act() returned {a!r}",
                               key="controller")
        return float(np.clip(a, self.scenario.a_min, self.scenario.a_max))

    def act(self, x) -> Action:
        u, ms = _timed(self._accel, x)
        return Action(u=u, verdict=USER_VERDICT, latency_ms=ms)

    def observe(self, u_applied: float, x_next) -> None:
        observe = getattr(self.inner, "observe", None)
        if callable(observe):
            observe(u_applied, np.array(x_next, dtype=float))


def make_user_controller(ref: str, scenario) -> UserController:
    """Load and build the controller ``ref`` for ``scenario`` (module docstring)."""
    return UserController(ref, scenario)


def check_controller(name: str, scenario) -> None:
    """Raise ProblemError unless ``name`` is a controller ``scenario`` can run: ``rhc``,
    ``idm`` (plant ``highway`` only) or user code ``module:attr``."""
    if name not in CONTROLLERS and not is_user_ref(name):
        raise ProblemError(f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}"
                           " or your own, module:attr or path/to/file.py:attr",
                           key="controller")
    if name == "idm" and scenario.plant == "model":
        raise ProblemError("the idm controller drives highway-env's vehicles: it needs plant "
                           "'highway'", key="controller")


def make_controller(name: str, scenario, world, spec=None) -> EgoController:
    """The controller ``name`` (:func:`check_controller`) for one episode of ``scenario`` in
    ``world``; ``spec`` is the receding-horizon loop's (default ``scenario.spec()``)."""
    check_controller(name, scenario)
    if is_user_ref(name):
        return make_user_controller(name, scenario)
    if name == "idm":
        return IdmController(scenario, world)
    spec = spec if spec is not None else scenario.spec()
    return RhcController(scenario.system(), spec, scenario.rhc_config())


class _UserAdversary:
    """A loaded adversary with the loop's checks: finite, clipped, never reversing."""

    def __init__(self, ref: str, scenario):
        self.ref, self.scenario = ref, scenario
        self.inner = _instantiate(load_object(ref, "--adversary"), scenario, "--adversary")
        if not callable(self.inner) or not callable(getattr(self.inner, "reset", None)):
            raise ProblemError(f"--adversary {ref!r}: the object ({type(self.inner).__name__})"
                               " needs reset(seed) and __call__(k, obs, plan) (see "
                               "scenarios.adversaries.Adversary)", key="adversary")

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)

    def __call__(self, k, obs, plan) -> float:
        from .adversaries import feasible_accel

        try:
            w = float(self.inner(k, np.array(obs, dtype=float), plan))
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"--adversary {self.ref!r}: it must return a number [m/s^2]: "
                               f"{exc}", key="adversary") from None
        if not math.isfinite(w):
            raise ProblemError(f"--adversary {self.ref!r}: returned {w!r}", key="adversary")
        sc = self.scenario
        return feasible_accel(w, obs[2], (sc.al_min, sc.al_max), sc.period)


def make_user_adversary(ref: str, scenario, seed: int | None = None):
    """Load and build the adversary ``ref`` for ``scenario``, reset to ``seed`` if given."""
    adv = _UserAdversary(ref, scenario)
    if seed is not None:
        adv.reset(seed)
    return adv
