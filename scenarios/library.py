"""Named driving scenarios: frozen configs with units, composed of typed parts.

A :class:`Scenario` is a world (:class:`~scenarios.settings.WorldSettings`: rates, length,
start state, the ego's bounds, the plant, the cut-in), a spec family
(:class:`~scenarios.specs.GapSpec` or :class:`~scenarios.specs.BandSpec`, which build the
controller's :class:`mpc.loop.Spec`, the terminal sets and the text shown), the controller's
settings (:class:`~scenarios.settings.ControllerSettings`) and the adversary's
(:class:`~scenarios.settings.AdversarySettings`): :attr:`Scenario.parts`. Every scenario is the
ego following a lead that an adversary drives (:mod:`scenarios.adversaries`); the spec ``phi``
is checked at every step of the run (``G(phi)``) and enforced by the receding-horizon
controller (the families, their terminal sets and their proofs: :mod:`scenarios.specs`).

Its settings have flat names too (``gap0``, ``horizon``, ``d_max``, ...): the fields below,
what ``--set KEY=VALUE``, a file's ``[scenario]`` table, ``rhsim list`` and ``summary.json``'s
``config`` use. ``d_max > 0`` selects the band family (the bundled ``platoon``), else the gap
family; the flat keys a family does not read (``v_cap`` and ``terminal_margin`` for the band)
are kept and checked but unused.

Scenario files
--------------
A scenario file (``rhsim run FILE.toml``, :func:`load_scenario_file`) takes the flat keys in
``[scenario]`` (with ``base = "follow"`` to start from a bundled scenario) or the parts' keys in
``[world]``, ``[spec]``, ``[controller]`` and ``[adversary]``
(:data:`scenarios.settings.TABLE_KEYS`). ``[spec]`` also takes ``guarantee`` and ``assume``,
STL text over ``gap, v, vl, a, al`` that replaces the family's guarantee and assumption (see
:mod:`scenarios.specs` for what stays the family's). The bundled files are read on first use.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from fractions import Fraction
from pathlib import Path

from mpc.loop import RHCConfig, Spec
from synth.errors import ProblemError, ProblemTypeError
from synth.stl import Formula

from .highway import WorldConfig
from .settings import (
    TABLE_KEYS,
    AdversarySettings,
    ControllerSettings,
    ScenarioParts,
    WorldSettings,
    flat_names,
)
from .specs import BandSpec, spec_family
from .validate import check_cross, check_settings


@dataclass(frozen=True)
class Scenario:
    """One closed-loop driving scenario. Every setting can be changed with ``--set
    KEY=VALUE``; the typed parts are :attr:`parts` (module docstring)."""

    name: str = "follow"
    steps: int = 100  # [-] policy steps (T = 1/policy_frequency each)
    policy_frequency: int = 5  # [Hz] control rate (T = 1/policy_frequency)
    simulation_frequency: int = 15  # [Hz] highway-env's Euler rate (a multiple of it)
    gap0: float = 30.0  # [m] initial bumper-to-bumper gap
    ego_speed0: float = 25.0  # [m/s] initial ego speed
    lead_speed0: float = 25.0  # [m/s] initial lead speed
    a_min: float = -6.0  # [m/s^2] ego braking limit
    a_max: float = 3.0  # [m/s^2] ego acceleration limit
    al_min: float = -6.0  # [m/s^2] lead braking limit (the adversary's bound)
    al_max: float = 3.0  # [m/s^2] lead acceleration limit
    d_safe: float = 5.0  # [m] the gap phi requires (the band's lower end with d_max)
    d_max: float = 0.0  # [m] > 0: keep the gap in the band [d_safe, d_max] (platoon); 0: none
    vl_min: float = 0.0  # [m/s] the lead's speed stays >= vl_min (adversaries keep it; assumed)
    vl_max: float = 40.0  # [m/s] ... and <= vl_max (kept; assumed when the gap has a band)
    assume_margin: float = 1.0  # [m/s] phi assumes vl >= -margin (see scenarios.specs)
    v_max: float = 40.0  # [m/s] speed limit in phi
    v_target: float = 30.0  # [m/s] the goal speed
    v_cap: float = 35.0  # [m/s] speed bound used by the terminal condition
    terminal_margin: float = 1.0  # [m] extra gap the terminal condition keeps beyond d_safe
    terminal_set: str = "tail"  # "tail" (braking tail), "linear" or "tail:K" (scenarios.specs)
    horizon: int = 10  # [steps] H of G[-H,H] phi
    eps: float = 0.1  # robustness margin of eps-cegis [m or m/s]
    budget: float = 0.5  # [s] per-step wall-clock guard
    max_calls: int = 30  # [-] per-step oracle-call budget (deterministic)
    method: str = "eps-cegis"  # per-step synthesizer
    reactive: bool = True  # try an affine causal strategy when no dominant plan exists
    adversary: str = "worst-case"  # the lead's driver (rhsim list adversaries)
    adversary_start: int = 10  # [steps] the lead is steady before this step
    cut_in_time: float = -1.0  # [s] < 0: no cut-in; else earliest lane-change start
    cut_in_offset: float = 25.0  # [m] cut-in car's x - ego's x at the start
    cut_in_window: float = 4.0  # [s] the cut-in time is drawn from [time, time + window]
    plant: str = "highway"  # the world: "highway" (highway-env) or "model" (the linear model)
    guarantee: str = ""  # STL over gap, v, vl, a, al; "" = gap >= d_safe & 0 <= v <= v_max
    assume: str = ""  # STL over the same signals; "" = the lead never reverses (vl >= 0)
    objective: str = ""  # cost the loop minimizes, e.g. abs(v - 30) + 0.1*abs(a); "" = none

    def __post_init__(self) -> None:
        check_settings(self)  # each setting's type and range
        object.__setattr__(self, "_parts", _parts(self))
        check_cross(self)  # the parts' sense together

    @classmethod
    def from_parts(cls, name: str, parts: ScenarioParts) -> Scenario:
        """The scenario of ``parts`` (settings a spec family lacks keep their defaults)."""
        return cls(name=name, **parts.flat())

    # ----------------------------------------------------------------- parts

    @property
    def parts(self) -> ScenarioParts:
        """The world, the spec family, the controller's and the adversary's settings."""
        return self._parts

    @property
    def period(self) -> float:
        return self.parts.world.period

    def world(self, seed: int) -> WorldConfig:
        """The world for ``seed`` (the cut-in time is drawn from the seed)."""
        return self.parts.world.config(seed, self.parts.adversary.bounds)

    def system(self):
        return self.parts.world.system()

    def make_world(self, seed: int, *, render: bool = False):
        """The plant for ``seed`` (:meth:`scenarios.settings.WorldSettings.make`)."""
        return self.parts.world.make(seed, self.parts.adversary.bounds, render=render)

    @property
    def band(self) -> bool:
        """True when the gap must stay in the band ``[d_safe, d_max]`` (platoon)."""
        return isinstance(self.parts.spec, BandSpec)

    @property
    def assume_text(self) -> str:
        """The assumption the run is judged with: the file's ``assume`` as written, else the
        lead's speed limits slackened by ``assume_margin``."""
        return self.parts.spec.judged_assumption(self.parts.dynamics)[1]

    @property
    def guarantee_text(self) -> str:
        """The step-wise guarantee: the file's ``guarantee``, else the family's."""
        return self.parts.spec.guarantee_spec()[1]

    @property
    def custom_spec(self) -> bool:
        """True when the guarantee or the assumption is the user's text."""
        return self.parts.spec.custom

    @property
    def phi_text(self) -> str:
        """The step-wise spec the run is judged by: ``assume -> guarantee``."""
        return self.parts.spec.phi(self.parts.dynamics)[1]

    @property
    def tail_steps(self) -> int:
        """M: the steps of the terminal's virtual braking tail (0 for the band)."""
        return self.parts.spec.tail_steps(self.parts.dynamics)

    @property
    def terminal(self) -> Formula:
        """The terminal condition read at the end of each plan (:mod:`scenarios.specs`)."""
        return self.parts.spec.terminal(self.parts.dynamics)

    def spec(self) -> Spec:
        """The controller's view: phi, the sets, the goal-seeking and the safe actions."""
        return self.parts.spec.build(self.parts.dynamics)

    def band_invariant(self) -> tuple[tuple[tuple[Fraction, Fraction], ...],
                                      tuple[Fraction, ...]]:
        """The band's terminal set ``{|M (e, r)| <= zeta}``
        (:meth:`scenarios.specs.BandSpec.invariant`). Raises ProblemError without a band."""
        fam = self.parts.spec
        if not isinstance(fam, BandSpec):
            raise ProblemError(f"scenario {self.name!r} has no gap band (d_max = 0): no band "
                               "invariant", key="d_max")
        return fam.invariant(self.parts.dynamics)

    def rhc_config(self) -> RHCConfig:
        return self.parts.controller.rhc_config()

    def with_settings(self, settings: dict[str, str]) -> Scenario:
        """A copy with ``--set KEY=VALUE`` overrides, parsed by each setting's type. A key is
        a flat name (``gap0``) or a part's (``world.gap0``, ``adversary.start``)."""
        known = {f.name: f for f in fields(self)}
        changes = {}
        for key, text in settings.items():
            flat = _flat_key(key)
            if flat not in known or flat == "name":
                raise ProblemError(f"unknown setting {key!r}; known: "
                                   f"{', '.join(k for k in known if k != 'name')}", key=key)
            changes[flat] = _coerce(key, text, type(getattr(self, flat)))
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _parts(sc: Scenario) -> ScenarioParts:
    """The typed parts of ``sc``'s flat settings; ``d_max`` picks the spec family."""
    def part(cls, **extra):
        return cls(**{f: getattr(sc, flat) for f, flat in flat_names(cls).items()}, **extra)

    spec_keys = {k: getattr(sc, k) for k in TABLE_KEYS["spec"] if k != "d_max"}
    return ScenarioParts(world=part(WorldSettings), spec=spec_family(sc.d_max, **spec_keys),
                         controller=part(ControllerSettings), adversary=part(AdversarySettings))


