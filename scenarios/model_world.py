"""A model-exact world: the plant *is* the linear longitudinal model.

``ModelWorld`` has the interface of :class:`scenarios.highway.World` (``reset``, ``step``,
``applied``, ``collided``, ``close``) but advances ``(gap, v, vl)`` with the exact model of
:func:`scenarios.highway.longitudinal_model` in float arithmetic, so the controller's model
explains every observation up to float rounding. It is the world of the recursive-
feasibility claim (``mpc.loop``): ``--set plant=model`` runs a scenario in it, and the
zero-fallback table of BENCHMARKS.md is measured in it. Like the simulator, the lead never
reverses (its braking is clamped to ``-vl/T``); a cut-in needs the simulator and is refused.
"""

from __future__ import annotations

import numpy as np

from synth.errors import ProblemError

from .highway import WorldConfig, longitudinal_model


class ModelWorld:
    """``ModelWorld(config, seed)``: deterministic, no rendering (``frame`` raises)."""

    lead_switched = False

    def __init__(self, config: WorldConfig, seed: int, *, render: bool = False):
        if config.cut_in is not None:
            raise ProblemError("plant 'model' has no cut-in (it needs the simulator's lanes); "
                               "use plant 'highway'", key="plant")
        if render:
            raise ProblemError("plant 'model' cannot render frames (no --gif); use plant "
                               "'highway'", key="plant")
        self.config = config
        self.seed = int(seed)
        sysm = longitudinal_model(config.policy_frequency, config.simulation_frequency)
        self._A, self._B, self._C = sysm.A, sysm.B[:, 0], sysm.C[:, 0]
        self.reset()

    def reset(self) -> np.ndarray:
        c = self.config
        self._x = np.array([c.gap0, c.ego_speed0, c.lead_speed0], float)
        self.k = 0
        self.applied: tuple[float, float] | None = None
        return self._x.copy()

    @property
    def obs(self) -> np.ndarray:
        return self._x.copy()

    def step(self, u_ego: float, w_lead: float) -> np.ndarray:
        lo, hi = self.config.ego_accel
        u = min(max(float(u_ego), lo), hi)
        wlo, whi = self.config.lead_accel
        T = self.config.period
        w = min(max(float(w_lead), wlo, -self._x[2] / T), whi)  # the lead never reverses
        x = self._A @ self._x + self._B * u + self._C * w
        x[2] = max(x[2], 0.0)  # float rounding of vl + T (-vl/T)
        self._x = x
        self.applied = (u, w)
        self.k += 1
        return x.copy()

    @property
    def collided(self) -> bool:
        return bool(self._x[0] <= 0.0)

    def frame(self) -> np.ndarray:
        raise ProblemError("plant 'model' cannot render frames", key="plant")

    def close(self) -> None:
        pass
