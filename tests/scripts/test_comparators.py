"""The benchmark comparators (issue 18, "Figures"): the robust QP MPC's tightening and
terminal constraint against brute force, the tube MPC's terminal set against its vertices,
and both as user controllers in run_episode. A few steps each."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

pytest.importorskip("cvxpy", reason="the comparators need cvxpy (the test extra)")
pytest.importorskip("clarabel", reason="the comparators solve with Clarabel (the test extra)")

from scenarios.adversaries import V_MAX, feasible_accel  # noqa: E402
from scenarios.episode import run_episode  # noqa: E402
from scenarios.library import get_scenario  # noqa: E402
from scripts.comparators import bench_compare  # noqa: E402
from scripts.comparators.robust_mpc import (  # noqa: E402
    RobustMPC,
    box_worst,
    braking_pieces,
    prediction,
    stop_travel,
    worst_gap_offsets,
)
from scripts.comparators.tube_mpc import TubeMPC, support_sum  # noqa: E402

FOLLOW = get_scenario("follow")
PLATOON = get_scenario("platoon")


def simulate(sc, x0, us, ws):
    """The exact model step by step with the adversaries' clip (an oracle independent of the
    prediction matrices): the states after each step and the lead inputs applied."""
    sysm = sc.system()
    A, B, C = (np.asarray(m, float) for m in (sysm.A, sysm.B, sysm.C))
    x, xs = np.asarray(x0, float), []
    for u, w in zip(us, ws, strict=True):
        w = feasible_accel(w, x[2], (sc.al_min, sc.al_max), sc.period,
                           min(sc.vl_max, V_MAX), sc.vl_min)
        x = A @ x + B[:, 0] * u + C[:, 0] * w
        xs.append(x)
    return np.array(xs)


def lead_sequences(sc, n: int, rng, samples: int = 200):
    """Every vertex sequence of W^n (lo, 0, hi per step) and random ones inside it."""
    vals = (sc.al_min, 0.0, sc.al_max)
    yield from itertools.product(vals, repeat=n)
    for _ in range(samples):
        yield tuple(rng.uniform(sc.al_min, sc.al_max, n))


def test_box_worst_is_the_minimum_over_the_vertices():
    rng = np.random.default_rng(1)
    for _ in range(20):
        g = rng.normal(size=4)
        brute = min(float(g @ np.array(w)) for w in itertools.product((-6.0, 3.0), repeat=4))
        assert box_worst(g, -6.0, 3.0) == pytest.approx(brute, abs=1e-12)


@pytest.mark.parametrize("x0", [(30.0, 25.0, 25.0), (12.0, 10.0, 2.0), (8.0, 3.0, 0.5)])
def test_worst_gap_is_the_minimum_over_every_lead_sequence(x0):
    """The tightened gap (the lead braking hardest, never reversing) equals the minimum over
    all lead sequences of W^4, vertices and samples, simulated step by step."""
    H, rng = 4, np.random.default_rng(2)
    us = rng.uniform(FOLLOW.a_min, FOLLOW.a_max, H)
    Phi, Gu, Gw, d = prediction(FOLLOW.system(), H)
    bound = worst_gap_offsets(x0, FOLLOW, Phi, Gw, d) + Gu[:, 0, :] @ us
    gaps = np.array([simulate(FOLLOW, x0, us, ws)[:, 0]
                     for ws in lead_sequences(FOLLOW, H, rng)])
    assert np.all(gaps >= bound - 1e-9)
    np.testing.assert_allclose(gaps.min(axis=0), bound, atol=1e-9)


def test_braking_pieces_are_the_stopping_travel():
    """max of the pieces = the simulated stop (analytic check), which is at least the
    continuous braking distance v^2 / 2b (a left Riemann sum of a decreasing speed)."""
    T, b = FOLLOW.period, 6.0
    c = -float(FOLLOW.system().B[0, 0]) / T ** 2
    alpha, beta = braking_pieces(b, T, c, 40.0)
    for v in np.linspace(0, 40, 173):
        d = stop_travel(v, b, T, c)
        assert max(alpha * v + beta) == pytest.approx(d, abs=1e-9)
        assert d >= v * v / (2 * b) - 1e-12


def brake_tail(sc, x, steps: int):
    """The ego's inputs braking at min(b, b_lead) until it stops exactly, from state x."""
    b = min(-sc.a_min, -sc.al_min)
    v, us = float(x[1]), []
    for _ in range(steps):
        a = max(-b, -v / sc.period)
        us.append(a)
        v = max(v + sc.period * a, 0.0)
    return us


@pytest.mark.parametrize("x0", [(30.0, 25.0, 25.0), (45.0, 28.0, 20.0), (15.0, 12.0, 14.0),
                                (20.0, 10.0, 2.0)])
