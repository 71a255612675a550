"""The highway world: an ego car following ONE adversarial lead car in highway-env.

The world is a thin layer over :class:`highway_env.envs.HighwayEnv`:

- the ego is a plain kinematic :class:`~highway_env.vehicle.kinematics.Vehicle` driven by
  ``ContinuousAction(longitudinal=True, lateral=False)``, so its steering is exactly 0, its
  heading stays exactly 0 and it never leaves its lane;
- the lead is a :class:`LeadVehicle` whose acceleration is commanded each policy step by an
  adversary (see :mod:`scenarios.adversaries`) and that never reverses;
- no other traffic, except an optional *cut-in* car (:class:`CutIn`) in the adjacent lane;
- the observation is exactly ``(gap, v_ego, v_lead)`` as float64, computed without the pandas
  based Kinematics observation (~4 ms a step in highway-env, ~0.01 ms here).

Exactness of the linear model
-----------------------------
highway-env integrates each vehicle by explicit Euler at ``dt = 1/simulation_frequency``,
position before speed, and holds a policy action for ``N = simulation_frequency //
policy_frequency`` substeps. With zero steering and zero heading the longitudinal motion is
therefore *exactly* the linear system returned by :func:`longitudinal_model` (up to float
rounding, ~1e-12 over hundreds of metres), as long as, at the start of every substep,

- every speed is within highway-env's soft limits ``[Vehicle.MIN_SPEED, Vehicle.MAX_SPEED]
  = [-40, 40]`` m/s (above 40 ``Vehicle.clip_actions`` replaces the acceleration by
  ``min(a, 40 - v)``; the ego speed may *end* a policy step above 40, the step after that is
  no longer exact);
- the lead's commanded braking does not have to be clamped, i.e. ``v_lead + w T >= 0``
  (the :class:`LeadVehicle` clamp ``a >= -v/dt`` is a safety net that keeps the speed >= 0;
  once it acts the model over-predicts the lead's deceleration). The adversaries of
  :mod:`scenarios.adversaries` command ``w >= -v_lead / T`` so they stay in the exact regime;
- nothing has crashed (a crashed vehicle brakes with ``a = -v`` and is pushed by an impact).

The ego is *not* clamped at zero speed: a controller that keeps braking at standstill makes it
reverse (the model stays exact down to -40 m/s); keeping ``v >= 0`` is the controller's job.

Cut-in
------
With ``WorldConfig.cut_in`` a second car drives in the adjacent lane at a constant speed and,
at the first policy step boundary ``t_k = k T >= CutIn.time``, starts a highway-env lane change
(a :class:`~highway_env.vehicle.controller.ControlledVehicle` steering controller) into the
ego's lane. At the end of the first policy step after which its closest lane is the ego's lane
and its centre is ahead of the ego's centre, it *becomes the lead* (latched, never switches
back): from then on the observation's ``gap`` and ``v_lead`` refer to it, the adversary's
acceleration is applied to it, and the original lead is released
(it accelerates away and stops colliding, so the adversary can drive the new lead into the
space it left). :attr:`World.lead_switched` and the ``lead_id`` in
:attr:`World.info` tell the caller that the observation jumped (a receding-horizon controller
must treat that step as a new initial state). While the cut-in car is still steering its
x-velocity is ``v cos(heading + beta) < v``, so the model is approximate until it has settled
in the lane (about 2 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
from gymnasium import spaces
from highway_env.envs import HighwayEnv
from highway_env.envs.common.action import action_factory
from highway_env.envs.common.observation import ObservationType
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.controller import ControlledVehicle
from highway_env.vehicle.graphics import VehicleGraphics
from highway_env.vehicle.kinematics import Vehicle

from synth.errors import BoundsError, ProblemError

__all__ = [
    "ENV_ID",
    "STATE_NAMES",
    "CutIn",
    "CutInVehicle",
    "FollowEnv",
    "FollowObservation",
    "LeadVehicle",
    "World",
    "WorldConfig",
    "longitudinal_matrices",
    "longitudinal_model",
]

ENV_ID = "rhsim/FollowWorld-v0"  # = scenarios.gym_env.WORLD_ENV_ID (that module registers it)
"""Gymnasium id of the raw world :class:`FollowEnv` (the lead stays passive unless driven by
``set_lead_acceleration``; registered by ``import scenarios``,
:func:`scenarios.gym_env.register_envs`). The scenarios with their adversaries are
``rhsim/Follow-v0`` and the others of :mod:`scenarios.gym_env`."""

STATE_NAMES = ("gap", "v", "vl")
"""Names of the observation / model state components, in order: [m], [m/s], [m/s]."""

_ROAD_LENGTH = 100_000.0  # [m] long enough for any episode we run (40 m/s for 40 min)
_EGO_X0 = 50.0  # [m] initial x of the ego's centre


# --------------------------------------------------------------------------------------------
# The exact linear model
# --------------------------------------------------------------------------------------------

Matrix = list[list[Fraction]]


def _matmul(X: Matrix, Y: Matrix) -> Matrix:
    return [
        [sum((X[i][k] * Y[k][j] for k in range(len(Y))), Fraction(0)) for j in range(len(Y[0]))]
        for i in range(len(X))
    ]


def _matadd(X: Matrix, Y: Matrix) -> Matrix:
    return [[x + y for x, y in zip(rx, ry, strict=True)] for rx, ry in zip(X, Y, strict=True)]


def _check_frequencies(policy_frequency: int, simulation_frequency: int) -> int:
    for name, f in (("policy_frequency", policy_frequency),
                    ("simulation_frequency", simulation_frequency)):
        if isinstance(f, bool) or not isinstance(f, int | np.integer) or f <= 0:
            raise ProblemError(f"{name} must be a positive integer [Hz], got {f!r}", key=name)
    if simulation_frequency % policy_frequency != 0:
        raise ProblemError(
            f"simulation_frequency ({simulation_frequency} Hz) must be a multiple of "
            f"policy_frequency ({policy_frequency} Hz): highway-env holds an action for "
            f"simulation_frequency // policy_frequency substeps, which would not last "
            f"1/policy_frequency seconds",
            key="simulation_frequency",
        )
    return simulation_frequency // policy_frequency


def longitudinal_matrices(
    policy_frequency: int, simulation_frequency: int
) -> tuple[Matrix, Matrix, Matrix]:
    r"""Exact one-policy-step matrices ``(A, B, C)`` of the longitudinal motion, as Fractions.

    Derived by composing the highway-env substep (explicit Euler at
    :math:`dt = 1/f_{sim}`, position updated *before* speed) ``N = f_{sim} // f_{pol}`` times,
    with the ego acceleration ``a`` and the lead acceleration ``a_l`` held constant:

    .. math::

        \text{position: } g \leftarrow g + dt\,(v_l - v), \qquad
        \text{speed: } v \leftarrow v + dt\,a,\; v_l \leftarrow v_l + dt\,a_l .

    The result equals the closed form (``T = 1/f_{pol}``, ``c = (N-1)/(2N)``)

    .. math::

        A = \begin{bmatrix}1 & -T & T\\ 0 & 1 & 0\\ 0 & 0 & 1\end{bmatrix},\quad
        B = \begin{bmatrix}-c T^2\\ T\\ 0\end{bmatrix},\quad
        C = \begin{bmatrix}c T^2\\ 0\\ T\end{bmatrix}.

    Returns
    -------
    A : list of list of Fraction, shape (3, 3)
    B : list of list of Fraction, shape (3, 1)  -- ego acceleration [m/s^2]
    C : list of list of Fraction, shape (3, 1)  -- lead acceleration [m/s^2]
    """
    n = _check_frequencies(policy_frequency, simulation_frequency)
    dt = Fraction(1, simulation_frequency)
    one, zero = Fraction(1), Fraction(0)
    # One substep as an affine map x' = P_x x + P_u [a, al]^T, built from its two halves.
    # Position half: gap += dt * (vl - v), speeds unchanged, inputs not read.
    pos_x: Matrix = [[one, -dt, dt], [zero, one, zero], [zero, zero, one]]
    pos_u: Matrix = [[zero, zero], [zero, zero], [zero, zero]]
    # Speed half: v += dt * a, vl += dt * al, gap unchanged.
    spd_x: Matrix = [[one, zero, zero], [zero, one, zero], [zero, zero, one]]
    spd_u: Matrix = [[zero, zero], [dt, zero], [zero, dt]]
    # Substep = speed half after position half.
    sub_x = _matmul(spd_x, pos_x)
    sub_u = _matadd(_matmul(spd_x, pos_u), spd_u)
    # Compose N substeps with the input held: x_{j+1} = S_x x_j + S_u u.
    acc_x: Matrix = [[one if i == j else zero for j in range(3)] for i in range(3)]
    acc_u: Matrix = [[zero, zero] for _ in range(3)]
    for _ in range(n):
        acc_x = _matmul(sub_x, acc_x)
        acc_u = _matadd(_matmul(sub_x, acc_u), sub_u)
    A = acc_x
    B = [[row[0]] for row in acc_u]
    C = [[row[1]] for row in acc_u]
    # Invariant: the derivation agrees with the closed form (tested for several frequencies).
    T = Fraction(1, policy_frequency)
    c = Fraction(n - 1, 2 * n)
    assert A == [[one, -T, T], [zero, one, zero], [zero, zero, one]], A
    assert B == [[-c * T * T], [T], [zero]], B
    assert C == [[c * T * T], [zero], [T]], C
    return A, B, C


def longitudinal_model(policy_frequency: int = 5, simulation_frequency: int = 15):
    """The exact one-policy-step longitudinal model as a ``synth.systems.LinearSystem``.

    States ``(gap [m], v [m/s], vl [m/s])``, input ``a`` (ego acceleration [m/s^2]),
    disturbance ``al`` (lead acceleration [m/s^2]); matrices from
    :func:`longitudinal_matrices`. Exact in the regime described in the module docstring.
    """
    from synth.systems import LinearSystem  # local: keeps `import scenarios.highway` light

    A, B, C = longitudinal_matrices(policy_frequency, simulation_frequency)
    return LinearSystem(A, B, C, states=list(STATE_NAMES), inputs=["a"], disturbances=["al"])


# --------------------------------------------------------------------------------------------
# Vehicles
# --------------------------------------------------------------------------------------------


class _NoReverse:
    """Mixin: clamp braking to ``-v/dt`` in every substep, so the speed never goes below 0."""

    def step(self, dt: float) -> None:
        a = float(self.action["acceleration"])
        if a < -self.speed / dt:
            self.action["acceleration"] = -self.speed / dt
        super().step(dt)
        if self.speed < 0.0:  # float rounding of v + (-v/dt) * dt
            self.speed = 0.0


class LeadVehicle(_NoReverse, Vehicle):
    """The adversarial lead: a kinematic vehicle driven by an acceleration ``command`` [m/s^2].

    ``command`` is held for every substep until changed (set it before ``env.step``); braking is
    clamped to ``-v/dt`` per substep so the speed stays ``>= 0`` (highway-env's own MIN_SPEED is
    -40 m/s, a soft limit that lets a braking car reverse). Steering is always 0.
    """

    def __init__(self, road: Road, position, heading: float = 0.0, speed: float = 0.0):
        super().__init__(road, position, heading, speed)
        self.command = 0.0  # [m/s^2]

    def act(self, action: dict | str | None = None) -> None:
        # Road.act() calls this every substep without an action: re-apply the held command.
        self.action = {"steering": 0.0, "acceleration": float(self.command)}


class EgoVehicle(_NoReverse, Vehicle):
    """The ego: ContinuousAction's kinematic vehicle that, like a braking car, stops rather
    than reverses. The controller never commands a reversing input (its safe action stops
    the car exactly in the model); the clamp only absorbs the float rounding of the
    simulator's substeps, which could otherwise leave the speed at -5e-17 m/s."""


