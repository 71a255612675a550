r"""The ``lane-change`` scenario: the ego steers from lane 0 into lane 1 between adversarial cars.

The world (:class:`LaneChangeWorld`) is highway-env with two lanes: the ego
(:class:`~scenarios.highway.EgoVehicle`, ``ContinuousAction(longitudinal=True, lateral=True)``:
acceleration and steering) in lane 0 behind a lead holding its speed, and a car in lane 1
(``s1_0`` metres ahead of the ego, < 0: behind) whose acceleration an adversary chooses:
``worst-case``, ``hard-brake``, ``random``, ``stop-and-go`` (those of
:mod:`scenarios.adversaries`, driving car 1) and ``gap-closer`` (:class:`GapCloser`: full
acceleration toward the ego's position as soon as the ego moves toward lane 1). The ego is
asked to be in lane 1 by ``change_by`` seconds.

The controller is the receding-horizon loop of :mod:`mpc.loop` over the linearized lateral model
of :mod:`scenarios.lateral` with the model's error box as three extra disturbances: linearized
once at the cruise speed ``v_hat`` = ``ego_speed0`` (``linearize = "once"``, the default; the
box covers the run's whole speed band), or per window (``linearize = "window"``: window ``k``
at its start speed rounded to ``v_grid``, its box and its speed band ``v_hat_k -+ dv`` within
the run's ``[v_min, v_max]``; :meth:`LaneChange.model_at` as the loop's per-window models,
:mod:`mpc.models`; proof: docs/design.md, section 'Per-window linearization'). Below, ``v_hat``
and ``dv`` are the window's model's. The step-wise guarantee
(:meth:`LaneChange.spec`), with the ego's body half-width ``w = W/2 + (L/2) psi_max`` (its
lateral extent at any heading ``|psi| <= psi_max``) and lane 0 spanning ``y in [-2, 2]``:

.. math::

    |v - \hat v| \le \Delta v \wedge |\psi| \le \Psi \wedge -2 + w \le y \le 6 - w
    \wedge (y \ge 2 + w \vee gap \ge d) \wedge (y \le 2 - w \vee s_1 \ge L + d \vee
    s_1 \le -(L + d))

-- keep the model's validity set ``S`` (so a certificate is sound for the simulator, see
:mod:`scenarios.lateral`), stay on the road, a safe gap to the lead while the ego overlaps
lane 0 and to car 1 while it overlaps lane 1 (the overlaps read from ``y``: disjunctions),
assuming car 1's speed stays in ``[v1_min, v1_max]``. Steering ``|delta| <= D`` and with it
the lateral acceleration ``v^2 sin(beta)/(L/2) <= ay_max`` are the input set itself
(``D`` is the largest steering angle whose lateral acceleration at ``v_hat + dv`` is
``ay_max``), as :class:`scenarios.specs.GapSpec` bounds the acceleration. Reaching lane 1 is
the objective's (``abs(y - 4)``, minimized over each window along the nominal run); aborting
back to lane 0 is always allowed. ``summary.json`` says ``lane_changed`` (the ego's body wholly
in lane 1, ``y >= 2 + w``, at the end, and no violation) and ``lane_change_time``.

Recursive feasibility: with ``terminal_set = "proven"`` the terminal set
(:meth:`LaneChange.terminal`, :mod:`scenarios.lanechange_terminal`) is the union of three
disjoint modes, each proven robustly invariant by Z3 under its own affine law; after a
certified step the loop's :class:`~scenarios.lanechange_terminal.ContinuationTier` continues
the certified plan or strategy with that law, which is then certifiable (docs/design.md,
section "The lane change's terminal set"). Before the first certified step the uncertified
safe action may apply (``fallback``). The default ``terminal_set = "room"`` (``|psi| <=
0.8 psi_max`` and room to car 1, :meth:`LaneChange._room`) is NOT proven invariant: a step may
then find no certificate and fall back to the uncertified lane-keeping law. It stays the
default because the proven set's large formula makes a step about six times slower (the
bundled run changes lane at 2.6 s with either; BENCHMARKS.md, "Closed loop: lane change with
the proven terminal set").
"""

from __future__ import annotations

import csv
import functools
import json
import math
import time
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from fractions import Fraction
from pathlib import Path

import numpy as np
from gymnasium import spaces
from highway_env.envs.common.action import action_factory
from highway_env.envs.common.observation import ObservationType
from highway_env.vehicle.graphics import VehicleGraphics

from mpc.loop import RecedingHorizon, Spec
from mpc.models import WindowModel
from mpc.records import VERDICTS, Decision
from synth.errors import ProblemError
from synth.exact import exact_value
from synth.objective import parse_objective
from synth.stl import Implies, conj, disj, pred, to_fraction, var

from .adversaries import HardBrake, RandomAccel, StopAndGo, feasible_accel
from .highway import EgoVehicle, FollowEnv, LeadVehicle
from .lateral import (
    DISTURBANCES,
    INPUTS,
    LANE_WIDTH,
    LENGTH,
    STATES,
    WIDTH,
    LateralSet,
    lane_change_model,
    mismatch_bound,
)

__all__ = ["LANE_CHANGE_ADVERSARIES", "GapCloser", "LaneChange", "LaneChangeEnv",
           "LaneChangeWorld", "load_lane_change", "run_lane_change"]

BUNDLED_FILE = Path(__file__).with_name("bundled") / "lane-change.toml"
LANE_CHANGE_ADVERSARIES = ("gap-closer", "hard-brake", "random", "stop-and-go", "worst-case")
LINEARIZE = ("once", "window")  # one model for the run, or one per window (its speed)
_EGO_X0 = 50.0


# ============================================================================ the world


class _LaneChangeObservation(ObservationType):
    """``(gap, v, vl, y, psi, s1, v1)`` as float64 (module docstring of scenarios.lateral)."""

    def space(self):
        return spaces.Box(-np.inf, np.inf, shape=(7,), dtype=np.float64)

    def observe(self) -> np.ndarray:
        env = self.env
        ego, lead, car = env.vehicle, env.lead, env.car1
        gap = lead.position[0] - ego.position[0] - LENGTH
        return np.array([gap, ego.speed, lead.speed, ego.position[1], ego.heading,
                         car.position[0] - ego.position[0], car.speed], dtype=np.float64)


