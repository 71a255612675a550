r"""The linearized lateral model of highway-env's kinematic bicycle, with its error bounded.

With ``ContinuousAction(longitudinal=True, lateral=True)`` the ego is highway-env's
:class:`~highway_env.vehicle.kinematics.Vehicle` driven by an acceleration ``a`` and a
steering angle ``delta``, each held for the ``N = f_sim // f_pol`` Euler substeps
(``dt = 1/f_sim``) of a policy step. One substep (``Vehicle.step``, in this order: position
with the old heading and speed, heading with the old speed, then speed; ``L`` = 5 m):

.. math::

    \beta = \arctan(\tfrac12 \tan\delta),\quad
    x \mathrel{+}= dt\,v\cos(\psi+\beta),\quad y \mathrel{+}= dt\,v\sin(\psi+\beta),\quad
    \psi \mathrel{+}= dt\,\tfrac{2v}{L}\sin\beta,\quad v \mathrel{+}= dt\,a .

:func:`lane_change_matrices` linearizes it about lane keeping (``psi = delta = 0``) at the
speed ``v_hat``: ``x += dt v``, ``y += dt v_hat (psi + delta/2)``, ``psi += dt v_hat delta/L``,
``v += dt a`` -- and composes the ``N`` substeps exactly (Fractions), with the lead in lane 0
(constant speed ``vl``) and the car in lane 1 (speed ``v1``, acceleration ``a1`` chosen by the
adversary; both drive straight in their lane, so their rows are exact as in
:func:`scenarios.highway.longitudinal_matrices`). States ``(gap, v, vl, y, psi, s1, v1)``:
``gap = x_lead - x - L`` (bumper to bumper), ``y`` the ego's lateral offset from lane 0's
centre (lane 1's centre is at +4 m), ``s1 = x_1 - x`` (centre to centre, < 0: car 1 behind).

What the linear model leaves out -- the remainders of ``sin``, ``cos``, ``arctan``, ``tan`` and
the speed's distance from ``v_hat`` -- enters as three extra disturbance coordinates, one
policy step's accumulated error: ``ex`` (on ``gap`` and ``s1``: the ego's forward travel lost
to its heading), ``ey`` (on ``y``) and ``epsi`` (on ``psi``). :func:`mismatch_bound` bounds them
over the set ``S`` of policy-step start states and inputs

.. math:: |v - \hat v| \le \Delta v,\quad |\psi| \le \Psi,\quad |\delta| \le D,\quad
          a \in [a_{min}, a_{max}]

so that from every state of ``S`` the simulator's next state is the linear model's with some
``(ex, ey, epsi)`` in the returned box (proof: docs/design.md, section 'The lateral model's
error bound'). A certificate that keeps the state in ``S`` (the lane-change guarantee does,
:mod:`scenarios.lanechange`) is therefore sound for the simulator: by induction every executed
transition is one of the model's. ``tests/scenarios/test_lateral.py`` steps highway-env from
sampled states and inputs of ``S`` and checks the mismatch never leaves the box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from synth.errors import ProblemError

__all__ = ["LANE_WIDTH", "LENGTH", "STATES", "WIDTH", "LateralSet", "lane_change_matrices",
           "lane_change_model", "mismatch_bound", "one_step_error"]

STATES = ("gap", "v", "vl", "y", "psi", "s1", "v1")
INPUTS = ("a", "delta")
DISTURBANCES = ("a1", "ex", "ey", "epsi")
LENGTH = 5.0  # [m] highway-env's Vehicle.LENGTH
WIDTH = 2.0  # [m] Vehicle.WIDTH
LANE_WIDTH = 4.0  # [m] StraightLane.DEFAULT_WIDTH
MAX_SPEED = 40.0  # [m/s] Vehicle.MAX_SPEED: above it clip_actions changes the acceleration

Matrix = list[list[Fraction]]


def _matmul(X: Matrix, Y: Matrix) -> Matrix:
    return [[sum((X[i][k] * Y[k][j] for k in range(len(Y))), Fraction(0))
             for j in range(len(Y[0]))] for i in range(len(X))]


def _matadd(X: Matrix, Y: Matrix) -> Matrix:
    return [[x + y for x, y in zip(rx, ry, strict=True)] for rx, ry in zip(X, Y, strict=True)]


def _eye(n: int) -> Matrix:
    return [[Fraction(int(i == j)) for j in range(n)] for i in range(n)]


def _zeros(n: int, m: int) -> Matrix:
    return [[Fraction(0)] * m for _ in range(n)]


def lane_change_matrices(v_hat, policy_frequency: int = 5, simulation_frequency: int = 15
                         ) -> tuple[Matrix, Matrix, Matrix]:
    """Exact one-policy-step matrices ``(A, B, C)`` of the linearized model (module
    docstring), by composing ``N`` linear substeps with the inputs held. ``B``'s columns are
    ``(a, delta)``, ``C``'s ``(a1, ex, ey, epsi)``; the error columns are unit columns (the
    error is one policy step's, already propagated through the substeps)."""
    if simulation_frequency % policy_frequency or policy_frequency <= 0:
        raise ProblemError(f"simulation_frequency ({simulation_frequency}) must be a positive "
                           f"multiple of policy_frequency ({policy_frequency})",
                           key="simulation_frequency")
    n = simulation_frequency // policy_frequency
    dt, vh, L = Fraction(1, simulation_frequency), Fraction(v_hat), Fraction(LENGTH)
    gap, v, vl, y, psi, s1, v1 = range(7)
    # position half (old heading, old speed): x_ego += dt v, y += dt vh (psi + delta/2)
    px, pu = _eye(7), _zeros(7, 3)  # inputs (a, delta, a1)
    px[gap][v] -= dt
    px[gap][vl] += dt
    px[s1][v] -= dt
    px[s1][v1] += dt
    px[y][psi] += dt * vh
    pu[y][1] += dt * vh / 2
    # heading half (old speed): psi += dt vh delta / L
    hx, hu = _eye(7), _zeros(7, 3)
    hu[psi][1] += dt * vh / L
    # speed half: v += dt a, v1 += dt a1
    sx, su = _eye(7), _zeros(7, 3)
    su[v][0] += dt
    su[v1][2] += dt
    sub_x = _matmul(sx, _matmul(hx, px))
    sub_u = _matadd(_matmul(sx, _matadd(_matmul(hx, pu), hu)), su)
    acc_x, acc_u = _eye(7), _zeros(7, 3)
    for _ in range(n):
        acc_x = _matmul(sub_x, acc_x)
        acc_u = _matadd(_matmul(sub_x, acc_u), sub_u)
    B = [[row[0], row[1]] for row in acc_u]
    err = _zeros(7, 3)
    err[gap][0] = err[s1][0] = Fraction(-1)  # true x = linear x + ex
    err[y][1] = err[psi][2] = Fraction(1)
    C = [[row[2], *e] for row, e in zip(acc_u, err, strict=True)]
    return acc_x, B, C