class CutInVehicle(_NoReverse, ControlledVehicle):
    """The cut-in car: highway-env's lane-keeping / lane-change controller for steering; speed
    held at its initial value until it becomes the lead, then ``command`` [m/s^2] (not None)
    overrides the speed controller. Never reverses."""

    def __init__(self, road: Road, position, heading: float = 0.0, speed: float = 0.0):
        super().__init__(road, position, heading, speed, target_speed=speed)
        self.command: float | None = None

    def act(self, action: dict | str | None = None) -> None:
        super().act(action)
        if self.command is not None:
            self.action["acceleration"] = float(self.command)


# --------------------------------------------------------------------------------------------
# Environment
# --------------------------------------------------------------------------------------------


class FollowObservation(ObservationType):
    """Exactly ``(gap, v_ego, v_lead)`` as float64, shape (3,).

    ``gap = x_lead - x_ego - (L_ego + L_lead)/2`` is the bumper-to-bumper distance [m] (both
    lengths are ``Vehicle.LENGTH`` = 5 m); speeds are the vehicles' scalar ``speed`` [m/s]
    (for the ego and the original lead the heading is exactly 0, so that is the x-velocity).
    The lead is ``env.lead``, which switches to the cut-in car once it has cut in.
    """

    def space(self) -> spaces.Space:
        return spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64)

    def observe(self) -> np.ndarray:
        env: FollowEnv = self.env
        ego, lead = env.vehicle, env.lead
        gap = lead.position[0] - ego.position[0] - (ego.LENGTH + lead.LENGTH) / 2
        return np.array([gap, ego.speed, lead.speed], dtype=np.float64)