class LaneChangeEnv(FollowEnv):
    """Two lanes: the ego and a lead in lane 0, car 1 in lane 1 (both cars straight,
    :class:`~scenarios.highway.LeadVehicle`: acceleration commands, never reversing). Extra
    config: ``s1_0`` [m] (car 1's x minus the ego's), ``v1_0`` [m/s]; the action is
    ``ContinuousAction`` with steering (set ``steering_range``)."""

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update({"lanes_count": 2, "s1_0": -15.0, "v1_0": 25.0,
                       "action": {"type": "ContinuousAction", "longitudinal": True,
                                  "lateral": True, "acceleration_range": (-3.0, 2.0),
                                  "steering_range": (-0.02, 0.02)}})
        return config

    def define_spaces(self) -> None:
        self.observation_type = _LaneChangeObservation(self)
        self.action_type = action_factory(self, self.config["action"])
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    def _create_vehicles(self) -> None:
        cfg = self.config
        lane0 = self.road.network.get_lane(("0", "1", 0))
        lane1 = self.road.network.get_lane(("0", "1", 1))
        ego = EgoVehicle(self.road, lane0.position(_EGO_X0, 0.0), 0.0, float(cfg["ego_speed0"]))
        lead = LeadVehicle(self.road, lane0.position(_EGO_X0 + LENGTH + float(cfg["gap0"]), 0.0),
                           0.0, float(cfg["lead_speed0"]))
        car = LeadVehicle(self.road, lane1.position(_EGO_X0 + float(cfg["s1_0"]), 0.0), 0.0,
                          float(cfg["v1_0"]))
        for v in (lead, car):  # what highway-env's IDM/MOBIL reads of the others (baseline)
            v.target_speed = float(cfg["ego_speed0"])
        self.controlled_vehicles = [ego]
        self.road.vehicles = [ego, lead, car]
        self.lead, self.car1, self._original_lead = lead, car, lead
        self.lead_switched, self.cut_in_vehicle, self._cut_in_started = False, None, False

    def set_car1_acceleration(self, w: float) -> None:
        self.car1.command = float(w)

    def render(self):
        if self.road is not None:
            for v in self.road.vehicles:
                v.color = (VehicleGraphics.RED if v.crashed else VehicleGraphics.EGO_COLOR
                           if v is self.vehicle else VehicleGraphics.BLUE if v is self.lead
                           else VehicleGraphics.PURPLE)
        return super(FollowEnv, self).render()


class LaneChangeWorld:
    """``reset()``, ``step((a, delta), a1)`` -> the observation ``(gap, v, vl, y, psi, s1,
    v1)``; ``applied`` holds ``((a, delta), a1)`` as highway-env applied them."""

    def __init__(self, sc: LaneChange, seed: int, *, render: bool = False):
        self.sc, self.seed = sc, int(seed)
        cfg = {"policy_frequency": sc.policy_frequency,
               "simulation_frequency": sc.simulation_frequency,
               "ego_speed0": sc.ego_speed0, "lead_speed0": sc.lead_speed0, "gap0": sc.gap0,
               "s1_0": sc.s1_0, "v1_0": sc.v1_0, "lanes_count": 2,
               "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True,
                          "acceleration_range": (sc.a_min, sc.a_max),
                          "steering_range": (-sc.delta_max, sc.delta_max)}}
        if render:
            from .highway import RENDER_CONFIG
            cfg.update(RENDER_CONFIG)
        self.env = LaneChangeEnv(config=cfg, render_mode="rgb_array" if render else None)
        self.render = render
        self.reset()

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self.seed)
        self.k, self.applied, self._obs = 0, None, obs
        return obs.copy()

    def step(self, u, a1: float) -> np.ndarray:
        sc = self.sc
        a = min(max(float(u[0]), sc.a_min), sc.a_max)
        d = min(max(float(u[1]), -sc.delta_max), sc.delta_max)
        self.env.set_car1_acceleration(a1)
        act = np.array([2.0 * (a - sc.a_min) / (sc.a_max - sc.a_min) - 1.0,
                        d / sc.delta_max], dtype=np.float64)
        obs, *_ = self.env.step(act)
        ego = self.env.vehicle
        self.applied = ((float(ego.action["acceleration"]), float(ego.action["steering"])),
                        float(a1))
        self.k += 1
        self._obs = obs
        return obs.copy()

    @property
    def collided(self) -> bool:
        return bool(self.env.vehicle.crashed)

    def frame(self) -> np.ndarray:
        img = self.env.render()
        self.env.enable_auto_render = False
        return img

    def close(self) -> None:
        self.env.close()


# ============================================================================ the scenario