def _flat_key(key: str) -> str:
    """``table.key`` -> its flat name; a flat name as it is."""
    table, dot, rest = key.partition(".")
    if dot and table in TABLE_KEYS and rest in TABLE_KEYS[table]:
        return TABLE_KEYS[table][rest]
    return key


def _coerce(key: str, text: str, typ):
    try:
        if typ is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        return typ(text)
    except ValueError:
        raise ProblemError(f"setting {key}={text!r}: expected a {typ.__name__}",
                           key=key) from None


# ============================================================================ files

SPEC_KEYS = ("guarantee", "assume")
BUNDLED_DIR = Path(__file__).with_name("bundled")
#: The bundled scenario files, in the order ``rhsim list`` shows them.
BUNDLED = ("follow", "stop-and-go", "cut-in", "platoon")
_TABLES = ("scenario", *TABLE_KEYS)


def load_scenario_file(path: str | Path) -> Scenario:
    """A scenario from a TOML file: ``[scenario]`` takes any flat setting (and ``base =
    "follow"`` to start from a bundled scenario; the default base is :class:`Scenario`'s
    defaults), ``[world]``, ``[spec]``, ``[controller]``, ``[adversary]`` their part's keys
    (:data:`scenarios.settings.TABLE_KEYS`; ``[spec]`` also ``guarantee`` and ``assume`` as
    STL text over :data:`scenarios.validate.SIGNALS`). The name is ``[scenario] name``, else
    the file's stem.

    Raises ProblemError (ProblemTypeError for a wrong type) naming the file and the key.
    """
    path = Path(path)
    src = str(path)
    data = _read_toml(path)
    table = data.get("scenario", {})
    base = _base(table.get("base"), path.stem, src)
    changes, where = _file_changes(data, base, src)
    try:
        return dataclasses.replace(base, **changes)
    except ProblemError as exc:
        key = exc.key or ""
        at = where.get(key, f"spec.{key}" if key in SPEC_KEYS else f"scenario.{key}") \
            if key else None
        msg = str(exc)
        prefix = f"[{exc.key}]: "
        raise type(exc)(msg[len(prefix):] if msg.startswith(prefix) else msg, src,
                        key=at) from None