def test_plan_then_braking_keeps_the_gap_against_every_lead(x0):
    """The QP plan over H = 4, then braking to a stop (the terminal constraint's maneuver),
    keeps gap >= d_safe at every step against every vertex and sampled lead sequence."""
    H, rng = 4, np.random.default_rng(3)
    mpc = RobustMPC(FOLLOW, horizon=H)
    plan = mpc.plan(x0)
    assert plan is not None
    tail = 40
    for ws in lead_sequences(FOLLOW, H, rng, samples=100):
        xs = simulate(FOLLOW, x0, plan, ws)
        assert np.all(xs[:, 0] >= FOLLOW.d_safe - 1e-9)
        assert np.all(xs[:, 1] >= -1e-9)
        for after in (FOLLOW.al_min, 0.0, FOLLOW.al_max):  # the lead after the horizon
            rest = simulate(FOLLOW, xs[-1], brake_tail(FOLLOW, xs[-1], tail), [after] * tail)
            assert np.all(rest[:, 0] >= FOLLOW.d_safe + FOLLOW.terminal_margin - 1e-6)


def test_infeasible_start_brakes_fully_and_is_counted():
    mpc = RobustMPC(FOLLOW, horizon=4)
    x = np.array([3.0, 25.0, 10.0])  # already inside d_safe: even braking fails
    assert mpc.act(x) == FOLLOW.a_min
    assert mpc.infeasible_steps == 1 and mpc.braking_steps == 0 and mpc.last_plan is None
    assert mpc.slack(mpc.braking_plan(x)) < 0


def test_solved_plans_meet_the_constraints_by_their_own_evaluation():
    mpc = RobustMPC(FOLLOW, horizon=6)
    for x in ([30.0, 25.0, 25.0], [12.9, 10.7, 5.8], [6.2, 1.1, 0.0]):
        plan = mpc.plan(x, -6.0)
        assert mpc.last_status == "optimal" and mpc.slack(plan) >= -1e-8


def test_robust_mpc_never_collides_under_hard_brake_as_a_user_controller():
    sc = FOLLOW.with_settings({"steps": "30"})
    r = run_episode(sc, 0, controller="scripts/comparators/robust_mpc.py:RobustMPC",
                    adversary="hard-brake")
    assert not r.collided and r.steps == 30
    assert r.robustness >= 0
    assert set(r.verdicts) == {"user"} and len(r.latency_ms) == 30


def test_sampled_plans_pass_rhsims_exact_check():
    """The QP plans pass synth.exact.certify on rhsim's own window problem (the bench's
    check), at H = 5 over a few steps of a hard-brake follow run."""
    sc = FOLLOW.with_settings({"steps": "12", "horizon": "5", "adversary_start": "2"})
    o = bench_compare.run_one(sc, "robust-mpc", "hard-brake", 0, verify_every=3)
    assert o.checked == 4 and o.passed == o.checked
    assert o.infeasible == 0


def test_tube_terminal_set_is_invariant_at_its_vertices():
    """T = {|M z| <= rho} is convex and symmetric and the map affine in (z, w), so the
    vertices of T x {+-w} decide z -> A_K z + A_K^H G w staying in T."""
    mpc = TubeMPC(PLATOON)
    Minv = np.linalg.inv(mpc.M)
    drift = np.linalg.matrix_power(mpc.AK, mpc.H) @ mpc.G
    for s1, s2, sw in itertools.product((-1, 1), repeat=3):
        z = Minv @ (np.array([s1, s2]) * mpc.rho)
        nxt = mpc.M @ (mpc.AK @ z + drift * sw * mpc.w)
        assert np.all(np.abs(nxt) <= mpc.rho + 1e-9)


def test_tube_support_bounds_every_sampled_deviation():
    """s_i(h) bounds h . (sum_j A_K^j G w_j) for sampled w in the box, and s_inf >= s_i."""
    mpc, rng = TubeMPC(PLATOON), np.random.default_rng(4)
    h = np.array([1.0, 0.0])
    for i in (1, 5, 30):
        s = support_sum(h, mpc.AK, mpc.G, mpc.w, i)
        powers = [np.linalg.matrix_power(mpc.AK, j) @ mpc.G for j in range(i)]
        for _ in range(50):
            ws = rng.choice([-mpc.w, mpc.w], size=i)
            assert abs(h @ sum(p * w for p, w in zip(powers, ws, strict=True))) <= s + 1e-12
        assert support_sum(h, mpc.AK, mpc.G, mpc.w, None) >= s


def test_tube_mpc_keeps_the_band_as_a_user_controller():
    sc = PLATOON.with_settings({"steps": "15", "adversary_start": "2"})
    o = bench_compare.run_one(sc, "tube-mpc", "random", 0)
    assert not o.collided and not o.violated and o.infeasible == 0


def test_bench_unknown_scenario_is_a_one_line_error(capsys):
    assert bench_compare.main(["--scenarios", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown scenario 'nope'" in err and len(err.strip().splitlines()) == 1