@dataclass(frozen=True)
class LaneChange:
    """The lane-change scenario's settings (SI units; ``rhsim run lane-change --set K=V``)."""

    name: str = "lane-change"
    steps: int = 60  # [-] policy steps
    policy_frequency: int = 5  # [Hz]
    simulation_frequency: int = 15  # [Hz]
    ego_speed0: float = 25.0  # [m/s] also v_hat, the linearization speed
    lead_speed0: float = 25.0  # [m/s] the lead in lane 0 holds it
    gap0: float = 30.0  # [m] to the lead, bumper to bumper
    s1_0: float = -20.0  # [m] car 1's x minus the ego's (centre to centre; < 0: behind)
    v1_0: float = 24.0  # [m/s] car 1's initial speed
    a_min: float = -3.0  # [m/s^2]
    a_max: float = 2.0  # [m/s^2]
    dv: float = 1.5  # [m/s] |v - v_hat| <= dv (the model's validity set, guaranteed)
    linearize: str = "once"  # "once": the model at ego_speed0 for the run; "window": per window
    v_min: float | None = None  # [m/s] the run's speed band (default ego_speed0 -+ dv)
    v_max: float | None = None
    v_grid: float = 0.5  # [m/s] "window": v_hat = the window's start speed rounded to this grid
    psi_max: float = 0.06  # [rad] |psi| <= psi_max (guaranteed)
    ay_max: float = 3.0  # [m/s^2] lateral acceleration bound (gives the steering bound)
    a1_min: float = -3.0  # [m/s^2] car 1's acceleration bounds
    a1_max: float = 2.0
    v1_min: float = 24.0  # [m/s] car 1's speed stays in [v1_min, v1_max] (assumed)
    v1_max: float = 26.0
    assume_margin: float = 1.0  # [m/s] the run is judged with the assumption slackened
    d_safe: float = 5.0  # [m] gap kept to a car whose lane the ego overlaps
    change_by: float = 8.0  # [s] the ego is asked to be in lane 1 by then
    horizon: int = 8
    eps: float = 0.05
    budget: float = 1.0  # [s]
    max_calls: int = 30
    method: str = "eps-cegis"
    reactive: bool = True
    reactive_depth: int = 0  # the deepest tree of affine nodes the reactive tier tries
    adversary: str = "gap-closer"
    adversary_start: int = 0
    objective: str = "abs(y - 4) + 0.5*abs(v - 25) + 0.1*abs(a)"
    # "room": |psi| <= 0.8 psi_max and room to car 1 (not proven invariant); "proven": the
    # three-mode set of scenarios.lanechange_terminal (Z3-proven robustly invariant)
    terminal_set: str = "room"

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "float" and not (isinstance(v, int | float) and math.isfinite(v)):
                raise ProblemError(f"{f.name} must be a finite number, got {v!r}", key=f.name)
        for key in ("dv", "psi_max", "ay_max", "d_safe", "change_by", "gap0", "budget", "eps"):
            if not getattr(self, key) > 0:
                raise ProblemError(f"{key} must be > 0, got {getattr(self, key)!r}", key=key)
        for key in ("lead_speed0", "assume_margin"):
            if not getattr(self, key) >= 0:
                raise ProblemError(f"{key} must be >= 0, got {getattr(self, key)!r}", key=key)
        self._check_band()
        if not (self.a_min < 0 < self.a_max and self.a1_min <= 0 <= self.a1_max):
            raise ProblemError("the acceleration bounds must contain 0", key="a_min")
        if not self.v1_min <= self.v1_0 <= self.v1_max:
            raise ProblemError(f"v1_0 ({self.v1_0}) must be in [v1_min, v1_max]", key="v1_0")
        lo, hi = self.speed_band
        if not lo < to_fraction(self.v1_min) <= to_fraction(self.v1_max) < hi:
            raise ProblemError(f"car 1's speed range [v1_min, v1_max] = [{self.v1_min}, "
                               f"{self.v1_max}] must lie inside the ego's band ([v_min, v_max] "
                               f"= [{float(lo):g}, {float(hi):g}], default ego_speed0 +- dv, "
                               "open): the ego could not keep its distance to a car faster or "
                               "slower than it may drive", key="v1_max")
        if self.adversary not in LANE_CHANGE_ADVERSARIES:
            raise ProblemError(f"unknown adversary {self.adversary!r} for lane-change; known: "
                               f"{', '.join(LANE_CHANGE_ADVERSARIES)}", key="adversary")
        if self.terminal_set not in ("room", "proven"):
            raise ProblemError(f"unknown terminal_set {self.terminal_set!r}; known: room, "
                               "proven", key="terminal_set")
        if self.terminal_set == "proven" and self.linearize != "once":
            raise ProblemError("terminal_set = \"proven\" is proved for the one model at "
                               "ego_speed0: it needs linearize = \"once\" (got "
                               f"{self.linearize!r})", key="terminal_set")
        if not (isinstance(self.steps, int) and self.steps >= 1):
            raise ProblemError(f"steps must be an int >= 1, got {self.steps!r}", key="steps")
        for vh in self.model_speeds():  # the error bound's regime (ProblemError naming the key)
            self.bound(vh)

    def _check_band(self) -> None:
        """The run's speed band and the linearization settings (typed errors naming the key)."""
        if self.linearize not in LINEARIZE:
            raise ProblemError(f"linearize must be one of {', '.join(LINEARIZE)}, got "
                               f"{self.linearize!r}", key="linearize")
        for key in ("v_min", "v_max", "v_grid"):
            v = getattr(self, key)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)
                                  or not math.isfinite(v)):
                raise ProblemError(f"{key} must be a finite number, got {v!r}", key=key)
        lo, hi = self.speed_band
        if not 0 < lo < hi:
            raise ProblemError(f"the speed band [v_min, v_max] = [{float(lo):g}, {float(hi):g}]"
                               " must satisfy 0 < v_min < v_max", key="v_min")
        if not lo <= to_fraction(self.ego_speed0) <= hi:
            raise ProblemError(f"ego_speed0 ({self.ego_speed0:g}) must lie in the speed band "
                               f"[v_min, v_max] = [{float(lo):g}, {float(hi):g}]",
                               key="ego_speed0")
        if self.linearize == "window":
            if not self.v_grid > 0:
                raise ProblemError(f"v_grid must be > 0, got {self.v_grid!r}", key="v_grid")
            if not to_fraction(self.v_grid) / 2 <= to_fraction(self.dv):
                raise ProblemError(f"v_grid/2 ({self.v_grid / 2:g}) must be <= dv ({self.dv:g}):"
                                   " a window's start speed must lie in its model's set "
                                   "|v - v_hat| <= dv", key="v_grid")
    # ------------------------------------------------------------------ derived

    @property
    def period(self) -> float:
        return 1.0 / self.policy_frequency

    @property
    def v_hat(self) -> float:
        """The linearization speed of ``linearize = "once"`` (and the cruise speed)."""
        return self.ego_speed0

    @property
    def speed_band(self) -> tuple[Fraction, Fraction]:
        """The run's speed band ``[v_min, v_max]`` (exact; default ``ego_speed0 -+ dv``),
        kept by the guarantee."""
        vh, dv = to_fraction(self.v_hat), to_fraction(self.dv)
        lo = vh - dv if self.v_min is None else to_fraction(self.v_min)
        hi = vh + dv if self.v_max is None else to_fraction(self.v_max)
        return lo, hi

    @property
    def delta_max(self) -> float:
        """The largest steering angle whose lateral acceleration ``v^2 sin(beta) / (L/2)`` at
        the band's top speed (``v_max``, default ``v_hat + dv``) is ``ay_max`` [rad]."""
        v = self.v_hat + self.dv if self.v_max is None else float(self.v_max)
        sb = self.ay_max * LENGTH / (2 * v * v)
        if not 0 < sb < 1:
            raise ProblemError(f"ay_max ({self.ay_max}) too large for this speed", key="ay_max")
        return math.atan(2 * math.tan(math.asin(sb)))

    # ------------------------------------------------------------------ the window's model

    def window_speed(self, v) -> Fraction | None:
        """The linearization speed of a window starting at speed ``v``: ``None`` (the run's
        one model, at ``v_hat``) for ``linearize = "once"``; else ``v`` (its binary value)
        rounded to the nearest multiple of ``v_grid``, so ``|v - v_hat_k| <= v_grid/2 <= dv``
        (docs/design.md, section 'Per-window linearization'), kept among
        :meth:`model_speeds` (a speed outside the band, after an uncertified step, gets the
        nearest end's model: its window cannot be certified, the guarantee failing at its
        start)."""
        if self.linearize == "once":
            return None
        g = to_fraction(self.v_grid)
        lo, hi = self.speed_band
        n = min(max(round(exact_value(float(v)) / g), round(lo / g)), round(hi / g))
        return g * n

    def model_speeds(self) -> list[Fraction | None]:
        """Every linearization speed a window in the band can use (``[None]`` once)."""
        if self.linearize == "once":
            return [None]
        lo, hi = self.speed_band
        g = to_fraction(self.v_grid)
        return [g * n for n in range(round(lo / g), round(hi / g) + 1)]

    def window_band(self, vh: Fraction | None = None) -> tuple[Fraction, Fraction]:
        """The speeds the window of model ``vh`` keeps: the run's band (once), or the run's
        band within ``vh -+ dv`` (per window: the set its error box holds on)."""
        lo, hi = self.speed_band
        if vh is None:
            return lo, hi
        dv = to_fraction(self.dv)
        return max(lo, vh - dv), min(hi, vh + dv)

    def lateral_set(self, vh: Fraction | None = None) -> LateralSet:
        """The set ``S`` of the model ``vh`` (:class:`scenarios.lateral.LateralSet`): centred
        at ``v_hat`` with ``dv`` (once, the band ``v_hat -+ dv``), at ``v_hat`` with the
        band's farther end (once, a set band), or at ``vh`` with ``dv`` (per window)."""
        if vh is None:
            v_hat, dv = self.v_hat, self.dv
            if self.v_min is not None or self.v_max is not None:
                lo, hi = self.speed_band
                exact = max(to_fraction(v_hat) - lo, hi - to_fraction(v_hat))
                dv = float(exact)
                if Fraction(dv) < exact:
                    dv = math.nextafter(dv, math.inf)
        else:
            v_hat, dv = float(vh), self.dv
        return LateralSet(v_hat, dv, self.psi_max, self.delta_max, self.a_min,
                          self.a_max, self.policy_frequency, self.simulation_frequency)

    def bound(self, vh: Fraction | None = None):
        """The error box of the model ``vh`` (:func:`scenarios.lateral.mismatch_bound`)."""
        return _bound(self.lateral_set(vh))

    def system(self, vh: Fraction | None = None):
        """The linearized model at ``vh`` (default the run's, at ``v_hat``)."""
        v = Fraction(self.v_hat) if vh is None else Fraction(vh)
        return _system(v, self.policy_frequency, self.simulation_frequency)

    def model(self, vh: Fraction | None = None) -> WindowModel:
        """The model of linearization speed ``vh`` (``None``: the run's, at ``v_hat``) as a
        :class:`mpc.models.WindowModel`: the same object for the same speed, so the LP caches
        of :mod:`synth.linear` are reused across the windows that share it."""
        return _window_model(self, vh)

    def model_at(self, x) -> WindowModel:
        """The model of the window starting at the observed ``x`` (:mod:`mpc.models`):
        :meth:`model` of :meth:`window_speed` of its speed."""
        return _window_model(self, self.window_speed(x[1]))

    def model_label(self, vh: Fraction | None) -> dict:
        """What a step's record says of its model: ``{"v_hat": "49/2"}`` (exact)."""
        return {"v_hat": str(Fraction(self.v_hat) if vh is None else Fraction(vh))}

    @property
    def half_width(self) -> Fraction:
        """The ego body's lateral half-extent at any ``|psi| <= psi_max``:
        ``(W/2) cos psi + (L/2) |sin psi| <= W/2 + (L/2) psi_max``."""
        return Fraction(WIDTH) / 2 + Fraction(LENGTH) / 2 * to_fraction(self.psi_max)

    def lane_of(self, y: float) -> int:
        """The lane whose span holds the ego's centre (0 or 1)."""
        return int(y >= LANE_WIDTH / 2)

    def in_target(self, y: float) -> bool:
        """The ego's body is wholly in lane 1 (any heading within ``psi_max``)."""
        return Fraction(y) >= Fraction(LANE_WIDTH) / 2 + self.half_width

    # ------------------------------------------------------------------ the spec

    def guarantee(self, vh: Fraction | None = None):
        """The step-wise guarantee (module docstring) with the speed band of the model ``vh``
        (:meth:`window_band`; default the run's band: what the run is judged by)."""
        w, lw, d = self.half_width, Fraction(LANE_WIDTH), to_fraction(self.d_safe)
        lo, hi = self.window_band(vh)
        pm = to_fraction(self.psi_max)
        y, s1 = var("y"), var("s1")
        return conj(var("v") >= lo, var("v") <= hi, var("psi") <= pm,
                    var("psi") >= -pm, y >= -lw / 2 + w, y <= 3 * lw / 2 - w,
                    disj(y >= lw / 2 + w, var("gap") >= d),
                    disj(y <= lw / 2 - w, s1 >= Fraction(LENGTH) + d,
                         s1 <= -(Fraction(LENGTH) + d)))

    def assumption(self, margin: float = 0.0):
        return conj(pred({"v1": 1}, ">=", to_fraction(self.v1_min) - to_fraction(margin)),
                    pred({"v1": 1}, "<=", to_fraction(self.v1_max) + to_fraction(margin)))

    @property
    def phi(self):
        return Implies(self.assumption(self.assume_margin), self.guarantee())

    @property
    def phi_text(self) -> str:
        return str(self.phi)

    def bounds(self, vh: Fraction | None = None) -> dict:
        D = Fraction(self.delta_max)
        return {"a": [self.a_min, self.a_max], "delta": [-D, D],
                "a1": [self.a1_min, self.a1_max], **self.bound(vh).bounds()}

    def safe_law(self, target: float | None = None, vh: Fraction | None = None):
        """Lane keeping toward ``target`` (default: the nearest lane centre) at ``v_hat``: a
        PD law on ``y`` and ``psi``, clipped to the input set, keeping the speed band of the
        model ``vh`` (:meth:`window_band`; per window its steering gain at ``vh``, its speed
        drawn toward ``v_hat`` within the band). The uncertified fallback and, toward lane 1,
        the warm start."""
        D, T = self.delta_max, self.period
        lo_f, hi_f = (float(b) for b in self.window_band(vh))
        if vh is None and self.v_min is None and self.v_max is None:
            vh, vc = self.v_hat, self.v_hat  # the band is v_hat -+ dv: as it always was
            lo_f, hi_f = vh - self.dv, vh + self.dv
        else:
            vh = self.v_hat if vh is None else float(vh)
            vc = min(max(self.v_hat, lo_f), hi_f)

        def act(x) -> np.ndarray:
            y, psi, v = float(x[3]), float(x[4]), float(x[1])
            yc = target if target is not None else LANE_WIDTH * round(y / LANE_WIDTH)
            # desired heading toward the centre, then steer the heading there in ~0.6 s
            cap = 0.5 * self.psi_max
            psi_d = float(np.clip(-0.25 * (y - yc), -cap, cap))
            delta = (psi_d - psi) / (3 * T) * LENGTH / vh
            a = -0.5 * (v - vc)
            if y > LANE_WIDTH / 2 - float(self.half_width):  # overlapping lane 1: away from
                s1 = float(x[5])  # car 1, to the speed band's edge (the terminal's room)
                edge = hi_f - 0.05 if s1 < 0 else lo_f + 0.05
                a = (edge - v) / T
            lo = max(self.a_min, (lo_f - v) / T)  # keep the speed band
            hi = min(self.a_max, (hi_f - v) / T)
            a = float(np.clip(a, min(lo, hi), max(lo, hi)))
            return np.array([a, float(np.clip(delta, -D, D))])
        return act

    def spec(self, vh: Fraction | None = None) -> Spec:
        """The loop's spec for the model ``vh`` (default the run's; :meth:`model_at` per
        window): its guarantee, error box, safe law and terminal use that model's band."""
        system = self.system(vh)
        law, go = self.safe_law(vh=vh), self.safe_law(target=LANE_WIDTH, vh=vh)

        def preferred(x, H: int) -> np.ndarray:
            plan, xk = np.zeros((H, 2)), np.asarray(x, float).copy()
            for t in range(H):
                plan[t] = go(xk)
                xk = system.A @ xk + system.B @ plan[t] + system.c
            return plan

        if self.terminal_set == "proven":
            terminal = self.terminal().formula
            law = self._mode_law(law)
        else:
            pm = to_fraction(self.psi_max) * Fraction(4, 5)
            terminal = conj(var("psi") <= pm, var("psi") >= -pm, self._room(vh))
        objective = None
        if self.objective:
            objective = parse_objective(self.objective, dict.fromkeys(DISTURBANCES, 0),
                                        states=STATES, inputs=INPUTS, disturbances=DISTURBANCES)
        return Spec(guarantee=self.guarantee(vh), bounds=self.bounds(vh), safe_action=law,
                    assume=self.assumption(), judge=self.phi, preferred=preferred,
                    terminal=terminal,
                    objective=objective)

    def _mode_law(self, outside):
        """The safe action with the proven set: in a lane-1 mode, or past ``y = 1/2`` with
        that mode's speed and room rows met, the lane-1 mode's law (which keeps a lane-1 mode
        a lane-1 mode, so the hints "one input, then the safe action" end there); else
        ``outside`` (lane keeping)."""
        from .lanechange_terminal import _holds

        term = self.terminal()
        _, behind, ahead = term.modes

        def act(x) -> np.ndarray:
            m = behind if x[5] < 0 else ahead
            if x[3] >= 0.5 and _holds(m.entry, x) and term.mode_of(x) is not term.modes[0]:
                return m.law(x)
            return outside(x)
        return act

    def terminal(self):
        """The terminal set, proven robustly invariant by Z3 (:mod:`scenarios.
        lanechange_terminal`; docs/design.md, section "The lane change's terminal set")."""
        from .lanechange_terminal import lane_change_terminal

        return lane_change_terminal(self)

    def _room(self, vh: Fraction | None = None):
        """The terminal's room to car 1 while overlapping lane 1: with car 1 behind,
        ``s1 <= -(L + d) - (v_top - v) - 1/2`` with ``v_top = v_hat + dv`` (what car 1 may
        gain while the ego speeds up to the band's top at ``a_max``, ``r^2/(2 a_max) + r T <=
        r`` for ``r = v_top - v <= 3`` m/s at the bundled settings; car 1 is assumed no faster
        than ``v1_max < v_top``), ahead, ``s1 >= L + d + (v - v_bottom) + 1/2``. The fallback
        law drives to that edge of the band. Not proven invariant (module docstring); the
        proven set is :meth:`terminal`. Per window, ``v_top`` and ``v_bottom`` are the
        window's band's (:meth:`window_band`)."""
        w, lw, d = self.half_width, Fraction(LANE_WIDTH), to_fraction(self.d_safe)
        ld = Fraction(LENGTH) + d + Fraction(1, 2)
        v_bottom, v_top = self.window_band(vh)
        behind = pred({"s1": 1, "v": -1}, "<=", -ld - v_top)
        ahead = pred({"s1": 1, "v": -1}, ">=", ld - v_bottom)
        return disj(var("y") <= lw / 2 - w, ahead, behind)

    def rhc(self, probe: list | None = None) -> RecedingHorizon:
        from mpc.config import RHCConfig

        cfg = RHCConfig(horizon=self.horizon, eps=self.eps, budget=self.budget,
                        max_calls=self.max_calls, method=self.method, reactive=self.reactive,
                        reactive_depth=self.reactive_depth)
        from mpc.tiers.shifted import ShiftedTier

        from .lanechange_terminal import ContinuationTier

        base = self.model(self.window_speed(self.ego_speed0))
        rhc = RecedingHorizon(base.system, base.spec, cfg, models=self.model_at)
        if self.terminal_set != "proven":
            return rhc
        # the continuation under the terminal modes' laws, where the shifted plan would be
        # (docs/design.md, section "The lane change's terminal set")
        i = next(i for i, t in enumerate(rhc.tiers) if isinstance(t, ShiftedTier))
        rhc.tiers.insert(i, ContinuationTier(self.terminal()))
        if probe is not None:  # measure the continuation at every step (it never wins there)
            rhc.tiers.insert(0, ContinuationTier(self.terminal(), probe))
        return rhc

    def with_settings(self, settings: dict[str, str]) -> LaneChange:
        """``--set KEY=VALUE`` overrides, parsed by each field's type (``v_min``/``v_max``:
        a number, or ``none`` for the default band)."""
        types = _field_types()
        changes = {}
        for key, text in settings.items():
            if key not in types:
                raise ProblemError(f"unknown lane-change setting {key!r}; known: "
                                   f"{', '.join(types)}", key=key)
            typ = types[key]
            try:
                changes[key] = (text.lower() in ("1", "true", "yes", "on")) if typ is bool \
                    else None if key in _OPTIONAL and text.lower() in ("none", "") \
                    else typ(text)
            except ValueError:
                raise ProblemError(f"setting {key}={text!r}: expected a {typ.__name__}",
                                   key=key) from None
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return asdict(self)


