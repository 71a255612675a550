"""The checks of a :class:`scenarios.library.Scenario`'s settings, made when it is built (so a
bad ``--set KEY=VALUE`` is reported before an episode starts): :func:`check_settings` on the
flat settings, :func:`check_cross` on the built parts.

Each flat setting has a type and a range; the ranges are what the models and highway-env can carry
(a car's speeds and accelerations, a road a few km long) and what fits in time (steps,
horizon). Errors are :class:`~synth.errors.ProblemError` (``ValueError``) or
:class:`~synth.errors.ProblemTypeError` (also ``TypeError``) with ``key`` the flat setting.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from synth.errors import ProblemError, ProblemTypeError
from synth.solvers.affine import MAX_DEPTH
from synth.validate import MAX_HORIZON, MIN_EPS

#: Policy steps of one episode: each is a synthesis of up to ``budget`` seconds.
MAX_STEPS = 100_000
#: A window of the receding-horizon loop covers the past and the future, ``2 H`` steps.
MAX_SCENARIO_HORIZON = MAX_HORIZON // 2
MAX_FREQUENCY = 1000  # [Hz]
MAX_DISTANCE = 10_000.0  # [m]
MAX_ACCEL = 100.0  # [m/s^2]
MAX_SPEED = 1000.0  # [m/s]
MAX_TIME = 100_000.0  # [s]

# flat setting -> (kind, lo, hi, lo_open, hi_open, unit): kind "int", "float", "bool" or "str"
_RULES: dict[str, tuple] = {
    "steps": ("int", 1, MAX_STEPS, False, False, "steps"),
    "policy_frequency": ("int", 1, MAX_FREQUENCY, False, False, "Hz"),
    "simulation_frequency": ("int", 1, MAX_FREQUENCY, False, False, "Hz"),
    "gap0": ("float", 0.0, MAX_DISTANCE, True, False, "m"),
    "ego_speed0": ("float", 0.0, MAX_SPEED, False, False, "m/s"),
    "lead_speed0": ("float", 0.0, MAX_SPEED, False, False, "m/s"),
    "a_min": ("float", -MAX_ACCEL, 0.0, False, True, "m/s^2"),
    "a_max": ("float", 0.0, MAX_ACCEL, True, False, "m/s^2"),
    "al_min": ("float", -MAX_ACCEL, 0.0, False, False, "m/s^2"),
    "al_max": ("float", 0.0, MAX_ACCEL, False, False, "m/s^2"),
    "d_safe": ("float", 0.0, MAX_DISTANCE, True, False, "m"),
    "d_max": ("float", 0.0, MAX_DISTANCE, False, False, "m"),
    "vl_min": ("float", 0.0, MAX_SPEED, False, False, "m/s"),
    "vl_max": ("float", 0.0, MAX_SPEED, True, False, "m/s"),
    "assume_margin": ("float", 0.0, MAX_SPEED, False, False, "m/s"),
    "v_max": ("float", 0.0, MAX_SPEED, True, False, "m/s"),
    "v_target": ("float", 0.0, MAX_SPEED, False, False, "m/s"),
    "v_cap": ("float", 0.0, MAX_SPEED, True, False, "m/s"),
    "terminal_margin": ("float", 0.0, MAX_DISTANCE, False, False, "m"),
    "terminal_set": ("str", None, None, False, False, ""),
    "horizon": ("int", 1, MAX_SCENARIO_HORIZON, False, False, "steps"),
    "eps": ("float", MIN_EPS, 1000.0, False, False, ""),
    "budget": ("float", 0.0, 3600.0, True, False, "s"),
    "max_calls": ("int", 1, 10**6, False, False, ""),
    "method": ("str", None, None, False, False, ""),
    "reactive": ("bool", None, None, False, False, ""),
    "reactive_depth": ("int", 0, MAX_DEPTH, False, False, ""),
    "adversary": ("str", None, None, False, False, ""),
    "adversary_start": ("int", 0, MAX_STEPS, False, False, "steps"),
    "cut_in_time": ("float", -MAX_TIME, MAX_TIME, False, False, "s"),
    "cut_in_offset": ("float", -MAX_DISTANCE, MAX_DISTANCE, False, False, "m"),
    "cut_in_window": ("float", 0.0, MAX_TIME, False, False, "s"),
    "name": ("str", None, None, False, False, ""),
    "plant": ("str", None, None, False, False, ""),
    "guarantee": ("str", None, None, False, False, ""),
    "assume": ("str", None, None, False, False, ""),
}

# The worlds a scenario can run in: highway-env, or the linear model itself.
PLANTS = ("highway", "model")


def check_scenario(sc) -> None:
    """Every check of ``sc``: :func:`check_settings`, then :func:`check_cross`."""
    check_settings(sc.to_dict())
    check_cross(sc)


def check_settings(settings: Mapping) -> None:
    """Types, finiteness and ranges of every flat setting (``Scenario.to_dict()``, or the flat
    settings a scenario is about to be built from)."""
    for key, (kind, lo, hi, lo_open, hi_open, unit) in _RULES.items():
        v = settings[key]
        _check_type(key, v, kind)
        if key == "name":
            check_name(v)
        if kind in ("int", "float"):
            if kind == "float" and not math.isfinite(v):
                raise ProblemError(f"{key} must be finite, got {v}", key=key)
            bad = v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi)
            if bad:
                left, right = "(" if lo_open else "[", ")" if hi_open else "]"
                u = f" {unit}" if unit else ""
                raise ProblemError(f"{key} must be in {left}{_g(lo)}, {_g(hi)}{right}{u}, got "
                                   f"{_g(v)}", key=key)


def check_cross(sc) -> None:
    """The names and the cross-field sense of ``sc``'s parts: the method, the adversary, the
    plant, the speed ranges, the spec family against the rest
    (:meth:`scenarios.specs.SpecFamily.check`), the rates, the file's formulas, the world."""
    from synth import METHODS

    if sc.method not in METHODS:
        raise ProblemError(f"unknown method {sc.method!r}; expected one of {', '.join(METHODS)}",
                           key="method")
    if sc.method == "naive":
        raise ProblemError("method 'naive' (Alg. 1) needs finite input sets, and the ego's "
                           "acceleration is an interval: use eps-cegis, memoryless or z3-direct",
                           key="method")
    from synth.objective import ObjectiveError

    try:
        sc.family.objective_spec()
    except ObjectiveError as exc:
        raise exc.located(None, "objective") from None
    from .adversaries import ADVERSARIES

    if sc.adversary not in ADVERSARIES and ":" not in sc.adversary:  # ":" = user code
        raise ProblemError(f"unknown adversary {sc.adversary!r}; known adversaries: "
                           f"{', '.join(sorted(ADVERSARIES))}", key="adversary")
    if sc.plant not in PLANTS:
        raise ProblemError(f"unknown plant {sc.plant!r}; expected one of {', '.join(PLANTS)}",
                           key="plant")
    if not sc.al_min < sc.al_max:
        raise ProblemError(f"al_min ({_g(sc.al_min)} m/s^2) must be < al_max "
                           f"({_g(sc.al_max)} m/s^2): the lead's acceleration range",
                           key="al_min")
    if not sc.vl_min < sc.vl_max:
        raise ProblemError(f"vl_min ({_g(sc.vl_min)} m/s) must be < vl_max ({_g(sc.vl_max)} "
                           "m/s): the lead's speed range", key="vl_min")
    if not sc.vl_min <= sc.lead_speed0 <= sc.vl_max:
        raise ProblemError(f"lead_speed0 ({_g(sc.lead_speed0)} m/s) must be in [vl_min, vl_max] "
                           f"= [{_g(sc.vl_min)}, {_g(sc.vl_max)}] m/s: the assumption must hold "
                           "from the start", key="lead_speed0")
    sc.family.check(sc.dynamics, sc.gap0)  # GapSpec: v_cap <= v_max; BandSpec: the band
    if sc.simulation_frequency % sc.policy_frequency:
        raise ProblemError(f"simulation_frequency ({sc.simulation_frequency} Hz) must be a "
                           f"multiple of policy_frequency ({sc.policy_frequency} Hz)",
                           key="simulation_frequency")
    for key in ("guarantee", "assume"):
        if getattr(sc, key):
            phi = check_formula(getattr(sc, key), key, sc.horizon)
            _check_fits_the_run(phi, key, sc.steps)
            if key == "assume":  # what the environment chooses only (synth.admitted)
                from synth.admitted import check_env_only

                check_env_only(phi, sc.system(), key)
    _check_window(sc)
    sc.world_config(0)  # the world's own checks (speeds within highway-env's, ...) up front
    if sc.v_target > sc.v_max:
        raise ProblemError(f"v_target ({_g(sc.v_target)} m/s) must be <= v_max "
                           f"({_g(sc.v_max)} m/s): the goal cannot break the speed limit",
                           key="v_target")


