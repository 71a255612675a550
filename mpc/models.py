"""Per-window models for the receding-horizon loop: each step's window problem may use a model
of its own, chosen from the observed state (:attr:`mpc.loop.RecedingHorizon.models`).

A :class:`WindowModel` is a :class:`~synth.systems.LinearSystem` with the :class:`~mpc.spec.Spec`
that belongs to it (a linearization comes with its own error box, i.e. its own disturbance
set, and with the set on which that box is valid, i.e. its own guarantee) and a ``label``
saying which model it is (for the lane change: ``{"v_hat": "49/2"}``, the linearization
speed), which the step's record keeps (:attr:`mpc.records.StepRecord.model`) so that
``rhsim audit`` re-checks the step against that model.

What the loop does with it at step ``k`` (paper Sec. 4, "Receding Horizon Controller", with the
model of window ``k``): the window problem, the plans and hints (:class:`mpc.plans.Plans`), the
tiers and the exact certificates use the model of ``x_k``; the estimator infers the executed
disturbance of step ``k`` (``C_k w = x_{k+1} - A_k x_k - B_k u_k - c_k``, clipped into ``W_k``)
with the same model. A certificate is then exact and sound for its own model: what is executed
is what was verified against the window's model, and the next observation is read with it.

Only windows without executed history are supported (``hp = 0``: a step-wise spec and
``RHCConfig.history`` unset or 0). With history, the executed past of a window would be
re-read with a model other than the one it was executed under, and its inferred disturbances
(read by the older models) need not be the new model's; :func:`check_models` refuses it
(a typed error) rather than mixing them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from synth.errors import ProblemError
from synth.systems import LinearSystem

from .spec import Spec


@dataclass(frozen=True, eq=False)
class WindowModel:
    """The model one window uses (module docstring): its system, its spec, and its ``label``
    (JSON-ready, recorded with every step that used it). Compared by identity: a provider
    should return the same object for the same model, so the LP caches of :mod:`synth.linear`
    (keyed by the system's identity) are reused across the windows that share it."""

    system: LinearSystem
    spec: Spec
    label: Mapping[str, object] = field(default_factory=dict)


def check_models(system: LinearSystem, spec: Spec, history: int | None, horizon: int) -> None:
    """Refuse per-window models with a window that keeps executed history (module
    docstring): ``history`` is ``RHCConfig.history`` (``None``: the spec's lookback)."""
    keep = min(horizon, spec.lookback(system)) if history is None else history
    if keep != 0:
        why = (f"RHCConfig.history = {history}" if history is not None
               else f"the spec reads {keep} executed step(s) back")
        raise ProblemError(f"per-window models need windows without executed history "
                           f"(hp = 0), but {why}: the past would be re-read with another "
                           "model than it was executed under. Use a step-wise spec and "
                           "history 0, or one model for the run.", key="history")


__all__ = ["WindowModel", "check_models"]