def load_lane_change(path: str | Path = BUNDLED_FILE) -> LaneChange:
    """The scenario of a lane-change TOML file: ``[scenario] kind = "lane-change"`` and any
    :class:`LaneChange` field in ``[scenario]``; ``[objective] minimize``."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ProblemError(f"cannot read {path}: {exc}", str(path)) from None
    table = dict(data.get("scenario", {}))
    table.pop("kind", None)
    if "objective" in data:
        table["objective"] = data["objective"].get("minimize", "")
    known = _field_types()
    for key, value in table.items():
        if key not in known:
            raise ProblemError(f"unknown lane-change setting {key!r}; known: "
                               f"{', '.join(known)}", str(path), key=f"scenario.{key}")
        if known[key] is float and isinstance(value, int) and not isinstance(value, bool):
            table[key] = float(value)
        elif not isinstance(table[key], known[key]):
            raise ProblemError(f"expected a {known[key].__name__}, got {value!r}", str(path),
                               key=f"scenario.{key}")
    return LaneChange(**table)


_OPTIONAL = ("v_min", "v_max")  # float or None (the default band)


def _field_types() -> dict[str, type]:
    """Each setting's type (``v_min``/``v_max``: float, or None for the default)."""
    return {f.name: float if f.name in _OPTIONAL else type(getattr(LaneChange(), f.name))
            for f in fields(LaneChange)}


