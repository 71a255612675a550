"""Named driving scenarios: frozen configs with units, stored as typed parts.

A :class:`Scenario` is its name and four parts (:mod:`scenarios.settings`):

- ``world``: :class:`~scenarios.settings.WorldSettings` -- rates, length, start state, the
  ego's bounds, the plant, the cut-in;
- ``family``: the spec family, one class each -- :class:`~scenarios.specs.GapSpec` (every
  bundled scenario but ``platoon``) or :class:`~scenarios.specs.BandSpec` (``platoon``), which
  build the controller's :class:`mpc.loop.Spec`, the terminal sets and the text shown;
- ``controller``: :class:`~scenarios.settings.ControllerSettings`;
- ``lead``: :class:`~scenarios.settings.AdversarySettings` -- the lead's driver and limits.

Every scenario is the ego following a lead that an adversary drives
(:mod:`scenarios.adversaries`); the spec ``phi`` is checked at every step of the run
(``G(phi)``) and enforced by the receding-horizon controller (the families, their terminal sets
and their proofs: :mod:`scenarios.specs`).

Flat settings
-------------
Every setting also has a flat name (``gap0``, ``horizon``, ``d_max``, ...;
:data:`scenarios.settings.FLAT`), an alias of a part's field: ``--set KEY=VALUE``
(:meth:`Scenario.with_settings`, also ``world.gap0``), a file's ``[scenario]`` table,
:meth:`Scenario.replace`, :meth:`Scenario.from_dict` and :meth:`Scenario.to_dict`
(``summary.json``'s ``config``, flat) take them, ``rhsim list`` shows them, and each reads as a
read-only attribute (``sc.gap0`` is ``sc.world.gap0``, ``sc.adversary`` is ``sc.lead.name``).
The flat ``d_max`` names the family: building a scenario from flat settings (once, in
:meth:`Scenario.from_dict`) makes ``d_max > 0`` the band and ``d_max = 0`` the gap spec, so
``--set d_max=14`` on ``follow`` or ``d_max = 0`` in a file based on ``platoon`` switches it.
The flat keys a family does not read (``v_cap`` and ``terminal_margin`` for the band) are
checked when given and then dropped; the flat view shows the gap spec's defaults for them
(and ``d_max = 0`` for the gap spec).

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

import functools
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from mpc.loop import RHCConfig, Spec
from synth.errors import ProblemError, ProblemTypeError
from synth.stl import Formula

from .highway import WorldConfig
from .settings import (
    FLAT,
    PART_ATTRS,
    PART_CLASSES,
    TABLE_KEYS,
    AdversarySettings,
    ControllerSettings,
    WorldSettings,
    flat_names,
)
from .specs import BandSpec, Dynamics, GapSpec, SpecFamily, spec_family
from .validate import check_cross, check_settings

#: A flat setting's value.
FlatValue = int | float | bool | str


@dataclass(frozen=True)
class Scenario:
    """One closed-loop driving scenario: its name and typed parts. Every setting can be changed
    with ``--set KEY=VALUE`` and read as a flat attribute (module docstring)."""

    name: str = "follow"
    world: WorldSettings = WorldSettings()
    family: SpecFamily = GapSpec()  # GapSpec or BandSpec
    controller: ControllerSettings = ControllerSettings()
    lead: AdversarySettings = AdversarySettings()

    def __post_init__(self) -> None:
        for attr, classes in PART_CLASSES.items():
            part = getattr(self, attr)
            if not isinstance(part, classes):
                want = " or ".join(c.__name__ for c in classes)
                raise ProblemTypeError(f"{attr} must be a {want}, got {type(part).__name__}",
                                       key=attr)
        check_settings(self.to_dict())  # each setting's type and range
        check_cross(self)  # the parts' sense together

    # ------------------------------------------------------------ the flat aliases

    def __getattr__(self, key: str) -> FlatValue:
        """The flat setting ``key``, read-only: its part's field
        (:data:`scenarios.settings.FLAT`; ``sc.adversary_start`` is ``sc.lead.start``), or
        for a spec key the family does not read, what the flat view shows
        (:meth:`scenarios.specs.SpecFamily.unread`)."""
        where = FLAT.get(key)
        if where is None:  # also before the fields exist (copy, pickle): no recursion
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {key!r}")
        part = getattr(self, where[0])
        try:
            return getattr(part, where[1])
        except AttributeError:
            return part.unread()[where[1]]

    def __dir__(self) -> list[str]:
        return sorted({*super().__dir__(), *FLAT})

    def to_dict(self) -> dict[str, FlatValue]:
        """The name and every flat setting, in :data:`~scenarios.settings.FLAT`'s order
        (``summary.json``'s ``config``; :meth:`from_dict` reads it back)."""
        return {"name": self.name, **{key: getattr(self, key) for key in FLAT}}

    @classmethod
    def from_dict(cls, settings: Mapping[str, Any]) -> Scenario:
        """The scenario of flat settings (``name`` and any keys of
        :data:`~scenarios.settings.FLAT`; the others take :class:`Scenario`'s defaults), as
        :meth:`to_dict` writes them (``summary.json``'s ``config``). ``d_max`` picks the spec
        family (module docstring). Raises ProblemError for an unknown key or a bad value
        (ProblemTypeError for a wrong type), ``key`` naming it."""
        unknown = [k for k in settings if k != "name" and k not in FLAT]
        if unknown:
            raise ProblemError(f"unknown setting(s) {', '.join(unknown)}; known: "
                               f"{', '.join(FLAT)}", key=unknown[0])
        flat = {**_defaults(), **settings}
        check_settings(flat)  # before any part reads them (also the keys a family drops)
        spec = {f: flat[key] for f, key in TABLE_KEYS["spec"].items() if key != "d_max"}

        def part(cls):
            return cls(**{f: flat[key] for f, key in flat_names(cls).items()})

        return cls(name=flat["name"], world=part(WorldSettings),
                   family=spec_family(flat["d_max"], **spec),
                   controller=part(ControllerSettings), lead=part(AdversarySettings))

    @classmethod
    def from_parts(cls, name: str = "follow", *, world: WorldSettings | None = None,
                   spec: SpecFamily | None = None, controller: ControllerSettings | None = None,
                   adversary: AdversarySettings | None = None) -> Scenario:
        """The scenario of its parts, named as a file's tables (omitted: the defaults)."""
        given = {"world": world, "spec": spec, "controller": controller,
                 "adversary": adversary}
        return cls(name=name, **{PART_ATTRS[t]: p for t, p in given.items() if p is not None})

    def replace(self, **settings: FlatValue) -> Scenario:
        """A copy with flat settings changed (typed values: ``sc.replace(steps=3)``); a change
        of ``d_max`` may switch the spec family (module docstring)."""
        return type(self).from_dict({**self.to_dict(), **settings})

    def with_settings(self, settings: Mapping[str, str]) -> Scenario:
        """A copy with ``--set KEY=VALUE`` overrides, parsed by each setting's type. A key is
        a flat name (``gap0``) or a part's (``world.gap0``, ``adversary.start``)."""
        changes = {}
        for key, text in settings.items():
            flat = _flat_key(key)
            if flat not in FLAT:
                raise ProblemError(f"unknown setting {key!r}; known: {', '.join(FLAT)}",
                                   key=key)
            changes[flat] = _coerce(key, text, type(getattr(self, flat)))
        return self.replace(**changes)

    # ----------------------------------------------------------------- builders

    @property
    def dynamics(self) -> Dynamics:
        """What the spec family reads of the world and the lead."""
        w, a = self.world, self.lead
        return Dynamics(w.policy_frequency, w.simulation_frequency, w.a_min, w.a_max,
                        a.al_min, a.al_max, a.vl_min, a.vl_max)

    @property
    def period(self) -> float:
        return self.world.period

    def world_config(self, seed: int) -> WorldConfig:
        """The world for ``seed`` (the cut-in time is drawn from the seed)."""
        return self.world.config(seed, self.lead.bounds)

    def system(self):
        return self.world.system()

    def make_world(self, seed: int, *, render: bool = False):
        """The plant for ``seed`` (:meth:`scenarios.settings.WorldSettings.make`)."""
        return self.world.make(seed, self.lead.bounds, render=render)

    @property
    def band(self) -> bool:
        """True when the gap must stay in the band ``[d_safe, d_max]`` (platoon)."""
        return isinstance(self.family, BandSpec)

    @property
    def assume_text(self) -> str:
        """The assumption the run is judged with: the file's ``assume`` as written, else the
        lead's speed limits slackened by ``assume_margin``."""
        return self.family.judged_assumption(self.dynamics)[1]

    @property
    def guarantee_text(self) -> str:
        """The step-wise guarantee: the file's ``guarantee``, else the family's."""
        return self.family.guarantee_spec()[1]

    @property
    def custom_spec(self) -> bool:
        """True when the guarantee or the assumption is the user's text."""
        return self.family.custom

    @property
    def phi_text(self) -> str:
        """The step-wise spec the run is judged by: ``assume -> guarantee``."""
        return self.family.phi(self.dynamics)[1]

    @property
    def tail_steps(self) -> int:
        """M: the steps of the terminal's virtual braking tail (0 for the band)."""
        return self.family.tail_steps(self.dynamics)

    @property
    def terminal(self) -> Formula:
        """The terminal condition read at the end of each plan (:mod:`scenarios.specs`)."""
        return self.family.terminal(self.dynamics)

    def spec(self) -> Spec:
        """The controller's view: phi, the sets, the goal-seeking and the safe actions."""
        return self.family.build(self.dynamics)

    def band_invariant(self) -> tuple[tuple[tuple[Fraction, Fraction], ...],
                                      tuple[Fraction, ...]]:
        """The band's terminal set ``{|M (e, r)| <= zeta}``
        (:meth:`scenarios.specs.BandSpec.invariant`). Raises ProblemError without a band."""
        if not isinstance(self.family, BandSpec):
            raise ProblemError(f"scenario {self.name!r} has no gap band (d_max = 0): no band "
                               "invariant", key="d_max")
        return self.family.invariant(self.dynamics)

    def rhc_config(self) -> RHCConfig:
        return self.controller.rhc_config()


@functools.cache
def _defaults() -> dict[str, FlatValue]:
    """The flat settings of the default parts (what :meth:`Scenario.from_dict` fills in)."""
    return Scenario().to_dict()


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
        return base.replace(**changes)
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
    return get_scenario(base_name).replace(name=stem)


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
    known_flat = ["name", *FLAT]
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
