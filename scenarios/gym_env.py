"""The bundled scenarios as gymnasium environments (registered by ``import scenarios``).

>>> import gymnasium as gym
>>> import scenarios  # registers rhsim/Follow-v0, ..., rhsim/FollowWorld-v0
>>> env = gym.make("rhsim/Follow-v0", steps=50)          # or config={"steps": 50}
>>> obs, info = env.reset(seed=0)
>>> done = False
>>> while not done:
...     obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
...     done = terminated or truncated
>>> info["phi_held"], info["robustness"]      # doctest: +SKIP

The environment is one episode of the scenario (:func:`scenarios.episode.run_episode` without
the controller; the same world, adversary and robustness builders): the **action** is the
ego's acceleration [m/s^2], a ``Box(a_min, a_max, (1,), float32)`` (values outside are
clipped), or with ``normalize_action=True`` a ``Box(-1, 1, (1,), float32)`` mapped onto
``[a_min, a_max]`` by the affine map ``a_min + (action + 1) (a_max - a_min) / 2`` (as
highway-env's ``ContinuousAction`` maps it; values outside ``[-1, 1]`` are clipped). The lead
is driven by the scenario's adversary *inside* the environment.

Settings: the scenario's, highway-env's and gymnasium's habits
-------------------------------------------------------------
Every scenario setting (``rhsim list settings``: ``gap0``, ``steps``, ``adversary``, ...; a
part's dotted name ``world.gap0`` too) and the environment option ``normalize_action`` can be
given

- as keywords, ``gym.make("rhsim/Follow-v0", gap0=15)``, or as highway-env's config dict,
  ``gym.make("rhsim/Follow-v0", config={"gap0": 15})`` (a key in both is refused);
- with highway-env's ``env.unwrapped.configure({...})``: checked at once, in effect from the
  next ``reset()`` on (as in highway-env); ``env.unwrapped.config`` is the dict of every
  setting (edits to it are checked at the next ``reset()`` too);
- with gymnasium's ``env.reset(options={"gap0": 15})``: for that episode only (the next
  ``reset()`` without options is back to the config); ``options={"config": {...}}`` is
  highway-env's form, kept as ``configure`` keeps it.

Values are typed as in a scenario file (an int is a float where a float is wanted; numpy
numbers are numbers; a string is not a number): each is checked as every scenario setting is
(:mod:`scenarios.validate`), and an unknown key or a bad value is a
:class:`~synth.errors.ProblemError` (a :class:`~synth.errors.ProblemTypeError` for a wrong
type) naming the key, never ignored (``gym.make`` re-raises any ``TypeError`` of a
constructor as the same type with "was raised from the environment creator ..." appended, and
without ``key``). The spaces are those of the episode's scenario (set at
``reset``, as highway-env's ``define_spaces``): an option that changes ``a_min``, ``a_max``,
``gap0`` or ``steps`` changes them for that episode (a vector env wants them equal in every
sub-env: set those at ``make``).

The adversary and the speed
---------------------------
The worst-case adversary (``follow`` and ``platoon``'s) is given no plan (the environment has
none); it then assumes the ego repeats the last planned input it saw, as on the loop's
fallback steps -- inside the environment it never sees one, so it attacks an ego that holds
``a = 0`` over its horizon (the applied actions are not fed back to it). Each of its steps is
the optimization oracle of Raman et al. (Sec. 3, :func:`synth.oracles.worst_disturbance`), a
bisection of some 18 Z3 queries over the horizon: about **20 steps
per CPU second**, against about **1000-1350** for ``hard-brake``, ``stop-and-go`` and
``random`` (650-750 for ``cut-in``'s two cars; 2300-2600 with ``plant="model"``, the exact
linear model instead of highway-env; BENCHMARKS.md, "gymnasium environment steps per second",
``python -m scripts.bench.gym_steps``). To train an RL policy, pick a fast adversary
(``gym.make("rhsim/Follow-v0", adversary="random")``) and keep ``worst-case`` to evaluate it;
``gym.make_vec(ID, num_envs=N, vectorization_mode="async")`` runs environments in processes
(one each: it can help the slow adversary when cores are idle; for the fast ones the pipes
cost more than a step).

Observation, end, info, reward
------------------------------
The **observation** is ``(gap [m], v [m/s], vl [m/s])`` (float64), clipped to a bounded box:
speeds within ``[-V, V]`` with ``V = 40 + a_max T + 1`` (highway-env's soft speed limit
40 m/s plus one step of acceleration) and the gap within
``[-2 V T - 10, gap0 + 2 V T steps + 10]``, what the two cars can reach in ``steps`` steps.

An episode is **truncated** after the scenario's ``steps`` policy steps and **terminated** on
a collision; ``step()`` after either raises ``RuntimeError`` until ``reset()``. An action of
another shape than ``(1,)`` (or a scalar), a non-number or a non-finite number is a
``ValueError`` (``TypeError`` for a non-number), never truncated.

``info`` holds ``gap`` [m], ``robustness`` (the run's robustness so far: the minimum of
``rho(phi, t)`` over the executed steps, ``phi`` the scenario's
``assume -> guarantee``), ``step_robustness`` (``rho(phi)`` at the new state), ``phi_held``
(``robustness >= 0`` and no collision), ``collided``, ``lead_switched`` (the cut-in car is
now the lead), ``ego_accel`` [m/s^2] (the acceleration applied to the ego: the action after
clipping and, with ``normalize_action``, the map), ``lead_accel`` [m/s^2] (the adversary's
command; both 0 at ``reset``) and ``k`` (steps done).

**Reward** (documented, simple, bounded in ``[-11, 1]``): while ``phi`` holds at the new
state, the progress ``min(max(v, 0), v_target) / v_target`` in ``[0, 1]``; ``-1`` on a step
whose new state violates ``phi``; a further ``-10`` on a collision (which terminates).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["ENV_IDS", "ENV_OPTIONS", "WORLD_ENV_ID", "ScenarioEnv", "WorldEnv", "denormalize",
           "register_envs"]

#: Bundled scenario -> gymnasium id.
ENV_IDS = {"follow": "rhsim/Follow-v0", "stop-and-go": "rhsim/StopAndGo-v0",
           "cut-in": "rhsim/CutIn-v0", "platoon": "rhsim/Platoon-v0"}

#: The raw world :class:`scenarios.highway.FollowEnv` (a highway-env env: a passive lead that
#: ``set_lead_acceleration`` drives; highway-env's ``config`` keys). Registered with the others
#: by ``import scenarios``, by entry point, so highway-env is imported only at ``gym.make``.
WORLD_ENV_ID = "rhsim/FollowWorld-v0"

#: The environment's own options (not scenario settings), with their defaults: keys of
#: ``config`` like the settings.
ENV_OPTIONS: dict[str, bool] = {"normalize_action": False}

#: highway-env's config keys a user may bring, and what they are called here.
_HIGHWAY_KEYS = {
    "duration": " (highway-env's episode length [s]: here steps, in policy steps of "
                "1/policy_frequency s)",
    "action": " (the action is the ego's acceleration: normalize_action=True maps [-1, 1] "
              "onto [a_min, a_max], as highway-env's ContinuousAction)",
    "observation": " (the observation is (gap, v, vl), fixed)",
    "vehicles_count": " (one lead, and a cut-in car with cut_in_time >= 0)",
}

COLLISION_PENALTY = 10.0
VIOLATION_REWARD = -1.0


def register_envs() -> None:
    """Register one id per bundled scenario and the raw world's (idempotent; ``import
    scenarios`` calls it). Entry points are strings: nothing is imported until
    ``gym.make``."""
    for name, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="scenarios.gym_env:ScenarioEnv",
                         kwargs={"scenario": name})
    if WORLD_ENV_ID not in gym.registry:
        gym.register(id=WORLD_ENV_ID, entry_point="scenarios.highway:FollowEnv")
    if "rhsim/LaneChange-v0" not in gym.registry:  # scenarios.lanechange_gym: (a, steering)
        gym.register(id="rhsim/LaneChange-v0",
                     entry_point="scenarios.lanechange_gym:LaneChangeGymEnv")


def _action(action) -> float:
    """The ego's acceleration from an action of the space ``Box(a_min, a_max, (1,))``: one
    finite real number, of shape ``(1,)`` (or a scalar). Anything else is a ``ValueError``
    (a ``TypeError`` for a non-number) naming what was given; it is never truncated."""
    from synth.errors import InputError, InputTypeError

    try:
        arr = np.asarray(action)
    except Exception as exc:  # noqa: BLE001 -- a ragged list, an object numpy refuses
        raise InputError(f"action must be an array of shape (1,), got {action!r}: {exc}"
                         ) from None
    if arr.shape not in ((), (1,)):
        raise InputError(f"action must have shape (1,) (the ego's acceleration [m/s^2]), got "
                         f"shape {arr.shape}")
    if arr.dtype.kind not in "iuf":
        raise InputTypeError(f"action must be a real number [m/s^2], got {arr.dtype} "
                             f"{action!r}")
    u = float(arr.reshape(-1)[0])
    if not np.isfinite(u):
        raise InputError(f"action must be finite, got {u!r}")
    return u


def denormalize(action: float, a_min: float, a_max: float) -> float:
    """The acceleration [m/s^2] of a normalised action: ``action`` clipped to ``[-1, 1]``,
    then mapped affinely onto ``[a_min, a_max]`` (-1 -> a_min, 1 -> a_max; highway-env's
    ``ContinuousAction``)."""
    x = min(max(float(action), -1.0), 1.0)
    return min(max(a_min + (x + 1.0) * (a_max - a_min) / 2.0, a_min), a_max)


def _typed(value, like):
    """``value`` as a setting whose default is ``like`` takes it, as a scenario file types
    it: an int (or a numpy integer) widens to a float, a numpy number or string is the Python
    one. Anything else is returned as it is, for :func:`scenarios.validate.check_settings`
    to refuse by name (a bool is never a number, a string never a number)."""
    if isinstance(value, bool | np.bool_):
        return bool(value) if isinstance(like, bool) else value
    if isinstance(like, bool):
        return value
    if isinstance(like, float) and isinstance(value, int | np.integer | np.floating):
        return float(value)
    if isinstance(like, int) and isinstance(value, np.integer):
        return int(value)
    if isinstance(like, str) and isinstance(value, np.str_):
        return str(value)
    return value


def _changes(given, where: str) -> dict:
    """The settings of a dict given ``where`` (``config=``, ``configure()``, ``options``),
    keyed by their flat names (``world.gap0`` is ``gap0``). A key that is neither a scenario
    setting nor an env option, a non-dict or a key given twice is a ProblemError."""
    from synth.errors import ProblemError, ProblemTypeError

    from .library import _flat_key
    from .settings import FLAT

    if given is None:
        return {}
    if not isinstance(given, Mapping):
        raise ProblemTypeError(f"{where} must be a dict of settings (key -> value), got "
                               f"{type(given).__name__} {given!r}", key=where)
    out: dict = {}
    known = ("name", *FLAT, *ENV_OPTIONS)
    for key, value in given.items():
        flat = _flat_key(key) if isinstance(key, str) else key
        if flat not in known:
            hint = _HIGHWAY_KEYS.get(key, "") if isinstance(key, str) else ""
            raise ProblemError(f"unknown setting {key!r} in {where}{hint}; known: the "
                               f"scenario settings {', '.join(('name', *FLAT))} (rhsim list "
                               f"settings) and the env option(s) {', '.join(ENV_OPTIONS)}",
                               key=str(key))
        if flat in out:
            raise ProblemError(f"{flat} is set twice in {where}", key=flat)
        out[flat] = value
    return out


def _build(config: Mapping):
    """The scenario and the env options of a full config dict, every value checked
    (:meth:`scenarios.library.Scenario.from_dict`, which runs :mod:`scenarios.validate`)."""
    from synth.errors import ProblemTypeError

    from .library import Scenario, _defaults

    flat = _changes(config, "config")
    defaults = {**_defaults(), **ENV_OPTIONS}
    typed = {k: _typed(v, defaults[k]) for k, v in flat.items()}
    opts = {**ENV_OPTIONS, **{k: typed.pop(k) for k in ENV_OPTIONS if k in typed}}
    for key, value in opts.items():
        if not isinstance(value, bool):
            raise ProblemTypeError(f"{key} must be true or false, got "
                                   f"{type(value).__name__} {value!r}", key=key)
    return Scenario.from_dict(typed), opts


class WorldEnv(gym.Env):
    """What every rhsim environment does with its highway-env world ``self._world`` (``None``
    until the first reset): the frame as ``render()``'s ``rgb_array``, closed on
    ``close()``."""

    render_mode: str | None = None
    _world = None

    def render(self):
        if self.render_mode != "rgb_array" or self._world is None:
            return None
        return self._world.frame()

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None


class ScenarioEnv(WorldEnv):
    """One scenario as a gymnasium environment (module docstring).

    Parameters
    ----------
    scenario : str or Scenario
        A bundled name, a scenario file (``FILE.toml``) or a
        :class:`scenarios.library.Scenario`.
    render_mode : None or "rgb_array"
    config : dict, optional
        highway-env's config dict: scenario settings and env options (``normalize_action``).
    **settings
        The same as keywords (``steps=50``, ``gap0=20``, ``adversary="random"``,
        ``normalize_action=True``, ...), typed values as in a scenario file.

    Attributes
    ----------
    config : dict
        Every setting and env option (flat names); :meth:`configure` changes it, in effect
        from the next ``reset()``.
    scenario : Scenario
        The scenario of the current episode (before the first ``reset()``: the config's).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, scenario="follow", render_mode: str | None = None,
                 config: Mapping | None = None, **settings):
        from synth.errors import ProblemError

        from .library import Scenario, resolve_scenario

        base = scenario if isinstance(scenario, Scenario) else resolve_scenario(scenario)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        given = _changes(config, "config")
        keywords = _changes(settings, "the keywords")
        twice = sorted(set(given) & set(keywords))
        if twice:
            raise ProblemError(f"{twice[0]} is set twice: in config= and as a keyword",
                               key=twice[0])
        cfg = {**base.to_dict(), **ENV_OPTIONS, **given, **keywords}
        self._configured = _build(cfg)
        self._check_render(self._configured[0])
        self.config: dict = cfg
        self._built_from = dict(cfg)
        self._use(*self._configured)
        self._world = None
        self._done = ""  # why the episode is over (step() then refuses), "" while running

    # ------------------------------------------------------------------ highway-env API

    def configure(self, config: Mapping) -> None:
        """highway-env's ``configure``: update :attr:`config` with ``config`` (scenario
        settings, env options). Checked now (a bad key or value raises and changes nothing);
        in effect from the next ``reset()``."""
        changes = _changes(config, "configure()")
        _build({**self.config, **changes})
        self.config.update(changes)

    # ------------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | None = None, options: Mapping | None = None):
        """Start an episode. ``options``: scenario settings for this episode only, and/or
        ``"config"`` (a dict, as :meth:`configure` takes it, kept). Everything is checked
        before anything changes."""
        from synth.errors import ProblemTypeError

        if options is not None and not isinstance(options, Mapping):
            raise ProblemTypeError(f"options must be a dict of scenario settings, got "
                                   f"{type(options).__name__} {options!r}", key="options")
        episode = dict(options or {})
        kept = _changes(episode.pop("config", None), "options['config']")
        config = {**self.config, **kept}
        configured = self._configured if config == self._built_from else _build(config)
        once = _changes(episode, "options")
        sc, opts = _build({**config, **once}) if once else configured
        self._check_render(sc)
        # all checked: commit
        self.config.update(kept)
        self._configured, self._built_from = configured, dict(self.config)
        if sc is not self.scenario or opts != self._opts:
            self._use(sc, opts)

        super().reset(seed=seed)
        from .episode import episode_adversary

        ep_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        if self._world is not None:
            self._world.close()
            self._world = None
        self._world = sc.make_world(ep_seed, render=self.render_mode == "rgb_array")
        self._adv = episode_adversary(sc, sc.adversary, ep_seed)
        x = self._world.reset()
        self._states, self._us, self._ws = [x], [], []
        self._final_min = math.inf
        self._k = 0
        self._x = x
        self._done = ""
        return self._obs(x), self._info(x, math.inf, math.inf, 0.0, 0.0)

    def step(self, action):
        if self._world is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError(f"the episode is over ({self._done}): call reset() before "
                               "step()")
        sc = self.scenario
        a = _action(action)
        if self._opts["normalize_action"]:
            u = denormalize(a, sc.a_min, sc.a_max)
        else:
            u = float(np.clip(a, sc.a_min, sc.a_max))
        w = float(self._adv(self._k, self._x, None))
        x = self._world.step(u, w)
        u_applied = float(self._world.applied[0]) if self._world.applied else u
        self._us.append(u_applied)
        self._ws.append(self._world.applied[1] if self._world.applied else w)
        self._states.append(x)
        self._k += 1
        self._x = x
        rho_so_far, rho_step = self._robustness()
        collided = bool(self._world.collided)
        if rho_step >= 0:
            reward = min(max(float(x[1]), 0.0), sc.v_target) / sc.v_target if sc.v_target > 0 \
                else 1.0
        else:
            reward = VIOLATION_REWARD
        if collided:
            reward -= COLLISION_PENALTY
        truncated = self._k >= sc.steps and not collided
        if collided or truncated:
            self._done = (f"terminated by a collision at step {self._k}" if collided else
                          f"truncated after {self._k} steps")
        return (self._obs(x), float(reward), collided, truncated,
                self._info(x, rho_so_far, rho_step, u_applied, w))

    # ------------------------------------------------------------------ helpers

    def _check_render(self, sc) -> None:
        from synth.errors import ProblemError

        if self.render_mode and sc.plant == "model":
            raise ProblemError("plant 'model' cannot render frames: use plant 'highway' with "
                               f"render_mode={self.render_mode!r}", key="plant")

    def _use(self, sc, opts: dict) -> None:
        """Run ``sc`` with ``opts``: its spec, its spaces (highway-env's define_spaces)."""
        self.scenario, self._opts = sc, dict(opts)
        self.metadata = {**type(self).metadata, "render_fps": sc.policy_frequency}
        self.phi = sc.spec().phi
        from synth.stl import horizon

        self._phi_horizon = horizon(self.phi)
        T = sc.period
        V = 40.0 + sc.a_max * T + 1.0
        g_hi = sc.gap0 + 2 * V * T * sc.steps + 10.0
        self._low = np.array([-2 * V * T - 10.0, -V, -V])
        self._high = np.array([g_hi, V, V])
        self.observation_space = spaces.Box(self._low, self._high, shape=(3,), dtype=np.float64)
        if opts["normalize_action"]:
            self.action_space = spaces.Box(np.float32(-1.0), np.float32(1.0), shape=(1,),
                                           dtype=np.float32)
        else:
            self.action_space = spaces.Box(np.float32(sc.a_min), np.float32(sc.a_max),
                                           shape=(1,), dtype=np.float32)

    def _obs(self, x) -> np.ndarray:
        return np.clip(np.asarray(x, dtype=np.float64), self._low, self._high)

    def _robustness(self) -> tuple[float, float]:
        """(the minimum of ``rho(phi, t)`` over the instances decided so far, the newest
        one), as :func:`scenarios.episode.robustness_per_step` gives them over the whole run
        -- computed on its last ``h + 2`` states only (``h = horizon(phi)``), so a step costs
        the same at any length. With ``n`` states, instance ``t`` reads states ``t .. t + h``
        and, at the last state, the last input padded; so the instances ``t <= n - 2 - h``
        are final (the newest of them is first in the slice: its running minimum is kept)
        and ``t = n - 1 - h`` is the provisional newest one."""
        from .episode import robustness_per_step

        n, h = len(self._states), self._phi_horizon
        if n <= h:  # a temporal phi: no instance's window fits in the run yet
            return math.inf, math.inf
        lo = max(0, n - 2 - h)
        rho = robustness_per_step(self.phi, np.array(self._states[lo:]),
                                  np.array(self._us[lo:]), np.array(self._ws[lo:]))
        if n - 2 - h >= 0:  # instance n - 2 - h has become final
            self._final_min = min(self._final_min, float(rho[0]))
        newest = float(rho[-1])
        return min(self._final_min, newest), newest

    def _info(self, x, rho_so_far: float, rho_step: float, u: float, w: float) -> dict:
        collided = bool(self._world.collided)
        return {"gap": float(x[0]), "robustness": rho_so_far, "step_robustness": rho_step,
                "phi_held": bool(rho_so_far >= 0 and not collided), "collided": collided,
                "lead_switched": bool(self._world.lead_switched), "ego_accel": float(u),
                "lead_accel": float(w), "k": self._k}