@functools.lru_cache(maxsize=256)
def _system(vh: Fraction, policy_frequency: int, simulation_frequency: int):
    return lane_change_model(vh, policy_frequency, simulation_frequency)


@functools.lru_cache(maxsize=256)
def _bound(s: LateralSet):
    return mismatch_bound(s)


@functools.lru_cache(maxsize=256)
def _window_model(sc: LaneChange, vh: Fraction | None) -> WindowModel:
    """The model of linearization speed ``vh`` (``None``: the run's), built once per scenario
    and speed: the same system and spec objects for every window that uses it."""
    return WindowModel(sc.system(vh), sc.spec(vh), sc.model_label(vh))


def is_lane_change(text: str) -> bool:
    """``text`` names the bundled lane-change scenario or a file of ``kind = "lane-change"``."""
    if text == "lane-change":
        return True
    p = Path(text)
    if p.suffix == ".toml" and p.is_file():
        try:
            return tomllib.loads(p.read_text()).get("scenario", {}).get("kind") == "lane-change"
        except (OSError, tomllib.TOMLDecodeError):
            return False
    return False


# ============================================================================ adversaries


@dataclass
class GapCloser:
    """Car 1 closes the gap as soon as the ego moves toward lane 1 (``y > y_moved`` or a
    heading toward it): full acceleration while behind the ego, full braking while ahead,
    kept in car 1's speed range; otherwise it holds its speed."""

    bounds: tuple[float, float]
    period: float
    v_min: float
    v_max: float
    y_moved: float = 0.2

    def reset(self, seed: int) -> None:
        pass

    def __call__(self, k, x, plan) -> float:
        y, psi, s1, v1 = float(x[3]), float(x[4]), float(x[5]), float(x[6])
        moving = y > self.y_moved or psi > 0.005
        w = 0.0 if not moving else (self.bounds[1] if s1 < 0 else self.bounds[0])
        return feasible_accel(w, v1, self.bounds, self.period, self.v_max, self.v_min)


