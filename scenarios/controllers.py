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
the next observation. The command is clipped to ``[a_min, a_max]``.

Every call into user code goes through :func:`call_user`: its stdout goes to stderr, and an
exception, a ``sys.exit``, a call longer than the time guard (:data:`USER_TIMEOUT_S`, 5 s per
call; ``--user-timeout``) or a command that is not one finite real number
(:func:`_acceleration`) is a :class:`UserCodeError` naming the object, the call and the file
and line. ``rhsim run`` exits 2 on one raised while the code is imported or built, 1 on one
raised during the episode (:func:`scenarios.episode.run_episode` then keeps the steps run).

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

import contextlib
import hashlib
import importlib
import importlib.util
import inspect
import math
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from synth.errors import ProblemError

__all__ = ["Action", "Controller", "EgoController", "IdmController", "RhcController",
           "USER_TIMEOUT_S", "UserCodeError", "UserCodeTypeError", "UserController",
           "call_user", "check_user_timeout", "is_user_ref", "load_object", "make_controller",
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


#: The default wall-clock limit [s] of one call into user code (the import of its file, building
#: it, ``reset``, ``act``, ``observe``, the adversary's call); ``--user-timeout`` sets another.
USER_TIMEOUT_S = 5.0
#: The largest time guard accepted [s].
MAX_USER_TIMEOUT_S = 3600.0


class UserCodeError(ProblemError):
    """User code (a ``--controller`` or ``--adversary`` object) failed: it raised, called
    ``sys.exit``, overran its time guard or returned something that is not an acceleration.
    The message is one line naming the object, the call and, for an exception, the file and
    line it was raised at; ``traceback_text`` holds the full traceback (``rhsim run
    --debug`` prints it)."""

    def __init__(self, message: str, key: str, traceback_text: str = ""):
        super().__init__(message, key=key)
        self.traceback_text = traceback_text


class UserCodeTypeError(UserCodeError, TypeError):
    """User code returned a value of the wrong type or shape (also a ``TypeError``)."""


class _Overrun(BaseException):
    """Raised inside user code by the time guard's alarm (a BaseException, so that the user's
    ``except Exception`` does not swallow it)."""


def check_user_timeout(value, flag: str = "--user-timeout") -> float:
    """A time guard [s]: a finite number in (0, :data:`MAX_USER_TIMEOUT_S`]."""
    try:
        t = float(value)
    except (TypeError, ValueError):
        raise ProblemError(f"{flag}: expected a number of seconds, got {value!r}",
                           key=flag.lstrip("-")) from None
    if not (math.isfinite(t) and 0 < t <= MAX_USER_TIMEOUT_S):
        raise ProblemError(f"{flag}: must be in (0, {MAX_USER_TIMEOUT_S:g}] s, got {value!r}",
                           key=flag.lstrip("-"))
    return t


def call_user(what: str, key: str, timeout: float, fn, *args, user_file: str | None = None):
    """``fn(*args)`` -- a call into user code -- with its stdout sent to stderr (so ``--json``
    output stays one object) and every way out of it made a :class:`UserCodeError` naming
    ``what`` (``"--controller 'x.py:C': act()"``): an exception (with the file and line it
    came from, preferring the frames of ``user_file``), ``SystemExit`` (``sys.exit`` in user
    code is not the end of rhsim) and a call longer than ``timeout`` seconds.

    The time guard is ``signal.setitimer`` on the main thread: the alarm raises inside the
    user's own code, so nothing of it keeps running after the error (a thread with a join
    timeout would leave the call running, still mutating the user's object and holding a
    CPU core a sweep worker needs). A running alarm of the caller (pytest-timeout's, say) is
    restored afterwards with its remaining time. The limit of the alarm: a single long call
    into C (one huge numpy operation) is interrupted only when it returns to Python. Off the
    main thread (where signals cannot be set: a gymnasium env driven from a thread) the call
    runs in a daemon thread joined with the timeout; on an overrun that thread is abandoned.
    ``KeyboardInterrupt`` passes through."""
    with contextlib.redirect_stdout(sys.stderr):
        try:
            if threading.current_thread() is threading.main_thread():
                return _call_with_alarm(timeout, fn, args)
            return _call_in_thread(timeout, fn, args)
        except _Overrun:
            raise UserCodeError(f"{what} took longer than {timeout:g} s (the time guard on "
                                "each call of user code; --user-timeout SECONDS sets it)",
                                key=key) from None
        except SystemExit as exc:
            raise UserCodeError(f"{what} called sys.exit({exc.code!r}); user code must return "
                                "(or raise), not exit", key=key,
                                traceback_text=traceback.format_exc()) from None
        except UserCodeError:
            raise
        except Exception as exc:  # noqa: BLE001 -- reported as the user's error
            msg = " ".join(str(exc).split())[:300]
            at = _where(exc, user_file)
            raise UserCodeError(f"{what} raised {type(exc).__name__}"
                                f"{': ' + msg if msg else ''}{' (at ' + at + ')' if at else ''}",
                                key=key, traceback_text=traceback.format_exc()) from None


def _call_with_alarm(timeout: float, fn, args):
    def alarm(signum, frame):
        raise _Overrun

    old_handler = signal.signal(signal.SIGALRM, alarm)
    old_delay, old_interval = signal.setitimer(signal.ITIMER_REAL, timeout)
    t0 = time.monotonic()
    try:
        return fn(*args)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old_handler)
        if old_delay > 0:  # the caller's alarm, re-armed with what was left of it
            left = old_delay - (time.monotonic() - t0)
            signal.setitimer(signal.ITIMER_REAL, max(left, 1e-3), old_interval)


