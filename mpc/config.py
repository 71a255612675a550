"""The receding-horizon loop's settings (:class:`RHCConfig`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import synth
from synth.results import GameKind
from synth.solvers import registry
from synth.solvers.affine import MAX_DEPTH
from synth.solvers.base import UnknownSolverError

ASSUME_WIDTH = 1e-6  # [the disturbances' units] radius of the ball a window must admit
ADMIT_TOL = 1e-9  # [the disturbances' units] an executed w this close to an admitted one is
#                   admitted (the estimator reads w from float states: noise ~1e-13)


@dataclass(frozen=True)
class RHCConfig:
    """Receding-horizon settings: horizon H [steps], eps [robustness units], the per-step
    budgets -- ``max_calls`` oracle calls (deterministic: the same run on any machine) and
    ``budget`` seconds (a guard against stalls, which makes a run depend on the machine when
    it binds; such steps are marked) --, the per-step synthesizer and whether to try the
    reactive tier (affine causal strategies) when no open-loop plan is certified. ``method``
    is an open-loop method of :mod:`synth.solvers.registry` (``names("dominant")``).
    ``assume_width`` is the radius of the disturbance ball a window's assumption must admit for
    a step to count as certified (``0``: only satisfiability; docs/design.md, section
    "Meaningful certificates").
    ``reactive_depth``: the deepest tree of affine nodes (``T_d``, ``2**d`` paths) the
    reactive search tries, in order ``0, 1, ..`` while the step's clock lasts, when the
    shallower ones find nothing (0: affine chains only, the default; docs/design.md,
    section 'Branching strategies in the loop')."""

    horizon: int = 10
    eps: float = 0.1
    budget: float = 0.5
    max_calls: int = 30
    method: str = "eps-cegis"
    reactive: bool = True
    history: int | None = None  # executed steps kept in each window (default: phi's reach)
    assume_width: float = ASSUME_WIDTH
    reactive_depth: int = 0  # the deepest tree of affine nodes the reactive search tries

    def __post_init__(self) -> None:
        if not isinstance(self.horizon, int) or self.horizon < 1:
            raise synth.InputError(f"horizon must be an integer >= 1, got {self.horizon!r}")
        if not self.eps > 0:
            raise synth.InputError(f"eps must be > 0, got {self.eps}")
        if not self.budget > 0:
            raise synth.InputError(f"budget must be > 0 seconds, got {self.budget}")
        if self.method not in registry.names(GameKind.DOMINANT):
            raise UnknownSolverError(self.method, registry.names(GameKind.DOMINANT))
        if not (isinstance(self.assume_width, (int, float)) and not isinstance(
                self.assume_width, bool) and math.isfinite(self.assume_width)
                and 0 <= self.assume_width <= 1):
            raise synth.InputError(f"assume_width must be a number in [0, 1] (the "
                                   f"disturbances' units), got {self.assume_width!r}")
        if isinstance(self.reactive_depth, bool) or not isinstance(self.reactive_depth, int) \
                or not 0 <= self.reactive_depth <= MAX_DEPTH:
            raise synth.InputError(f"reactive_depth must be an integer in 0..{MAX_DEPTH} "
                                   f"(bisection levels of the reactive tier's trees), got "
                                   f"{self.reactive_depth!r}")
        if self.history is not None and (not isinstance(self.history, int) or self.history < 0):
            raise synth.InputError(f"history must be an integer >= 0, got {self.history!r}")


__all__ = ["ADMIT_TOL", "ASSUME_WIDTH", "RHCConfig"]
