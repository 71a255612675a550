"""Problem families shared by the synthesis benchmarks (:mod:`scripts.bench.synth`,
:mod:`scripts.bench.games`, :mod:`scripts.bench.optimal`): car following from easy to
infeasible initial gaps, and the random linear games of the random-games benchmark."""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from synth.problem import Problem
from synth.systems import LinearSystem

SHAPES = ("safety", "reach", "reach-avoid", "nested", "assume-guarantee")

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


_COEF = [Fraction(-1), Fraction(-1, 2), Fraction(1, 2), Fraction(1), Fraction(2)]
_DIAG = [Fraction(4, 5), Fraction(1), Fraction(6, 5)]
_OFF = [Fraction(0), Fraction(0), Fraction(1, 5), Fraction(-1, 5), Fraction(1, 2)]
_B = [Fraction(-1), Fraction(-1, 2), Fraction(0), Fraction(1, 2), Fraction(1)]
_W = [Fraction(1, 10), Fraction(1, 4), Fraction(1, 2)]
_EPS = [Fraction(1, 20), Fraction(1, 10)]


def _fmt(x: Fraction) -> str:
    return str(float(x)) if x.denominator != 1 else str(x.numerator)


def _pred(rng, states) -> str:
    """A random linear predicate ``sum c_i * x_i + k >= 0`` over one or two states."""
    k = int(rng.integers(1, min(2, len(states)) + 1))
    names = list(rng.choice(states, size=k, replace=False))
    terms = [f"{_fmt(_COEF[int(rng.integers(len(_COEF)))])}*{n}" for n in names]
    off = Fraction(int(rng.integers(-6, 7)), 2)
    return " + ".join(terms) + (f" + {_fmt(off)}" if off else "") + " >= 0"


def random_game(seed: int) -> Problem:
    """A seeded random linear game: 2-3 states, 1-2 inputs and 1-2 disturbances, H = 3..6,
    box sets, and one of the shapes safety ``G``, reach ``F``, reach-avoid ``G & F``, nested
    ``G F`` / ``F G``, assume-guarantee ``G(a) -> G(g) & F(r)`` (``SHAPES[seed % 5]``), over
    random linear predicates of the states."""
    rng = np.random.default_rng(10_000 + seed)
    nx, nu, nw = int(rng.integers(2, 4)), int(rng.integers(1, 3)), int(rng.integers(1, 3))
    H = int(rng.integers(3, 7))
    states = ["x", "y", "z"][:nx]
    inputs = [f"u{i + 1}" for i in range(nu)]
    dists = [f"w{i + 1}" for i in range(nw)]
    A = [[_DIAG[int(rng.integers(3))] if i == j else _OFF[int(rng.integers(len(_OFF)))]
          for j in range(nx)] for i in range(nx)]
    B = [[_B[int(rng.integers(len(_B)))] for _ in range(nu)] for _ in range(nx)]
    for j in range(nu):  # every input moves some state
        if all(B[i][j] == 0 for i in range(nx)):
            B[int(rng.integers(nx))][j] = Fraction(1)
    C = [[Fraction(int(rng.integers(0, 3)), 2) for _ in range(nw)] for _ in range(nx)]
    for j in range(nw):
        if all(C[i][j] == 0 for i in range(nx)):
            C[int(rng.integers(nx))][j] = Fraction(1)
    x0 = [Fraction(int(rng.integers(-2, 3)), 2) for _ in range(nx)]
    shape = SHAPES[seed % len(SHAPES)]
    p = [_pred(rng, states) for _ in range(3)]
    if shape == "safety":
        phi = f"G[1,{H}]({p[0]})"
    elif shape == "reach":
        phi = f"F[1,{H}]({p[0]})"
    elif shape == "reach-avoid":
        phi = f"G[1,{H}]({p[0]}) & F[1,{H}]({p[1]})"
    elif shape == "nested":
        a = int(rng.integers(1, H))
        b = H - a
        outer, inner = ("G", "F") if rng.random() < 0.5 else ("F", "G")
        phi = f"{outer}[1,{a}]({inner}[0,{b}]({p[0]}))"
    else:
        phi = f"G[1,{H}]({p[0]}) -> (G[1,{H}]({p[1]}) & F[1,{H}]({p[2]}))"
    wr = _W[int(rng.integers(len(_W)))]
    bounds = {n: [-1, 1] for n in inputs} | {n: [-wr, wr] for n in dists}
    sysm = LinearSystem(A, B, C, states=states, inputs=inputs, disturbances=dists)
    return Problem(system=sysm, x0=x0, bounds=bounds, formula=phi, horizon=H,
                   eps=_EPS[int(rng.integers(len(_EPS)))])