def lane_change_model(v_hat, policy_frequency: int = 5, simulation_frequency: int = 15):
    """:func:`lane_change_matrices` as a ``synth.systems.LinearSystem``."""
    from synth.systems import LinearSystem

    A, B, C = lane_change_matrices(v_hat, policy_frequency, simulation_frequency)
    return LinearSystem(A, B, C, states=list(STATES), inputs=list(INPUTS),
                        disturbances=list(DISTURBANCES))


@dataclass(frozen=True)
class LateralSet:
    """The set ``S`` the error bound holds on (module docstring), SI units."""

    v_hat: float  # [m/s] linearization speed
    dv: float  # [m/s] |v - v_hat| <= dv at the start of a policy step
    psi_max: float  # [rad] |psi| <= psi_max at the start of a policy step
    delta_max: float  # [rad] |delta| <= delta_max
    a_min: float  # [m/s^2]
    a_max: float  # [m/s^2]
    policy_frequency: int = 5
    simulation_frequency: int = 15

    @property
    def substeps(self) -> int:
        return self.simulation_frequency // self.policy_frequency

    @property
    def dt(self) -> float:
        return 1.0 / self.simulation_frequency


@dataclass(frozen=True)
class MismatchBound:
    """One policy step's error box: ``ex in [ex_min, 0]``, ``|ey| <= ey``, ``|epsi| <= epsi``
    (exact rationals, rounded outward from the float computation)."""

    ex_min: Fraction
    ey: Fraction
    epsi: Fraction

    def bounds(self) -> dict[str, list[Fraction]]:
        return {"ex": [self.ex_min, Fraction(0)], "ey": [-self.ey, self.ey],
                "epsi": [-self.epsi, self.epsi]}