def _call_in_thread(timeout: float, fn, args):
    box: dict = {}

    def target():
        try:
            box["value"] = fn(*args)
        except BaseException as exc:  # noqa: BLE001 -- re-raised in the caller's thread
            box["error"] = exc

    t = threading.Thread(target=target, name="rhsim-user-code", daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        raise _Overrun
    if "error" in box:
        raise box["error"]
    return box.get("value")


def _where(exc: BaseException, user_file: str | None) -> str:
    """``file:line`` where ``exc`` was raised: the deepest frame in ``user_file`` if any, else
    the deepest frame outside this module."""
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename != __file__]
    if user_file is not None:
        mine = [f for f in frames if _same_file(f.filename, user_file)]
        frames = mine or frames
    return f"{frames[-1].filename}:{frames[-1].lineno}" if frames else ""


def _same_file(a: str, b: str) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except (OSError, ValueError):
        return a == b


def _acceleration(value, what: str, key: str) -> float:
    """``value`` -- what user code returned -- as one finite acceleration [m/s^2]: a real
    number (int, float, a numpy real scalar) or a numpy array or list of exactly one real
    number (shape ``()`` or ``(1,)``). Anything else is a :class:`UserCodeTypeError` naming
    what was returned; NaN and infinities a :class:`UserCodeError`."""
    shown = _show(value)
    expected = "a finite real number [m/s^2] (or an array of shape (1,) holding one)"
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.asarray(value, dtype=object) if not isinstance(value, np.ndarray) else value
        if arr.shape not in ((), (1,)):
            raise UserCodeTypeError(f"{what} returned {shown} of shape {arr.shape}; expected "
                                    f"{expected}", key=key)
        value = arr.reshape(-1)[0] if arr.shape else arr[()]
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer,
                                                                     np.floating)):
        raise UserCodeTypeError(f"{what} returned {shown} ({type(value).__name__}); expected "
                                f"{expected}", key=key)
    try:
        a = float(value)
    except OverflowError:
        a = math.inf
    if not math.isfinite(a):
        raise UserCodeError(f"{what} returned {shown}; expected {expected}", key=key)
    return a


def _show(value) -> str:
    text = " ".join(repr(value).split())
    return text if len(text) <= 80 else text[:77] + "..."


def _module_from_file(path: Path, flag: str, timeout: float):
    path = path.resolve()
    key = flag.lstrip("-")
    if not path.is_file():
        raise ProblemError(f"{flag}: {path} is not a file", key=key)
    digest = hashlib.sha256(str(path).encode()).hexdigest()[:12]
    name = f"rhsim_user_{path.stem}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ProblemError(f"{flag}: cannot load {path} as Python", key=key)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # so the user's classes pickle (sweep workers load it the same)
    try:
        call_user(f"{flag}: importing {path}", key, timeout, spec.loader.exec_module, mod,
                  user_file=str(path))
    except BaseException:
        del sys.modules[name]
        raise
    return mod


def load_object(ref: str, flag: str = "--controller", timeout: float = USER_TIMEOUT_S
                ) -> tuple[Any, str | None]:
    """The attribute ``attr`` of ``module:attr`` or ``path/to/file.py:attr`` and the file it
    was loaded from (importing runs under :func:`call_user`)."""
    where, sep, attr = str(ref).rpartition(":")
    key = flag.lstrip("-")
    if not sep or not where or not attr.isidentifier():
        raise ProblemError(f"{flag} {ref!r}: expected module:attr or path/to/file.py:attr",
                           key=key)
    if where.endswith(".py") or "/" in where or Path(where).is_file():
        mod = _module_from_file(Path(where), flag, timeout)
    elif where in sys.modules:  # already imported (or registered by the caller): as it is
        mod = sys.modules[where]
    else:
        try:
            found = importlib.util.find_spec(where)
        except (ImportError, ValueError) as exc:
            raise ProblemError(f"{flag} {ref!r}: cannot import {where!r}: {exc}",
                               key=key) from None
        if found is None:
            raise ProblemError(f"{flag} {ref!r}: cannot import {where!r}: no module named "
                               f"{where!r}", key=key)
        mod = call_user(f"{flag} {ref!r}: importing {where}", key, timeout,
                        lambda: importlib.import_module(where), user_file=found.origin)
    try:
        return getattr(mod, attr), getattr(mod, "__file__", None)
    except AttributeError:
        raise ProblemError(f"{flag} {ref!r}: {where} has no attribute {attr!r}",
                           key=key) from None