class FollowEnv(HighwayEnv):
    """highway-env world with an ego, one adversarial lead and an optional cut-in car.

    Extra config keys (all units SI): ``ego_speed0`` [m/s], ``lead_speed0`` [m/s], ``gap0``
    [m], ``cut_in`` (None or dict with ``time`` [s], ``offset`` [m], ``speed0`` [m/s]).
    The action is ``ContinuousAction`` (longitudinal only); set
    ``config["action"]["acceleration_range"]`` for the ego's bounds.
    """

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update(
            {
                "observation": {"type": "FollowObservation"},  # built in define_spaces
                "action": {
                    "type": "ContinuousAction",
                    "longitudinal": True,
                    "lateral": False,
                    "acceleration_range": (-6.0, 3.0),
                },
                "lanes_count": 1,
                "vehicles_count": 0,
                "simulation_frequency": 15,
                "policy_frequency": 5,
                "duration": math.inf,  # [s] the World decides when an episode ends
                "ego_speed0": 25.0,
                "lead_speed0": 25.0,
                "gap0": 30.0,
                "cut_in": None,
            }
        )
        return config

    # spaces: bypass highway-env's observation factory (which knows only its own types)
    def define_spaces(self) -> None:
        self.observation_type = FollowObservation(self)
        self.action_type = action_factory(self, self.config["action"])
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    def _create_road(self) -> None:
        self.road = Road(
            network=RoadNetwork.straight_road_network(
                self.config["lanes_count"], length=_ROAD_LENGTH, speed_limit=30
            ),
            np_random=self.np_random,
            record_history=self.config["show_trajectories"],
        )

    def _create_vehicles(self) -> None:
        cfg = self.config
        lane = self.road.network.get_lane(("0", "1", 0))
        ego = EgoVehicle(
            self.road, lane.position(_EGO_X0, 0.0), 0.0, float(cfg["ego_speed0"])
        )
        x_lead = _EGO_X0 + ego.LENGTH + float(cfg["gap0"])
        lead = LeadVehicle(self.road, lane.position(x_lead, 0.0), 0.0, float(cfg["lead_speed0"]))
        self.controlled_vehicles = [ego]
        self.road.vehicles = [ego, lead]
        self._original_lead = lead
        self.lead: Vehicle = lead
        self.lead_switched = False
        self.cut_in_vehicle: CutInVehicle | None = None
        self._cut_in_started = False
        ci = cfg["cut_in"]
        if ci is not None:
            side = self.road.network.get_lane(("0", "1", 1))
            speed = float(cfg["ego_speed0"] if ci.get("speed0") is None else ci["speed0"])
            car = CutInVehicle(self.road, side.position(_EGO_X0 + float(ci["offset"]), 0.0),
                               0.0, speed)
            self.road.vehicles.append(car)
            self.cut_in_vehicle = car

    def set_lead_acceleration(self, w: float) -> None:
        """Command the current lead's acceleration [m/s^2] for the next policy step(s)."""
        self.lead.command = float(w)

    def _simulate(self, action=None) -> None:
        car = self.cut_in_vehicle
        if car is not None and not self._cut_in_started:
            t_k = self.steps / self.config["simulation_frequency"]  # start of this policy step
            if t_k >= float(self.config["cut_in"]["time"]) - 1e-9:
                car.target_lane_index = self.vehicle.lane_index
                self._cut_in_started = True
        super()._simulate(action)
        if (car is not None and not self.lead_switched and self._cut_in_started
                and car.lane_index == self.vehicle.lane_index
                and car.position[0] > self.vehicle.position[0]
                and car.position[0] < self._original_lead.position[0]):
            car.command = 0.0  # until the adversary's next command: hold speed
            # The released lead drives away and no longer collides: the adversary may now
            # accelerate the new lead into the space it left, and a crash between the two
            # (highway-env then brakes the crashed car at -v per second) is not the ego's doing.
            old = self._original_lead
            old.collidable = False
            old.command = 3.0
            self.lead = car
            self.lead_switched = True

    def render(self):
        """highway-env's render, with role colours: ego green, lead blue, cut-in car purple
        (before it is the lead), any crashed vehicle red."""
        if self.road is not None:
            for v in self.road.vehicles:
                if v.crashed:
                    v.color = VehicleGraphics.RED
                elif v is self.vehicle:
                    v.color = VehicleGraphics.EGO_COLOR
                elif v is self.lead:
                    v.color = VehicleGraphics.BLUE
                else:
                    v.color = VehicleGraphics.PURPLE
        return super().render()

    # highway-env's reward/info machinery is not used by rhsim: keep the step cheap.
    def _reward(self, action) -> float:
        return 0.0

    def _info(self, obs, action=None) -> dict:
        return {}

    def _is_terminated(self) -> bool:
        return bool(self.vehicle.crashed)

    def _is_truncated(self) -> bool:
        return False