class _OnCar1:
    """One of :mod:`scenarios.adversaries`' lead drivers driving car 1: it sees ``(s1, v,
    v1)`` (they read the lead's speed, ``obs[2]``)."""

    def __init__(self, inner, start: int):
        self.inner, self.start = inner, start

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)

    def __call__(self, k, x, plan) -> float:
        if k < self.start:
            return 0.0
        return self.inner(k, np.array([x[5], x[1], x[6]]), plan)


class _WorstCase:
    """Car 1's acceleration of the disturbance sequence that most lowers the robustness of
    the ego's plan over the next H steps (:func:`synth.oracles.worst_disturbance`, the
    lane-change window without the terminal); the model-error coordinates it picks are
    not applied (the simulator decides them)."""

    def __init__(self, sc: LaneChange):
        self.sc, self._specs = sc, {}
        self._last = np.zeros(2)

    def _model(self, x):
        """The window's model at ``x`` (the loop's, :meth:`LaneChange.model_at`), its spec
        without the terminal."""
        import dataclasses

        m = self.sc.model_at(x)
        if id(m) not in self._specs:
            self._specs[id(m)] = (m, dataclasses.replace(m.spec, terminal=None, tail=None,
                                                         objective=None))
        return m.system, self._specs[id(m)][1]

    def reset(self, seed: int) -> None:
        self._last = np.zeros(2)

    def __call__(self, k, x, plan) -> float:
        from mpc.spec import window_problem
        from synth.oracles import worst_disturbance

        sc, H = self.sc, self.sc.horizon
        if k < sc.adversary_start:
            return 0.0
        plan = np.tile(self._last, (H, 1)) if plan is None else \
            np.asarray(plan, float).reshape(-1, 2)[:H]
        if len(plan) < H:
            plan = np.vstack([plan, np.repeat(plan[-1:], H - len(plan), axis=0)])
        self._last = plan[0].copy()
        system, spec = self._model(x)
        problem = window_problem(system, spec, H, None, x)
        w, _ = worst_disturbance(problem, plan, timeout_ms=2000)
        w0 = sc.a1_min if w is None else float(w[0, 0])
        return feasible_accel(w0, x[6], (sc.a1_min, sc.a1_max), sc.period, sc.v1_max,
                              sc.v1_min)


