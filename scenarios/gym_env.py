"""The bundled scenarios as gymnasium environments (registered by ``import scenarios``).

>>> import gymnasium as gym
>>> import scenarios  # registers rhsim/Follow-v0, StopAndGo-v0, CutIn-v0, Platoon-v0
>>> env = gym.make("rhsim/Follow-v0")          # any Scenario setting as a keyword: steps=50
>>> obs, info = env.reset(seed=0)
>>> done = False
>>> while not done:
...     obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
...     done = terminated or truncated
>>> info["phi_held"], info["robustness"]      # doctest: +SKIP

The environment is one episode of the scenario (:func:`scenarios.episode.run_episode` without
the controller; the same world, adversary and robustness builders): the **action** is the
ego's acceleration [m/s^2], a ``Box(a_min, a_max, (1,), float32)`` (values outside are
clipped); the lead is driven by the scenario's adversary
*inside* the environment. The worst-case adversary is given no plan (the environment has
none); it then assumes the ego repeats the last planned input it saw, as on the loop's
fallback steps -- inside the environment it never sees one, so it attacks an ego that holds
``a = 0`` over its horizon (the applied actions are not fed back to it).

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
now the lead), ``lead_accel`` [m/s^2] (the adversary's command) and ``k`` (steps done).

**Reward** (documented, simple, bounded in ``[-11, 1]``): while ``phi`` holds at the new
state, the progress ``min(max(v, 0), v_target) / v_target`` in ``[0, 1]``; ``-1`` on a step
whose new state violates ``phi``; a further ``-10`` on a collision (which terminates).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["ENV_IDS", "ScenarioEnv", "register_envs"]

#: Bundled scenario -> gymnasium id.
ENV_IDS = {"follow": "rhsim/Follow-v0", "stop-and-go": "rhsim/StopAndGo-v0",
           "cut-in": "rhsim/CutIn-v0", "platoon": "rhsim/Platoon-v0"}

COLLISION_PENALTY = 10.0
VIOLATION_REWARD = -1.0


def register_envs() -> None:
    """Register one id per bundled scenario (idempotent; ``import scenarios`` calls it)."""
    for name, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="scenarios.gym_env:ScenarioEnv",
                         kwargs={"scenario": name})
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


class ScenarioEnv(gym.Env):
    """One scenario as a gymnasium environment (module docstring).

    Parameters
    ----------
    scenario : str or Scenario
        A bundled name, a scenario file (``FILE.toml``) or a
        :class:`scenarios.library.Scenario`.
    render_mode : None or "rgb_array"
    adversary : str, optional
        Another adversary than the scenario's (a bundled name or ``module:attr``).
    **settings
        Scenario settings (``steps=50``, ``gap0=20``, ...), as ``--set`` takes them.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, scenario="follow", render_mode: str | None = None,
                 adversary: str | None = None, **settings):
        from .library import Scenario, resolve_scenario

        sc = scenario if isinstance(scenario, Scenario) else resolve_scenario(scenario)
        if settings:
            sc = sc.with_settings({k: str(v) for k, v in settings.items()})
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.scenario, self.render_mode = sc, render_mode
        self.adversary_name = adversary or sc.adversary
        self.metadata = {**self.metadata, "render_fps": sc.policy_frequency}
        self.phi = sc.spec().phi
        T = sc.period
        V = 40.0 + sc.a_max * T + 1.0
        g_hi = sc.gap0 + 2 * V * T * sc.steps + 10.0
        self._low = np.array([-2 * V * T - 10.0, -V, -V])
        self._high = np.array([g_hi, V, V])
        self.observation_space = spaces.Box(self._low, self._high, shape=(3,), dtype=np.float64)
        self.action_space = spaces.Box(np.float32(sc.a_min), np.float32(sc.a_max), shape=(1,),
                                       dtype=np.float32)
        self._world = None
        self._done = ""  # why the episode is over (step() then refuses), "" while running

    # ------------------------------------------------------------------ gymnasium API

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        from .episode import episode_adversary

        ep_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        sc = self.scenario
        if self._world is not None:
            self._world.close()
        self._world = sc.make_world(ep_seed, render=self.render_mode == "rgb_array")
        self._adv = episode_adversary(sc, self.adversary_name, ep_seed)
        x = self._world.reset()
        self._states, self._us, self._ws = [x], [], []
        self._k = 0
        self._x = x
        self._done = ""
        return self._obs(x), self._info(x, math.inf, math.inf, 0.0)

    def step(self, action):
        if self._world is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError(f"the episode is over ({self._done}): call reset() before "
                               "step()")
        sc = self.scenario
        u = float(np.clip(_action(action), sc.a_min, sc.a_max))
        w = float(self._adv(self._k, self._x, None))
        x = self._world.step(u, w)
        self._us.append(float(self._world.applied[0]) if self._world.applied else u)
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
                self._info(x, rho_so_far, rho_step, w))

    def render(self):
        if self.render_mode != "rgb_array" or self._world is None:
            return None
        return self._world.frame()

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None

    # ------------------------------------------------------------------ helpers

    def _obs(self, x) -> np.ndarray:
        return np.clip(np.asarray(x, dtype=np.float64), self._low, self._high)

    def _robustness(self) -> tuple[float, float]:
        from .episode import robustness_per_step

        rho = robustness_per_step(self.phi, np.array(self._states), np.array(self._us),
                                  np.array(self._ws))
        if len(rho) == 0:  # a temporal phi: no instance's window fits in the run yet
            return math.inf, math.inf
        return float(np.min(rho)), float(rho[-1])

    def _info(self, x, rho_so_far: float, rho_step: float, w: float) -> dict:
        collided = bool(self._world.collided)
        return {"gap": float(x[0]), "robustness": rho_so_far, "step_robustness": rho_step,
                "phi_held": bool(rho_so_far >= 0 and not collided), "collided": collided,
                "lead_switched": bool(self._world.lead_switched), "lead_accel": float(w),
                "k": self._k}