# --------------------------------------------------------------------------------------------
# World
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class CutIn:
    """A car in the adjacent lane that changes into the ego's lane and becomes the lead."""

    time: float  # [s] earliest start of its lane change (drawn from the seed by the caller)
    offset: float  # [m] initial x_cut - x_ego, centre to centre (put it inside the gap)
    speed0: float | None = None  # [m/s] its constant speed before it is the lead; None = ego's


def _check_bounds(name: str, b: tuple[float, float], contains_zero: bool) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in b)
    except (TypeError, ValueError) as e:
        raise BoundsError(f"{name} must be a pair (lo, hi) [m/s^2], got {b!r}") from e
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise BoundsError(f"{name} must be finite with lo < hi [m/s^2], got {b!r}")
    if contains_zero and not lo <= 0.0 <= hi:
        raise BoundsError(
            f"{name} must contain 0 (so a stopped lead can stay stopped), got {b!r}"
        )
    return lo, hi


@dataclass(frozen=True, slots=True)
class WorldConfig:
    """Configuration of a :class:`World`. All fields in SI units."""

    policy_frequency: int = 5  # [Hz] control rate; T = 1/policy_frequency
    simulation_frequency: int = 15  # [Hz] Euler rate; must be a multiple of policy_frequency
    ego_speed0: float = 25.0  # [m/s]
    lead_speed0: float = 25.0  # [m/s]
    gap0: float = 30.0  # [m] bumper to bumper
    ego_accel: tuple[float, float] = (-6.0, 3.0)  # [m/s^2] ContinuousAction acceleration_range
    lead_accel: tuple[float, float] = (-6.0, 3.0)  # [m/s^2] adversary bounds (contain 0)
    lanes_count: int = 1  # [-] >= 2 with a cut-in
    cut_in: CutIn | None = None
    accel_tolerance: float = field(default=1e-9)  # [m/s^2] inputs this far outside are clipped

    def __post_init__(self) -> None:
        _check_frequencies(self.policy_frequency, self.simulation_frequency)
        object.__setattr__(self, "ego_accel", _check_bounds("ego_accel", self.ego_accel, False))
        object.__setattr__(self, "lead_accel", _check_bounds("lead_accel", self.lead_accel, True))
        for name in ("ego_speed0", "lead_speed0"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= Vehicle.MAX_SPEED):
                raise ProblemError(f"{name} must be in [0, {Vehicle.MAX_SPEED}] m/s, got {v!r}",
                                   key=name)
        if not (math.isfinite(self.gap0) and self.gap0 > 0):
            raise ProblemError(f"gap0 must be a positive distance [m], got {self.gap0!r}",
                               key="gap0")
        if not isinstance(self.lanes_count, int) or self.lanes_count < 1:
            raise ProblemError(f"lanes_count must be an int >= 1, got {self.lanes_count!r}",
                               key="lanes_count")
        if self.cut_in is not None and self.lanes_count < 2:
            raise ProblemError("a cut-in needs lanes_count >= 2 (it starts in lane 1)",
                               key="lanes_count")

    @property
    def period(self) -> float:
        """T = 1/policy_frequency [s]."""
        return 1.0 / self.policy_frequency

    @property
    def substeps(self) -> int:
        """N = simulation_frequency // policy_frequency [-]."""
        return self.simulation_frequency // self.policy_frequency

    def env_config(self) -> dict:
        """The highway-env config dict of :class:`FollowEnv` for this world."""
        ci = self.cut_in
        return {
            "policy_frequency": self.policy_frequency,
            "simulation_frequency": self.simulation_frequency,
            "ego_speed0": self.ego_speed0,
            "lead_speed0": self.lead_speed0,
            "gap0": self.gap0,
            "lanes_count": self.lanes_count,
            "action": {
                "type": "ContinuousAction",
                "longitudinal": True,
                "lateral": False,
                "acceleration_range": self.ego_accel,
            },
            "cut_in": None if ci is None else
            {"time": ci.time, "offset": ci.offset, "speed0": ci.speed0},
        }