def make_car1_adversary(sc: LaneChange, name: str, seed: int):
    b, T, s = (sc.a1_min, sc.a1_max), sc.period, sc.adversary_start
    speeds = dict(v_min=sc.v1_min, v_max=sc.v1_max)
    if name == "gap-closer":
        adv = GapCloser(b, T, **speeds)
    elif name == "worst-case":
        adv = _WorstCase(sc)
    elif name == "hard-brake":
        adv = _OnCar1(HardBrake(b, T, brake_steps=(s, s + 15), **speeds), 0)
    elif name == "stop-and-go":
        adv = _OnCar1(StopAndGo(b, T, start_steps=(s, s + 10), **speeds), 0)
    elif name == "random":
        adv = _OnCar1(RandomAccel(b, T, **speeds), s)
    else:
        raise ProblemError(f"unknown adversary {name!r} for lane-change; known: "
                           f"{', '.join(LANE_CHANGE_ADVERSARIES)}", key="adversary")
    adv.reset(seed)
    return adv


# ============================================================================ the episode

CSV_COLUMNS = ("k", "time", "gap", "v", "vl", "y", "psi", "s1", "v1", "lane", "u", "delta",
               "w", "verdict", "latency_ms", "oracle_calls", "robustness_so_far")


@dataclass
class LaneChangeResult:
    scenario: LaneChange
    seed: int
    controller: str
    adversary: str
    states: np.ndarray  # (N+1, 7)
    u: np.ndarray  # (N, 2)
    w: np.ndarray  # (N,) car 1's acceleration
    verdicts: list[str]
    latency_ms: np.ndarray
    oracle_calls: np.ndarray
    robustness_so_far: np.ndarray
    collided: bool
    records: list = field(default_factory=list, repr=False)
    notes: list[str] = field(default_factory=list)
    frames: list = field(default_factory=list, repr=False)
    cpu_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the controller's CPU time

    @property
    def steps(self) -> int:
        return len(self.u)

    @property
    def times(self) -> np.ndarray:
        return np.arange(len(self.states)) * self.scenario.period

    @property
    def robustness(self) -> float:
        return float(self.robustness_so_far[-1]) if len(self.robustness_so_far) else math.inf

    @property
    def assumption_broken_steps(self) -> list[int]:
        """Certified steps whose executed disturbance the assumption they were certified under
        did not admit (``StepRecord.assumption_held`` False): their certificates do not cover
        what happened (as :attr:`scenarios.episode.EpisodeResult.assumption_broken_steps`)."""
        return [r.k for r in self.records if r.assumption_held is False]

    def lane_change_step(self) -> int | None:
        """The first state whose ego body is wholly in lane 1."""
        for k, x in enumerate(self.states):
            if self.scenario.in_target(x[3]):
                return k
        return None

    def summary(self) -> dict:
        lat, sc = self.latency_ms, self.scenario
        k_lc = self.lane_change_step()
        ok = bool(self.robustness >= 0 and not self.collided)
        in_lane1 = sc.in_target(self.states[-1, 3])
        return {
            "kind": "lane-change", "scenario": sc.name, "seed": self.seed,
            "controller": self.controller, "adversary": self.adversary, "collided": self.collided,
            "robustness": self.robustness, "satisfied": ok, "steps": self.steps,
            "lane_changed": bool(ok and in_lane1),
            "lane_change_time": None if k_lc is None else float(self.times[k_lc]),
            "lane_changed_in_time": bool(ok and in_lane1 and k_lc is not None
                                         and self.times[k_lc] <= sc.change_by),
            "final_lane": sc.lane_of(self.states[-1, 3]),
            "min_abs_s1_while_overlapping": _min_s1(self),
            "step_latency_ms": {
                "median": float(np.median(lat)) if len(lat) else 0.0,
                "p95": float(np.percentile(lat, 95)) if len(lat) else 0.0,
                "max": float(np.max(lat)) if len(lat) else 0.0},
            "verdicts": {str(v): self.verdicts.count(v) for v in (*VERDICTS, "idm")
                         if v in self.verdicts or v in VERDICTS},
            "certified_steps": sum(1 for r in self.records if r.certificate is not None),
            "assumption_broken_steps": self.assumption_broken_steps,
            "oracle_calls": int(np.sum(self.oracle_calls)),
            "model_error_box": _box_of(sc, self),
            "linearization_speeds": _speeds_of(sc, self),
            "delta_max": sc.delta_max,
            "phi": sc.phi_text, "config": sc.to_dict(), "notes": self.notes[:20],
        }

    def write(self, out: Path) -> None:
        from .episode import step_json

        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(self.summary(), indent=2) + "\n")
        with (out / "trajectory.csv").open("w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(CSV_COLUMNS)
            n = self.steps
            for k in range(n + 1):
                x = self.states[k]
                row = [k, repr(float(self.times[k])), *(repr(float(c)) for c in x),
                       self.scenario.lane_of(x[3])]
                if k < n:
                    row += [repr(float(self.u[k, 0])), repr(float(self.u[k, 1])),
                            repr(float(self.w[k])), self.verdicts[k],
                            repr(float(self.latency_ms[k])), int(self.oracle_calls[k]),
                            repr(float(self.robustness_so_far[k]))]
                else:
                    row += [""] * 7
                wr.writerow(row)
        if self.records:
            with (out / "certificates.jsonl").open("w") as fh:
                for r in self.records:
                    fh.write(json.dumps(step_json(r), allow_nan=False) + "\n")


def _used(sc: LaneChange, res: LaneChangeResult) -> list:
    """The linearization speeds of the run's windows (``[None]``: the run's one model): what
    the records say, or for a run without them (the baseline) the rule at each step's
    start."""
    if sc.linearize == "once":
        return [None]
    vhs = {Fraction(r.model["v_hat"]) for r in res.records if getattr(r, "model", None)}
    vhs = vhs or {sc.window_speed(x[1]) for x in res.states[:max(len(res.states) - 1, 1)]}
    return sorted(vhs)


def _box_of(sc: LaneChange, res: LaneChangeResult) -> dict:
    """The error box per policy step: the run's model's, or per window the hull of the
    boxes the windows used."""
    boxes = [sc.bound(vh).bounds() for vh in _used(sc, res)]
    return {k: [float(min(b[k][0] for b in boxes)), float(max(b[k][1] for b in boxes))]
            for k in boxes[0]}


def _speeds_of(sc: LaneChange, res: LaneChangeResult) -> list[float]:
    return [float(sc.v_hat) if vh is None else float(vh) for vh in _used(sc, res)]


def _min_s1(res: LaneChangeResult) -> float | None:
    w = res.scenario.half_width
    over = [abs(x[5]) for x in res.states if Fraction(x[3]) > Fraction(LANE_WIDTH) / 2 - w]
    return float(min(over)) if over else None


def robustness_per_step(sc: LaneChange, states, u, w, formula=None) -> np.ndarray:
    """The robustness of ``formula`` (default ``phi``) at every recorded state (the model-error
    signals read as 0)."""
    from synth.robustness import robustness_trace

    trace = {n: states[:, i] for i, n in enumerate(STATES)}
    pad = np.vstack([u, u[-1:]]) if len(u) else np.zeros((1, 2))
    trace.update(a=pad[:, 0], delta=pad[:, 1], a1=np.append(w, w[-1] if len(w) else 0.0))
    for n in ("ex", "ey", "epsi"):
        trace[n] = np.zeros(len(states))
    return robustness_trace(sc.phi if formula is None else formula, trace)


def run_lane_change(sc: LaneChange, seed: int = 0, *, controller: str = "rhc",
                    adversary: str | None = None, gif: bool = False,
                    progress=None, probe: list | None = None) -> LaneChangeResult:
    """One closed-loop lane-change episode: the loop of :mod:`mpc.loop` (``rhc``) or
    highway-env's IDM+MOBIL ``MDPVehicle`` baseline (``idm``, :mod:`scripts.comparators.
    lane_change`) against car 1's adversary. ``probe`` (a list, ``terminal_set = "proven"``)
    collects the continuation's check at every step (:class:`~scenarios.lanechange_terminal.
    ContinuationTier`)."""
    from synth.smt import fresh_context

    adv_name = adversary or sc.adversary
    if adv_name not in LANE_CHANGE_ADVERSARIES:
        raise ProblemError(f"unknown adversary {adv_name!r} for lane-change; known: "
                           f"{', '.join(LANE_CHANGE_ADVERSARIES)}", key="adversary")
    if controller not in ("rhc", "idm"):
        raise ProblemError(f"unknown controller {controller!r} for lane-change; known: rhc, "
                           "idm", key="controller")
    fresh_context()
    world = LaneChangeWorld(sc, seed, render=gif)
    adv = make_car1_adversary(sc, adv_name, seed)
    x = world.reset()
    states, us, ws, verdicts, lat, calls, records, notes, frames = [x], [], [], [], [], [], [], \
        [], []
    collided, cpu = False, []
    ctrl = sc.rhc(probe) if controller == "rhc" else _Idm(sc, world)
    ctrl.reset(x)
    try:
        for k in range(sc.steps):
            if gif:
                frames.append(world.frame())
            t0, c0 = time.perf_counter(), time.process_time()
            if controller == "rhc":
                u, rec = ctrl.act(x)
                records.append(rec)
                verdicts.append(str(rec.verdict))
                lat.append(rec.latency_ms)
                calls.append(rec.oracle_calls)
                plan = rec.plan
                if rec.verdict == Decision.FALLBACK:
                    notes.append(f"step {k}: fallback ({rec.note or 'no tier certified'})")
            else:
                u, plan = ctrl.act(x), None
                verdicts.append("idm")
                lat.append((time.perf_counter() - t0) * 1000.0)
                calls.append(0)
            cpu.append((time.process_time() - c0) * 1000.0)
            a1 = float(adv(k, x, plan))
            x = world.step(u, a1)
            ua = np.array([min(max(float(u[0]), sc.a_min), sc.a_max),
                           min(max(float(u[1]), -sc.delta_max), sc.delta_max)])
            if controller == "idm":
                ua = np.array(world.applied[0])
            us.append(ua)
            ws.append(a1)
            states.append(x)
            if controller == "rhc":
                ctrl.observe(ua, x)
            if progress is not None:
                progress(k + 1)
            if world.collided:
                collided = True
                notes.append(f"step {k}: collision")
                break
        if gif:
            frames.append(world.frame())
    finally:
        world.close()
    S, U, W = np.array(states), np.array(us).reshape(-1, 2), np.array(ws)
    rho = np.minimum.accumulate(robustness_per_step(sc, S, U, W))[1:] if len(U) else np.zeros(0)
    return LaneChangeResult(sc, seed, controller, adv_name, S, U, W, verdicts,
                            np.array(lat), np.array(calls), rho, collided, records, notes,
                            frames, np.array(cpu))


class _Idm:
    """highway-env's own lane-changing behaviour as the baseline: each step the ego's inputs
    are those an :class:`~highway_env.vehicle.behavior.IDMVehicle` in the ego's state would
    command -- IDM for the speed (target ``v_hat``), MOBIL to decide when to change lanes (its
    safety criterion: the new follower brakes at most ``LANE_CHANGE_MAX_BRAKING_IMPOSED`` =
    2 m/s^2; its incentive threshold set to -10 m/s^2 so it goes to lane 1 as soon as MOBIL
    finds it safe, and lane changes off once there), its steering controller for the lane
    change -- clipped to the ego's input set by the world."""

    def __init__(self, sc: LaneChange, world: LaneChangeWorld):
        self.sc, self.world = sc, world

    def reset(self, x) -> None:
        from highway_env.vehicle.behavior import IDMVehicle

        env, ego = self.world.env, self.world.env.vehicle
        self.shadow = IDMVehicle(env.road, ego.position.copy(), ego.heading, ego.speed,
                                 target_lane_index=ego.lane_index, target_speed=self.sc.v_hat)
        self.shadow.LANE_CHANGE_MIN_ACC_GAIN = -10.0
        self.shadow.timer = 0.0

    def act(self, x) -> np.ndarray:
        env, ego, sh = self.world.env, self.world.env.vehicle, self.shadow
        sh.position, sh.heading, sh.speed = ego.position.copy(), ego.heading, ego.speed
        sh.lane_index = ego.lane_index
        sh.lane = env.road.network.get_lane(sh.lane_index)
        if sh.lane_index[2] == 1:
            sh.enable_lane_change = False
        sh.timer += self.sc.period
        road_vehicles = env.road.vehicles
        env.road.vehicles = [sh if v is ego else v for v in road_vehicles]
        try:
            sh.act()
        finally:
            env.road.vehicles = road_vehicles
        return np.array([float(sh.action["acceleration"]), float(sh.action["steering"])])
