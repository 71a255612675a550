"""``rhsim/LaneChange-v0``: the lane-change scenario (:mod:`scenarios.lanechange`) as a
gymnasium environment.

The **action** is ``(a [m/s^2], delta [rad])``, a ``Box([a_min, -D], [a_max, D], (2,),
float32)`` (values outside are clipped; ``D`` the scenario's steering bound); car 1 is driven
by the scenario's adversary inside the environment (``worst-case`` sees no plan and assumes
the ego repeats its last input). The **observation** is ``(gap, v, vl, y, psi, s1, v1)``
(float64) clipped to a bounded box. An episode is truncated after ``steps`` policy steps and
terminated on a collision. **Reward** (bounded in ``[-11, 1]``): while ``phi`` holds at the
new state, ``1 - |y - 4| / 4`` clipped to ``[0, 1]`` (being in lane 1's centre); ``-1`` on a
step whose new state violates ``phi``; a further ``-10`` on a collision. ``info`` holds
``robustness`` (so far), ``step_robustness``, ``phi_held``, ``collided``, ``lane``, ``y``,
``car1_accel`` and ``k``.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

from scenarios.gym_env import WorldEnv

__all__ = ["ENV_ID", "LaneChangeGymEnv"]

ENV_ID = "rhsim/LaneChange-v0"


class LaneChangeGymEnv(WorldEnv):
    """The lane-change scenario as a gymnasium environment (module docstring); keywords are
    :class:`scenarios.lanechange.LaneChange` settings (``steps=30``, ...)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, render_mode: str | None = None, adversary: str | None = None,
                 **settings):
        from .lanechange import load_lane_change

        sc = load_lane_change()
        if settings:
            sc = sc.with_settings({k: str(v) for k, v in settings.items()})
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.scenario, self.render_mode = sc, render_mode
        self.adversary_name = adversary or sc.adversary
        self.metadata = {**self.metadata, "render_fps": sc.policy_frequency}
        T, V = sc.period, 40.0 + sc.a_max * sc.period + 1.0
        reach = 2 * V * T * sc.steps + 10.0
        self._low = np.array([-reach, -V, -V, -10.0, -math.pi, -reach + sc.s1_0, -V])
        self._high = np.array([sc.gap0 + reach, V, V, 14.0, math.pi, reach + sc.s1_0, V])
        self.observation_space = spaces.Box(self._low, self._high, shape=(7,), dtype=np.float64)
        D = sc.delta_max
        self.action_space = spaces.Box(np.array([sc.a_min, -D], np.float32),
                                       np.array([sc.a_max, D], np.float32), shape=(2,),
                                       dtype=np.float32)
        self._world, self._done = None, ""

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        from .lanechange import LaneChangeWorld, make_car1_adversary

        ep_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        if self._world is not None:
            self._world.close()
        self._world = LaneChangeWorld(self.scenario, ep_seed,
                                      render=self.render_mode == "rgb_array")
        self._adv = make_car1_adversary(self.scenario, self.adversary_name, ep_seed)
        x = self._world.reset()
        self._states, self._us, self._ws, self._k, self._x, self._done = [x], [], [], 0, x, ""
        return self._obs(x), self._info(x, math.inf, math.inf, 0.0)

    def step(self, action):
        if self._world is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError(f"the episode is over ({self._done}): call reset() before step()")
        arr = np.asarray(action, dtype=float)
        if arr.shape != (2,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"action must be 2 finite numbers (a, delta), got {action!r}")
        sc = self.scenario
        u = np.clip(arr, self.action_space.low, self.action_space.high).astype(float)
        w = float(self._adv(self._k, self._x, None))
        x = self._world.step(u, w)
        self._us.append(np.array(self._world.applied[0]))
        self._ws.append(w)
        self._states.append(x)
        self._k, self._x = self._k + 1, x
        from .lanechange import robustness_per_step

        rho = robustness_per_step(sc, np.array(self._states), np.array(self._us),
                                  np.array(self._ws))
        rho_so_far, rho_step = float(np.min(rho[1:])), float(rho[-1])
        collided = bool(self._world.collided)
        reward = float(np.clip(1 - abs(x[3] - 4.0) / 4.0, 0, 1)) if rho_step >= 0 else -1.0
        if collided:
            reward -= 10.0
        truncated = self._k >= sc.steps and not collided
        if collided or truncated:
            self._done = "a collision" if collided else f"truncated after {self._k} steps"
        return self._obs(x), reward, collided, truncated, self._info(x, rho_so_far, rho_step, w)

    def _obs(self, x) -> np.ndarray:
        return np.clip(np.asarray(x, dtype=np.float64), self._low, self._high)

    def _info(self, x, rho_so_far, rho_step, w) -> dict:
        collided = bool(self._world.collided)
        return {"robustness": rho_so_far, "step_robustness": rho_step,
                "phi_held": bool(rho_so_far >= 0 and not collided), "collided": collided,
                "y": float(x[3]), "lane": self.scenario.lane_of(float(x[3])),
                "car1_accel": float(w), "k": self._k}