#: The longest scenario name (it names the run's folder ``runs/NAME-SEED``).
MAX_NAME = 100


def check_name(name: str) -> None:
    """A scenario's ``name`` names its run folder ``runs/NAME-SEED``, so it must be one
    plain folder name: not empty, at most :data:`MAX_NAME` characters, no path separator
    (``/``, ``\\``), no NUL or other control character, not starting with ``.`` (so neither
    ``..`` nor a hidden folder) -- a name like ``../../escaped`` or ``/etc`` would write
    outside ``runs/``."""
    bad = None
    if not name.strip():
        bad = "is empty"
    elif len(name) > MAX_NAME:
        bad = f"is {len(name)} characters long (at most {MAX_NAME})"
    elif any(c in name for c in "/\\"):
        bad = "contains a path separator"
    elif any(ord(c) < 32 or ord(c) == 127 for c in name):
        bad = "contains a control character (NUL, newline, ...)"
    elif name.startswith("."):
        bad = "starts with '.'"
    if bad:
        raise ProblemError(f"name {name!r} {bad}; a scenario name names its run folder "
                           "runs/NAME-SEED: use letters, digits and - _ (e.g. my-follow)",
                           key="name")


def _check_window(sc) -> None:
    """A window of the receding-horizon loop (:func:`mpc.spec.window_problem`) has ``hp + H
    + M`` steps -- the executed past it keeps, the horizon, the terminal's look-ahead (the
    steps braking to a stop takes, more at a higher ``policy_frequency``) -- and must fit in
    the synthesizer's limit, or every step of the run would fail."""
    spec, system = sc.spec(), sc.system()
    history = sc.rhc_config().history
    hp = history if history is not None else min(sc.horizon, spec.lookback(system))
    M = spec.lookahead(system)
    total = hp + sc.horizon + M
    if total > MAX_HORIZON:
        key = "policy_frequency" if M > MAX_HORIZON // 2 else "horizon"
        raise ProblemError(f"a window of the loop would span {total} steps (past {hp} + "
                           f"horizon {sc.horizon} + the terminal's look-ahead {M} at "
                           f"policy_frequency {sc.policy_frequency} Hz), over the limit of "
                           f"{MAX_HORIZON}: lower horizon or policy_frequency", key=key)


