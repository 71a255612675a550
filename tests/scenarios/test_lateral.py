"""The lateral model's error bound against highway-env itself: sampled start states and inputs
of the set S, one policy step of highway-env's kinematic Vehicle (its own ``step``), the
residual of the linear model must lie in the box of ``mismatch_bound`` (docs/design.md,
section 'The lateral model's error bound')."""

from __future__ import annotations

import numpy as np
import pytest
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from scenarios.lateral import LateralSet, lane_change_matrices, mismatch_bound
from synth.errors import ProblemError

SETS = [
    LateralSet(v_hat=25.0, dv=1.5, psi_max=0.06, delta_max=0.02, a_min=-3.0, a_max=2.0),
    LateralSet(v_hat=15.0, dv=3.0, psi_max=0.15, delta_max=0.1, a_min=-6.0, a_max=3.0),
    LateralSet(v_hat=30.0, dv=1.0, psi_max=0.05, delta_max=0.03, a_min=-2.0, a_max=2.0,
               policy_frequency=10, simulation_frequency=30),
]


def _road():
    return Road(network=RoadNetwork.straight_road_network(2, length=10_000.0))


def _sim_step(road, s: LateralSet, x, y, psi, v, a, delta):
    """One policy step of highway-env's own Vehicle.step (N substeps, action held)."""
    car = Vehicle(road, np.array([x, y], float), psi, v)
    car.action = {"acceleration": a, "steering": delta}
    for _ in range(s.substeps):
        car.step(s.dt)
    return car.position[0], car.position[1], car.heading, car.speed


@pytest.mark.parametrize("s", SETS, ids=["5Hz-25", "5Hz-15-wide", "10Hz-30"])
def test_simulator_mismatch_within_bound(s: LateralSet):
    A, B, C = (np.array(M, float) for M in lane_change_matrices(
        s.v_hat, s.policy_frequency, s.simulation_frequency))
    box = mismatch_bound(s)
    ex_min, ey, ep = float(box.ex_min), float(box.ey), float(box.epsi)
    rng = np.random.default_rng(1)
    road = _road()
    worst = np.zeros(3)
    corners = [(sv, sp, sd, sa) for sv in (-1, 1) for sp in (-1, 1) for sd in (-1, 1)
               for sa in (0, 1)]
    samples = [tuple(rng.uniform(-1, 1, 3)) + (rng.uniform(),) for _ in range(1500)]
    for cv, cp, cd, ca in corners + samples:
        v = s.v_hat + cv * s.dv
        psi, delta = cp * s.psi_max, cd * s.delta_max
        a = s.a_min + ca * (s.a_max - s.a_min)
        x0, y0 = 100.0, float(rng.uniform(-1, 5))
        x1, y1, p1, v1 = _sim_step(road, s, x0, y0, psi, v, a, delta)
        # the model's state: a lead 30 m ahead at 25 m/s, car 1 at s1 = -12 m, 24 m/s
        vl, s1, vc = 25.0, -12.0, 24.0
        state = np.array([30.0, v, vl, y0, psi, s1, vc])
        pred = A @ state + B @ np.array([a, delta])
        T = 1.0 / s.policy_frequency
        true = np.array([30.0 + T * vl - (x1 - x0), v1, vl, y1, p1, s1 + T * vc - (x1 - x0),
                         vc])
        r = true - pred
        assert abs(r[1]) < 1e-9 and abs(r[2]) < 1e-12 and abs(r[6]) < 1e-12
        assert abs(r[0] - r[5]) < 1e-9  # one ex on both gaps
        ex = -r[0]
        assert ex_min - 1e-12 <= ex <= 1e-12, (ex, ex_min)
        assert abs(r[3]) <= ey, (r[3], ey)
        assert abs(r[4]) <= ep, (r[4], ep)
        worst = np.maximum(worst, [abs(ex) / -ex_min, abs(r[3]) / ey, abs(r[4]) / ep])
    # the bound is tight: the worst sample comes within 30% of it on every coordinate
    # (measured: 0.78-0.94 of the bound)
    assert np.all(worst > 0.7), worst


def test_bound_refuses_sets_outside_the_proof():
    with pytest.raises(ProblemError, match="speed range"):
        mismatch_bound(LateralSet(v_hat=2.0, dv=2.0, psi_max=0.05, delta_max=0.02,
                                  a_min=-3.0, a_max=2.0))
    with pytest.raises(ProblemError, match="delta_max"):
        mismatch_bound(LateralSet(v_hat=20.0, dv=1.0, psi_max=0.05, delta_max=1.4,
                                  a_min=-3.0, a_max=2.0))


def test_zero_steering_straight_is_exact():
    """At psi = delta = 0 the linear model is highway-env's step up to rounding, at any v."""
    s = SETS[0]
    A, B, _ = (np.array(M, float) for M in lane_change_matrices(s.v_hat))
    road = _road()
    for v in (24.0, 25.0, 26.5):
        x1, y1, p1, v1 = _sim_step(road, s, 0.0, 4.0, 0.0, v, 1.5, 0.0)
        pred = A @ np.array([20.0, v, 25.0, 4.0, 0.0, 0.0, 25.0]) + B @ np.array([1.5, 0.0])
        assert abs(pred[1] - v1) < 1e-12 and abs(pred[3] - y1) < 1e-12 and p1 == 0.0
        assert abs((20.0 + 0.2 * 25.0 - x1) - pred[0]) < 1e-9
