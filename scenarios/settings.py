"""The typed parts of a :class:`scenarios.library.Scenario` -- the world, the controller and the
adversary (the spec family is :mod:`scenarios.specs`) -- each a frozen dataclass with the
builders that read it, and the names of their settings.

A scenario stores its parts (``Scenario.world``, ``.family``, ``.controller``, ``.lead``:
:data:`PART_ATTRS`); a scenario file names them as tables (``[world]``, ``[spec]``,
``[controller]``, ``[adversary]``), keyed by the parts' field names (:data:`TABLE_KEYS`). Every
setting also has a flat name (:data:`FLAT`), the field's own name except where a part's field
reads better short: ``[adversary] name`` is the flat ``adversary``, ``start`` is
``adversary_start`` (a field's ``metadata["flat"]``). The flat names are aliases: what
``--set KEY=VALUE``, a file's ``[scenario]`` table, ``summary.json``'s ``config`` and ``rhsim
list`` use, and read-only attributes of a scenario (``sc.gap0`` is ``sc.world.gap0``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from mpc.loop import RHCConfig

from .highway import CutIn, WorldConfig
from .specs import BandSpec, GapSpec, model

__all__ = ["FLAT", "PART_ATTRS", "PART_CLASSES", "TABLE_KEYS", "AdversarySettings",
           "ControllerSettings", "WorldSettings", "flat_names"]


def _flat(name: str) -> dict:
    return {"flat": name}


@dataclass(frozen=True)
class WorldSettings:
    """The simulated world: rates, length, start state, the ego's bounds, the plant and the
    cut-in car."""

    steps: int = 100  # [-] policy steps
    policy_frequency: int = 5  # [Hz] control rate (T = 1/policy_frequency)
    simulation_frequency: int = 15  # [Hz] highway-env's Euler rate (a multiple of it)
    gap0: float = 30.0  # [m] initial bumper-to-bumper gap
    ego_speed0: float = 25.0  # [m/s] initial ego speed
    lead_speed0: float = 25.0  # [m/s] initial lead speed
    a_min: float = -6.0  # [m/s^2] ego braking limit
    a_max: float = 3.0  # [m/s^2] ego acceleration limit
    plant: str = "highway"  # "highway" (highway-env) or "model" (the linear model)
    cut_in_time: float = -1.0  # [s] < 0: no cut-in; else earliest lane-change start
    cut_in_offset: float = 25.0  # [m] cut-in car's x - ego's x at the start
    cut_in_window: float = 4.0  # [s] the cut-in time is drawn from [time, time + window]

    @property
    def period(self) -> float:
        return 1.0 / self.policy_frequency

    def system(self):
        """The exact longitudinal model at these rates (cached)."""
        return model(self.policy_frequency, self.simulation_frequency)

    def config(self, seed: int, lead_accel: tuple[float, float]) -> WorldConfig:
        """The world for ``seed`` (the cut-in time is drawn from the seed)."""
        cut = None
        if self.cut_in_time >= 0:
            rng = np.random.default_rng([seed, 7])
            t = self.cut_in_time + float(rng.uniform(0, self.cut_in_window))
            cut = CutIn(time=t, offset=self.cut_in_offset, speed0=self.ego_speed0)
        return WorldConfig(
            policy_frequency=self.policy_frequency,
            simulation_frequency=self.simulation_frequency,
            ego_speed0=self.ego_speed0, lead_speed0=self.lead_speed0, gap0=self.gap0,
            ego_accel=(self.a_min, self.a_max), lead_accel=lead_accel,
            lanes_count=2 if cut else 1, cut_in=cut)

    def make(self, seed: int, lead_accel: tuple[float, float], *, render: bool = False):
        """The plant for ``seed``: a :class:`scenarios.highway.World` (highway-env) or a
        :class:`scenarios.model_world.ModelWorld` (the linear model itself)."""
        if self.plant == "model":
            from .model_world import ModelWorld as plant
        else:
            from .highway import World as plant
        return plant(self.config(seed, lead_accel), seed, render=render)


@dataclass(frozen=True)
class ControllerSettings:
    """The receding-horizon controller's settings (:class:`mpc.loop.RHCConfig`)."""

    horizon: int = 10  # [steps] H of G[-H,H] phi
    eps: float = 0.1  # robustness margin of eps-cegis [m or m/s]
    budget: float = 0.5  # [s] per-step wall-clock guard
    max_calls: int = 30  # [-] per-step oracle-call budget (deterministic)
    method: str = "eps-cegis"  # per-step synthesizer
    reactive: bool = True  # try an affine causal strategy when no dominant plan exists
    reactive_depth: int = 0  # [-] deepest tree of affine nodes tried (0: affine chains only)

    def rhc_config(self) -> RHCConfig:
        return RHCConfig(horizon=self.horizon, eps=self.eps, budget=self.budget,
                         max_calls=self.max_calls, method=self.method, reactive=self.reactive,
                         reactive_depth=self.reactive_depth)


