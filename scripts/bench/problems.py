"""Problem families shared by the synthesis benchmarks (:mod:`scripts.bench.synth`,
:mod:`scripts.bench.games`): car following from easy to infeasible initial gaps."""

from __future__ import annotations

from fractions import Fraction

from synth.problem import Problem
from synth.systems import LinearSystem

T_STEP = Fraction(1, 5)        # policy period [s]
C_SUB = Fraction(1, 3)         # highway-env substep factor (N = 3)
GAPS = (30, 15, 8, 5, 3)       # initial gaps [m], from easy to infeasible


def car_following(horizon: int, gap0: float, v0: float = 25, vl0: float = 20,
                  eps: float = 0.1) -> Problem:
    """The longitudinal car-following game: states gap [m], v, vl [m/s]; ego acceleration a and
    lead acceleration al in [-6, 3] [m/s^2]; the lead never reverses (assumption)."""
    T, c = T_STEP, C_SUB
    system = LinearSystem([[1, -T, T], [0, 1, 0], [0, 0, 1]], [[-c * T * T], [T], [0]],
                          [[c * T * T], [0], [T]], states=["gap", "v", "vl"], inputs=["a"],
                          disturbances=["al"])
    H = horizon
    formula = (f"G[1,{H}](vl >= 0) -> G[1,{H}](gap >= 5 & v >= 0 & v <= 40)")
    return Problem(system=system, x0=(gap0, v0, vl0), bounds={"a": [-6, 3], "al": [-6, 3]},
                   formula=formula, horizon=H, eps=eps)