def _read_toml(path: Path) -> dict:
    """The file's tables, each checked to be a known table."""
    import tomllib

    from synth.validate import read_text_file

    src = str(path)
    text = read_text_file(path, "scenario file (TOML)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"not valid TOML: {exc}", src) from None
    unknown = sorted(set(data) - set(_TABLES))
    if unknown:
        raise ProblemError(f"unknown table(s) {', '.join(unknown)}; a scenario file has "
                           f"{', '.join(f'[{t}]' for t in _TABLES)}", src, key=unknown[0])
    for name, t in data.items():
        if not isinstance(t, dict):
            raise ProblemTypeError(f"must be a table, got {type(t).__name__}", src, key=name)
    return data


def _base(base_name, stem: str, src: str) -> Scenario:
    if base_name is None:
        return Scenario(name=stem)
    if not isinstance(base_name, str) or base_name not in BUNDLED:
        raise ProblemError(f"unknown base {base_name!r}; bundled scenarios: "
                           f"{', '.join(BUNDLED)}", src, key="scenario.base")
    return dataclasses.replace(get_scenario(base_name), name=stem)


def _file_changes(data: dict, base: Scenario, src: str) -> tuple[dict, dict[str, str]]:
    """The flat settings the file's tables set, each checked for its type, and where each
    was set (flat name -> ``table.key``)."""
    changes: dict = {}
    where: dict[str, str] = {}
    for table_name in _TABLES:
        for key, value in data.get(table_name, {}).items():
            if table_name == "scenario" and key == "base":
                continue
            flat = _table_key(table_name, key, src)
            at = f"{table_name}.{key}"
            if flat in where:
                raise ProblemError(f"set twice: [{where[flat].replace('.', '] ', 1)} and "
                                   f"[{table_name}] {key}", src, key=at)
            changes[flat] = _file_value(base, flat, value, src, at)
            where[flat] = at
    return changes, where


def _table_key(table: str, key: str, src: str) -> str:
    """The flat name of ``key`` in ``[table]``; unknown keys list the known ones."""
    known_flat = [f.name for f in fields(Scenario)]
    if table == "scenario":
        if key in known_flat and key not in SPEC_KEYS:
            return key
        hint = f" ({key} goes in [spec])" if key in SPEC_KEYS else \
            f"; known: {', '.join(k for k in known_flat if k not in SPEC_KEYS)}"
        raise ProblemError(f"unknown setting {key!r}{hint}", src, key=f"scenario.{key}")
    keys = TABLE_KEYS[table]
    if key not in keys:
        raise ProblemError(f"unknown key {key!r}; [{table}] takes {', '.join(keys)}", src,
                           key=f"{table}.{key}")
    return keys[key]


def _file_value(base: Scenario, flat: str, value, src: str, at: str):
    """``value`` checked against the type of the setting ``flat`` (ints widen to floats)."""
    if flat in SPEC_KEYS:
        if not isinstance(value, str) or not value.strip():
            raise ProblemTypeError(f"expected STL text (a non-empty string), got {value!r}",
                                   src, key=at)
        return value.strip()
    want = type(getattr(base, flat))
    if want is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, want) or (want is int and isinstance(value, bool)):
        raise ProblemTypeError(f"expected a {want.__name__}, got {type(value).__name__} "
                               f"{value!r}", src, key=at)
    return value