#: highway-env's render settings for :class:`World` frames (both sides multiples of 16, as
#: video encoders want).
RENDER_CONFIG = {"screen_width": 1280, "screen_height": 320, "scaling": 10.0}


class World:
    """An episode's world: ``World(config, seed)``, then ``reset()`` and ``step(u, w)``.

    Observations are float64 arrays ``(gap [m], v_ego [m/s], v_lead [m/s])``. The world is
    deterministic: same config and seed give bit-identical trajectories (nothing in it is
    random; ``seed`` is forwarded to ``env.reset`` for completeness).

    Parameters
    ----------
    config : WorldConfig
    seed : int
    render : bool
        Create the env with ``render_mode="rgb_array"`` so :meth:`frame` works. Needs
        ``SDL_VIDEODRIVER`` unset (then set to ``offscreen``) or a driver pygame has
        (:func:`scenarios.render.check_render_driver`; ``dummy`` gives black frames).
    """

    def __init__(self, config: WorldConfig, seed: int, *, render: bool = False):
        if render:  # an unset driver becomes offscreen; dummy or a bad one: ProblemError
            from .render import check_render_driver

            check_render_driver()
        self.config = config
        self.seed = int(seed)
        self.render = render
        env_config = config.env_config()
        if render:  # a useful size: 1280x320 px at 10 px/m (128 m of road in view)
            env_config.update(RENDER_CONFIG)
        self.env = FollowEnv(config=env_config, render_mode="rgb_array" if render else None)
        self.k = 0
        self._obs = self.reset()

    def reset(self) -> np.ndarray:
        """Back to the initial state; returns the observation ``(gap, v, vl)``."""
        obs, _ = self.env.reset(seed=self.seed)
        self.k = 0
        self.applied: tuple[float, float] | None = None
        self._obs = obs
        return obs.copy()

    @property
    def obs(self) -> np.ndarray:
        """The current observation ``(gap, v, vl)`` (a copy)."""
        return self._obs.copy()

    @property
    def time(self) -> float:
        """k T [s]."""
        return self.k / self.config.policy_frequency

    @property
    def lead_switched(self) -> bool:
        """True once the cut-in car has become the lead."""
        return self.env.lead_switched

    @property
    def info(self) -> dict:
        """``{"lead_id": 0 (original lead) or 1 (cut-in car), "crashed": bool}``."""
        return {"lead_id": 1 if self.env.lead_switched else 0,
                "crashed": bool(self.env.vehicle.crashed)}

    def _clip(self, name: str, x: float, bounds: tuple[float, float]) -> float:
        lo, hi = bounds
        tol = self.config.accel_tolerance
        x = float(x)
        if not (lo - tol <= x <= hi + tol):
            raise BoundsError(f"{name} = {x!r} m/s^2 is outside its bounds [{lo}, {hi}]")
        return min(max(x, lo), hi)

    def step(self, u_ego: float, w_lead: float) -> np.ndarray:
        """Apply ego acceleration ``u_ego`` and lead acceleration ``w_lead`` [m/s^2] for one
        policy step ``T``; return the new observation.

        Values within ``config.accel_tolerance`` outside their bounds are clipped, values
        further out raise :class:`~synth.errors.BoundsError`. :attr:`applied` holds the
        accelerations actually commanded (after the mapping onto ContinuousAction's [-1, 1]).
        """
        lo, hi = self.config.ego_accel
        u = self._clip("u_ego", u_ego, (lo, hi))
        w = self._clip("w_lead", w_lead, self.config.lead_accel)
        self.env.set_lead_acceleration(w)
        action = np.array([2.0 * (u - lo) / (hi - lo) - 1.0], dtype=np.float64)
        obs, *_ = self.env.step(action)
        self.applied = (float(self.env.vehicle.action["acceleration"]), w)
        self.k += 1
        self._obs = obs
        return obs.copy()

    @property
    def collided(self) -> bool:
        """The ego has crashed (highway-env collision) or the gap is <= 0."""
        return bool(self.env.vehicle.crashed) or bool(self._obs[0] <= 0.0)

    def frame(self) -> np.ndarray:
        """An RGB frame, shape (H, W, 3) uint8 (needs ``render=True``)."""
        if not self.render:
            raise RuntimeError("World was created with render=False; pass render=True")
        img = self.env.render()
        # render() arms highway-env's automatic rendering of the next step's intermediate
        # substeps, which we never look at: disarm it to keep steps cheap.
        self.env.enable_auto_render = False
        return img

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