def _check_fits_the_run(phi, key: str, steps: int) -> None:
    """A temporal formula is judged at a state only where its window fits in the run (see
    :func:`scenarios.episode.robustness_per_step`): one whose window is longer than the
    run's ``steps`` could never be judged, and the run would report it held."""
    from synth import horizon as reach

    if reach(phi) > steps:
        raise ProblemError(f"{key} looks {reach(phi)} steps ahead, more than the run's "
                           f"{steps} steps (steps): no instance of it could be judged; raise "
                           "steps or shorten its window", key=key)


def _check_type(key: str, v, kind: str) -> None:
    ok = {"int": isinstance(v, int) and not isinstance(v, bool),
          "float": isinstance(v, (int, float)) and not isinstance(v, bool),
          "bool": isinstance(v, bool),
          "str": isinstance(v, str)}[kind]
    if not ok:
        want = {"int": "an integer", "float": "a number", "bool": "true or false",
                "str": "a string"}[kind]
        raise ProblemTypeError(f"{key} must be {want}, got {type(v).__name__} {v!r}", key=key)


def _g(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


#: The signals a scenario file's ``[spec]`` formulas may read: the state and the inputs.
SIGNALS = ("gap", "v", "vl", "a", "al")
SIGNAL_UNITS = {"gap": "m", "v": "m/s", "vl": "m/s", "a": "m/s^2", "al": "m/s^2"}


def check_formula(text: str, key: str, horizon: int):
    """Parse a ``[spec]`` formula and check it reads only :data:`SIGNALS` and looks no
    further ahead than the scenario's horizon. Raises ProblemError with ``key``."""
    from synth import SpecSyntaxError, parse, signals
    from synth import horizon as reach

    try:
        phi = parse(text)
    except SpecSyntaxError as exc:
        raise ProblemError(f"{key} does not parse: {exc.inline()}", key=key) from None
    unknown = sorted(signals(phi) - set(SIGNALS))
    if unknown:
        raise ProblemError(f"{key} reads unknown signal(s) {', '.join(unknown)}; a scenario's "
                           f"signals are {', '.join(SIGNALS)} (the state gap [m], v [m/s], "
                           f"vl [m/s] and the inputs a, al [m/s^2])", key=key)
    if reach(phi) > horizon:
        raise ProblemError(f"{key} looks {reach(phi)} steps ahead, more than the horizon "
                           f"({horizon} steps)", key=key)
    return phi