def resolve_scenario(text: str | Path) -> Scenario:
    """A bundled scenario by name, or a scenario file by path (``*.toml`` or an existing
    file)."""
    s = str(text)
    if s in BUNDLED:
        return get_scenario(s)
    if s.endswith(".toml") or Path(s).is_file():
        return load_scenario_file(s)
    return get_scenario(s)  # the error lists the known names


class _Bundled(Mapping):
    """The bundled scenarios by name, each read from ``scenarios/bundled/NAME.toml`` on first
    use (frozen values; derive variants with ``Scenario.with_settings``)."""

    def __init__(self, names: tuple[str, ...]):
        self._names, self._loaded = names, {}

    def __getitem__(self, name: str) -> Scenario:
        if name not in self._names:
            raise KeyError(name)
        if name not in self._loaded:
            self._loaded[name] = load_scenario_file(BUNDLED_DIR / f"{name}.toml")
        return self._loaded[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


SCENARIOS: Mapping[str, Scenario] = _Bundled(BUNDLED)
"""The bundled scenarios, loaded from ``scenarios/bundled/*.toml`` on first use."""


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ProblemError(f"unknown scenario {name!r}; known scenarios: "
                           f"{', '.join(SCENARIOS)} (or a scenario file, FILE.toml)",
                           key="scenario") from None