@dataclass(frozen=True)
class AdversarySettings:
    """The lead's driver and the limits it keeps: acceleration bounds and speed range."""

    name: str = field(default="worst-case", metadata=_flat("adversary"))  # the lead's driver
    start: int = field(default=10, metadata=_flat("adversary_start"))  # [steps] lead steady before
    al_min: float = -6.0  # [m/s^2] lead braking limit
    al_max: float = 3.0  # [m/s^2] lead acceleration limit
    vl_min: float = 0.0  # [m/s] the lead's speed stays >= vl_min (kept; assumed)
    vl_max: float = 40.0  # [m/s] ... and <= vl_max (kept; assumed with a band)

    @property
    def bounds(self) -> tuple[float, float]:
        return (self.al_min, self.al_max)


def flat_names(cls) -> dict[str, str]:
    """A part's field name -> its flat setting name."""
    return {f.name: f.metadata.get("flat", f.name) for f in fields(cls)}


#: Table -> (its key -> the flat setting name), for scenario files and dotted ``--set`` keys.
TABLE_KEYS: dict[str, dict[str, str]] = {
    "world": flat_names(WorldSettings),
    "spec": {**flat_names(GapSpec), **flat_names(BandSpec)},
    "controller": flat_names(ControllerSettings),
    "adversary": flat_names(AdversarySettings),
    "objective": {"minimize": "objective"},  # as in problem files: [objective] minimize = "..."
}

#: A part's table -> the :class:`~scenarios.library.Scenario` attribute that stores it (``spec``
#: and ``adversary`` would clash with ``Scenario.spec()`` and the flat ``adversary`` name).
PART_ATTRS: dict[str, str] = {"world": "world", "spec": "family", "controller": "controller",
                              "adversary": "lead"}

#: A Scenario attribute -> the classes its part can be (the spec family is one of two).
PART_CLASSES: dict[str, tuple[type, ...]] = {
    "world": (WorldSettings,), "family": (GapSpec, BandSpec), "controller": (ControllerSettings,),
    "lead": (AdversarySettings,)}

# The flat settings in the order summary.json's ``config``, results.csv's columns and ``rhsim
# list`` show them: the order of the flat fields Scenario once had (a sweep refuses to resume a
# results.csv whose columns differ).
_FLAT_ORDER = (
    "steps", "policy_frequency", "simulation_frequency", "gap0", "ego_speed0", "lead_speed0",
    "a_min", "a_max", "al_min", "al_max", "d_safe", "d_max", "vl_min", "vl_max",
    "assume_margin", "v_max", "v_target", "v_cap", "terminal_margin", "terminal_set", "horizon",
    "eps", "budget", "max_calls", "method", "reactive", "reactive_depth", "adversary",
    "adversary_start",
    "cut_in_time", "cut_in_offset", "cut_in_window", "plant", "guarantee", "assume", "objective")
_WHERE = {flat: (PART_ATTRS[table], f) for table, keys in TABLE_KEYS.items()
          if table in PART_ATTRS for f, flat in keys.items()}

#: Flat setting name -> (the Scenario attribute of its part, the part's field), in order: what
#: ``--set KEY=VALUE``, a file's ``[scenario]`` table, ``summary.json``'s ``config`` and
#: ``rhsim list`` name (``adversary_start`` is ``("lead", "start")``).
FLAT: dict[str, tuple[str, str]] = {key: _WHERE[key] for key in _FLAT_ORDER}