def _up(x: float) -> Fraction:
    """A rational >= x with room for the float rounding of its computation (relative 1e-9
    plus 1e-12 absolute: the terms are sums of a few dozen well-conditioned operations)."""
    return Fraction(x * (1 + 1e-9) + 1e-12).limit_denominator(10**9) + Fraction(1, 10**9)


def mismatch_bound(s: LateralSet) -> MismatchBound:
    """The error box of the linear model over ``S`` (proof: docs/design.md, section 'The
    lateral model's error bound'). Raises ProblemError when ``S`` leaves the regime the proof
    covers (speeds in ``(0, 40]`` over the substeps, ``tan^2 D <= 8``, ``psi + beta < pi/2``)."""
    n, dt, L = s.substeps, s.dt, LENGTH
    v_lo = s.v_hat - s.dv + (n - 1) * dt * min(s.a_min, 0.0)
    v_hi = s.v_hat + s.dv + (n - 1) * dt * max(s.a_max, 0.0)
    if not (v_lo > 0 and v_hi <= MAX_SPEED):
        raise ProblemError(f"the lateral model's speed range [{v_lo:g}, {v_hi:g}] m/s over a "
                           f"policy step must lie in (0, {MAX_SPEED:g}]: lower dv", key="dv")
    dvp = max(s.v_hat - v_lo, v_hi - s.v_hat)
    tan_d = math.tan(s.delta_max)
    if not (0 <= s.delta_max < math.pi / 2 and tan_d ** 2 <= 8):
        raise ProblemError(f"delta_max must satisfy tan^2(delta_max) <= 8, got {s.delta_max}",
                           key="delta_max")
    z = tan_d / 2
    sin_b, big_b = z / math.sqrt(1 + z * z), math.atan(z)
    g = sin_b - s.delta_max / 2  # max |sin(beta) - delta/2| (monotone in |delta|)
    h = big_b - s.delta_max / 2  # max |beta - delta/2|
    psi_p = s.psi_max + (n - 1) * dt * v_hi * 2 * sin_b / L  # |psi| within the step
    theta = psi_p + big_b
    if not theta < math.pi / 2:
        raise ProblemError("psi_max + beta must stay below pi/2", key="psi_max")
    d_psi = dt * 2 / L * (dvp * sin_b + s.v_hat * g)
    d_y = dt * (dvp * math.sin(theta) + s.v_hat * (theta ** 3 / 6 + h))
    d_x = dt * v_hi * (1 - math.cos(theta))
    e_psi = n * d_psi
    e_y = n * d_y + dt * s.v_hat * d_psi * n * (n - 1) / 2
    e_x = n * d_x
    return MismatchBound(ex_min=-_up(e_x), ey=_up(e_y), epsi=_up(e_psi))


def one_step_error(s: LateralSet, state, a: float, delta: float) -> np.ndarray:
    """The error ``(ex, ey, epsi)`` of one policy step from ``state = (x, y, psi, v)``: the
    simulator's kinematics (the substep of the module docstring, in floats as highway-env
    computes it) minus the linear model's. A test helper and the oracle of the bound's test
    is highway-env itself (tests/scenarios/test_lateral.py)."""
    x, y, psi, v = (float(c) for c in state)
    n, dt, L, vh = s.substeps, s.dt, LENGTH, s.v_hat
    X, Y, P, V = x, y, psi, v
    beta = math.atan(0.5 * math.tan(delta))
    for _ in range(n):
        X += dt * V * math.cos(P + beta)
        Y += dt * V * math.sin(P + beta)
        P += V * math.sin(beta) / (L / 2) * dt
        V += a * dt
    xl, yl, pl, vl = x, y, psi, v
    for _ in range(n):
        xl += dt * vl
        yl += dt * vh * (pl + delta / 2)
        pl += dt * vh * delta / L
        vl += dt * a
    return np.array([X - xl, Y - yl, P - pl])
