"""The loop's estimator: the executed history, the disturbance each observation implies, and
where the model stops explaining the world (the history cut).

After each step the disturbance is inferred from the model, ``C w = x' - A x - B u - c`` (least
squares), and clipped into ``W``. When the model with that disturbance does not reproduce the
observation to a relative ``tol`` (a cut-in changed the lead, or the world left the model's
exact regime), the history is cut: the next window starts at the new observation as a fresh
initial state (:attr:`Estimator.anchor`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import synth
from synth.systems import LinearSystem

MODEL_TOL = 1e-6  # relative mismatch of an observation the model must explain (observe)


@dataclass(frozen=True)
class Window:
    """The executed part of a step's window: the state ``hp`` steps ago and the ``hp``
    executed inputs (hp, n_u) and disturbances (hp, n_w) since."""

    x_start: np.ndarray
    past_u: np.ndarray
    past_w: np.ndarray

    @property
    def hp(self) -> int:
        return len(self.past_u)


class Estimator:
    """The observed states ``xs``, applied inputs ``us`` and inferred disturbances ``ws`` of a
    run; ``anchor`` is the first step whose history the model reproduces."""

    def __init__(self, system: LinearSystem, bounds) -> None:
        self.use(system, bounds)
        self.reset(np.zeros(system.n_x))

    def use(self, system: LinearSystem, bounds) -> None:
        """Read the next observations with ``system`` and the disturbance set of ``bounds``
        (a per-window model, :mod:`mpc.models`: the step just planned with it). The history
        kept is unchanged; windows without history never re-read it."""
        self.system = system
        sets = [synth.systems.make_set(bounds[n]) for n in system.disturbances]
        self._w_lim = (np.array([float(s.lo) for s in sets]),
                       np.array([float(s.hi) for s in sets]))

    def reset(self, x0) -> None:
        """Start a run at the observed state ``x0`` (forgets all history)."""
        self.xs: list[np.ndarray] = [np.asarray(x0, float)]
        self.us: list[np.ndarray] = []
        self.ws: list[np.ndarray] = []
        self.anchor = 0

    def window(self, keep: int) -> Window:
        """The last ``keep`` executed steps (fewer since a cut or the start)."""
        sysm, k = self.system, len(self.us)
        hp = min(keep, k - self.anchor)
        return Window(self.xs[k - hp],
                      np.array(self.us[k - hp:k], float).reshape(hp, sysm.n_u),
                      np.array(self.ws[k - hp:k], float).reshape(hp, sysm.n_w))

    def observe(self, u, x_next, tol: float = MODEL_TOL) -> tuple[np.ndarray, bool]:
        """Record the applied input and the next observed state: the inferred disturbance
        (clipped into ``W``) and whether the history was cut (module docstring)."""
        x, sysm = self.xs[-1], self.system
        u = np.asarray(u, float).reshape(sysm.n_u)
        x_next = np.asarray(x_next, float)
        resid = x_next - sysm.A @ x - sysm.B @ u - sysm.c
        w = np.linalg.lstsq(sysm.C, resid, rcond=None)[0] if sysm.n_w else np.zeros(0)
        w = np.clip(np.array(w, float), *self._w_lim)
        self.us.append(u)
        self.ws.append(w)
        self.xs.append(x_next)
        err = x_next - (sysm.A @ x + sysm.B @ u + sysm.C @ w + sysm.c)
        cut = bool(np.max(np.abs(err), initial=0.0) > tol * (1 + np.max(np.abs(x_next))))
        if cut:
            self.anchor = len(self.us)
        return w, cut


__all__ = ["MODEL_TOL", "Estimator", "Window"]