def _instantiate(obj, scenario, flag: str, timeout: float, user_file: str | None):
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
    return call_user(f"{flag}: building {getattr(obj, '__name__', obj)!r}", flag.lstrip("-"),
                     timeout, obj, *args, user_file=user_file)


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
    every call through :func:`call_user` (stdout to stderr, exits and exceptions as
    :class:`UserCodeError`, the time guard ``timeout`` [s]), the command one finite number
    (:func:`_acceleration`), clipped to the bounds."""

    def __init__(self, ref: str, scenario, timeout: float = USER_TIMEOUT_S):
        self.ref, self.scenario = ref, scenario
        self.timeout = check_user_timeout(timeout)
        obj, self.file = load_object(ref, "--controller", self.timeout)
        self.inner = _instantiate(obj, scenario, "--controller", self.timeout, self.file)
        if not callable(getattr(self.inner, "act", None)):
            raise ProblemError(f"--controller {ref!r}: the object "
                               f"({type(self.inner).__name__}) has no act(observation) method "
                               "(see scenarios.controllers.Controller)", key="controller")

    def _call(self, name: str, fn, *args):
        return call_user(f"--controller {self.ref!r}: {name}", "controller", self.timeout, fn,
                         *args, user_file=self.file)

    def reset(self, x0, seed: int) -> None:
        reset = getattr(self.inner, "reset", None)
        if callable(reset):
            self._call("reset()", reset, seed)

    def _accel(self, x) -> float:
        a = _acceleration(self._call("act()", self.inner.act, np.array(x, dtype=float)),
                          f"--controller {self.ref!r}: act()", "controller")
        return float(np.clip(a, self.scenario.a_min, self.scenario.a_max))

    def act(self, x) -> Action:
        u, ms = _timed(self._accel, x)
        return Action(u=u, verdict=USER_VERDICT, latency_ms=ms)

    def observe(self, u_applied: float, x_next) -> None:
        observe = getattr(self.inner, "observe", None)
        if callable(observe):
            self._call("observe()", observe, u_applied, np.array(x_next, dtype=float))


def make_user_controller(ref: str, scenario, timeout: float = USER_TIMEOUT_S
                         ) -> UserController:
    """Load and build the controller ``ref`` for ``scenario`` (module docstring), each call
    into it guarded by ``timeout`` seconds."""
    return UserController(ref, scenario, timeout)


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


def make_controller(name: str, scenario, world, spec=None,
                    user_timeout: float = USER_TIMEOUT_S) -> EgoController:
    """The controller ``name`` (:func:`check_controller`) for one episode of ``scenario`` in
    ``world``; ``spec`` is the receding-horizon loop's (default ``scenario.spec()``), and
    ``user_timeout`` [s] the time guard of each call into user code."""
    check_controller(name, scenario)
    if is_user_ref(name):
        return make_user_controller(name, scenario, user_timeout)
    if name == "idm":
        return IdmController(scenario, world)
    spec = spec if spec is not None else scenario.spec()
    return RhcController(scenario.system(), spec, scenario.rhc_config())


class _UserAdversary:
    """A loaded adversary with the loop's checks: every call through :func:`call_user`, the
    command one finite number (:func:`_acceleration`), clipped, never reversing."""

    def __init__(self, ref: str, scenario, timeout: float = USER_TIMEOUT_S):
        self.ref, self.scenario = ref, scenario
        self.timeout = check_user_timeout(timeout)
        obj, self.file = load_object(ref, "--adversary", self.timeout)
        self.inner = _instantiate(obj, scenario, "--adversary", self.timeout, self.file)
        if not callable(self.inner) or not callable(getattr(self.inner, "reset", None)):
            raise ProblemError(f"--adversary {ref!r}: the object ({type(self.inner).__name__})"
                               " needs reset(seed) and __call__(k, obs, plan) (see "
                               "scenarios.adversaries.Adversary)", key="adversary")

    def _call(self, name: str, fn, *args):
        return call_user(f"--adversary {self.ref!r}: {name}", "adversary", self.timeout, fn,
                         *args, user_file=self.file)

    def reset(self, seed: int) -> None:
        self._call("reset()", self.inner.reset, seed)

    def __call__(self, k, obs, plan) -> float:
        from .adversaries import feasible_accel

        w = _acceleration(self._call("__call__()", self.inner, k, np.array(obs, dtype=float),
                                     plan), f"--adversary {self.ref!r}: __call__()",
                          "adversary")
        sc = self.scenario
        return feasible_accel(w, obs[2], (sc.al_min, sc.al_max), sc.period)


def make_user_adversary(ref: str, scenario, seed: int | None = None,
                        timeout: float = USER_TIMEOUT_S):
    """Load and build the adversary ``ref`` for ``scenario``, reset to ``seed`` if given, each
    call into it guarded by ``timeout`` seconds."""
    adv = _UserAdversary(ref, scenario, timeout)
    if seed is not None:
        adv.reset(seed)
    return adv
