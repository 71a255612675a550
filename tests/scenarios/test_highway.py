"""The highway world (scenarios.highway) and the adversaries (scenarios.adversaries).

Env creation costs ~10 ms; worlds are built once per module and reset between tests.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from scenarios.adversaries import (
    ADVERSARIES,
    Adversary,
    feasible_accel,
    make_adversary,
    register_adversary,
)
from scenarios.highway import (
    CutIn,
    LeadVehicle,
    World,
    WorldConfig,
    longitudinal_matrices,
    longitudinal_model,
)
from synth.errors import BoundsError, ProblemError


class _Model:
    """Float copy of the exact matrices, without needing synth.systems."""

    def __init__(self, pf: int = 5, sf: int = 15):
        A, B, C = longitudinal_matrices(pf, sf)
        self.A, self.B, self.C = (np.array(M, dtype=float) for M in (A, B, C))


CFG = WorldConfig(ego_speed0=20.0, lead_speed0=22.0, gap0=40.0)


@pytest.fixture(scope="module")
def world():
    w = World(CFG, seed=0)
    yield w
    w.close()


def _closed_form(pf: int, sf: int):
    T = Fraction(1, pf)
    n = sf // pf
    c = Fraction(n - 1, 2 * n)
    A = [[1, -T, T], [0, 1, 0], [0, 0, 1]]
    B = [[-c * T * T], [T], [0]]
    C = [[c * T * T], [0], [T]]
    return A, B, C, c


# (b) the derived matrices equal the closed form ---------------------------------------------

@pytest.mark.parametrize("pf, sf, c", [(5, 15, Fraction(1, 3)), (10, 10, Fraction(0)),
                                       (2, 20, Fraction(9, 20)), (1, 15, Fraction(7, 15))])
def test_derived_matrices_equal_closed_form(pf, sf, c):
    A, B, C = longitudinal_matrices(pf, sf)
    A0, B0, C0, c0 = _closed_form(pf, sf)
    assert c0 == c
    assert A == A0 and B == B0 and C == C0
    assert all(isinstance(x, Fraction) for row in A + B + C for x in row)


@given(pf=st.integers(1, 30), n=st.integers(1, 12))
def test_derived_matrices_equal_closed_form_for_any_rates(pf, n):
    A, B, C = longitudinal_matrices(pf, pf * n)
    A0, B0, C0, _ = _closed_form(pf, pf * n)
    assert (A, B, C) == (A0, B0, C0)


def test_c_is_not_one_half():
    """Regression: the Euler-with-hold coefficient is (N-1)/(2N), not the continuous 1/2."""
    _, B, _ = longitudinal_matrices(5, 15)
    assert B[0][0] == Fraction(-1, 75)  # -(1/3) * (1/5)^2, not -(1/2) * (1/5)^2


def test_longitudinal_model_is_a_linear_system():
    pytest.importorskip("synth.systems")
    sysm = longitudinal_model(5, 15)
    assert tuple(sysm.states) == ("gap", "v", "vl")
    assert tuple(sysm.inputs) == ("a",) and tuple(sysm.disturbances) == ("al",)
    A, B, C = longitudinal_matrices(5, 15)
    np.testing.assert_array_equal(sysm.A, np.array(A, dtype=float))
    np.testing.assert_array_equal(sysm.B, np.array(B, dtype=float))
    np.testing.assert_array_equal(sysm.C, np.array(C, dtype=float))


@pytest.mark.parametrize("pf, sf", [(4, 15), (0, 15), (5, 0)])
def test_bad_frequencies_are_rejected(pf, sf):
    with pytest.raises(ProblemError, match="frequency"):
        longitudinal_matrices(pf, sf)
    with pytest.raises(ProblemError):
        WorldConfig(policy_frequency=pf, simulation_frequency=sf)


# (a) the linear model matches the simulator -------------------------------------------------

def test_model_matches_simulator_on_random_run(world):
    """60 policy steps of random ego and lead accelerations, speeds in (0, 40): the one-step
    prediction A x + B u + C w and the multi-step LinearSystem.simulate agree to 1e-9."""
    sysm = _Model(CFG.policy_frequency, CFG.simulation_frequency)
    rng = np.random.default_rng(1234)
    x = world.reset()
    xs, us, ws = [x], [], []
    for _ in range(60):
        u = rng.uniform(*CFG.ego_accel)
        w = rng.uniform(*CFG.lead_accel)
        pred = sysm.A @ x + sysm.B[:, 0] * u + sysm.C[:, 0] * w
        x = world.step(u, w)
        np.testing.assert_allclose(x, pred, rtol=0, atol=1e-9)
        assert world.applied[0] == pytest.approx(u, abs=1e-12)
        xs.append(x)
        us.append([u])
        ws.append([w])
    X = np.array(xs)
    assert np.all(X[:, 1:] > 0) and np.all(X[:, 1:] < 40), "left the exact regime"
    assert not world.collided
    # the multi-step unrolling of the same model agrees too
    sysm = _Model()
    x = X[0]
    for t in range(len(us)):
        x = sysm.A @ x + sysm.B[:, 0] * us[t][0] + sysm.C[:, 0] * ws[t][0]
        np.testing.assert_allclose(X[t + 1], x, rtol=0, atol=1e-9)
    try:
        lin = longitudinal_model(CFG.policy_frequency, CFG.simulation_frequency)
    except ImportError:  # synth.systems not there yet
        return
    np.testing.assert_allclose(lin.simulate(X[0], np.array(us), np.array(ws)), X,
                               rtol=0, atol=1e-9)


def test_ego_stays_in_lane_with_zero_heading(world):
    world.reset()
    rng = np.random.default_rng(5)
    for _ in range(20):
        world.step(rng.uniform(*CFG.ego_accel), 0.0)
        ego = world.env.vehicle
        assert ego.action["steering"] == 0
        assert ego.heading == 0.0 and ego.position[1] == 0.0


def test_model_breaks_above_soft_max_speed():
    """Documents the exactness regime: above Vehicle.MAX_SPEED = 40 m/s highway-env caps the
    acceleration, so the model over-predicts the speed."""
    with World(WorldConfig(ego_speed0=39.5, lead_speed0=39.5, gap0=100.0), seed=0) as w:
        sysm = _Model()
        x = w.obs
        x = w.step(3.0, 0.0)  # starts at 39.5 < 40: still exact, ends at 40.1
        assert x[1] == pytest.approx(40.1, abs=1e-9)
        pred = sysm.A @ x + sysm.B[:, 0] * 3.0
        x = w.step(3.0, 0.0)  # starts above 40: capped
        assert x[1] < pred[1] - 0.05


# (c) the lead never reverses ------------------------------------------------------------------

def test_lead_never_reverses_under_full_braking():
    """Full braking held for 10 s (the vehicle clamp, not the adversary, stops it): the lead's
    speed stays >= 0 and its position stops advancing. Once the clamp acts the linear model is
    no longer exact (it would predict a reversing lead)."""
    cfg = WorldConfig(ego_speed0=0.0, lead_speed0=13.0, gap0=50.0)
    sysm = _Model()
    with World(cfg, seed=0) as w:
        x = w.obs
        speeds, mismatch = [], 0.0
        for _ in range(50):
            pred = sysm.A @ x + sysm.C[:, 0] * cfg.lead_accel[0]
            x = w.step(0.0, cfg.lead_accel[0])
            mismatch = max(mismatch, abs(pred[2] - x[2]))
            speeds.append(x[2])
            assert isinstance(w.env.lead, LeadVehicle)
        assert min(speeds) >= 0.0 and speeds[-1] == 0.0
        assert mismatch > 1.0  # the model is not exact once the clamp acts
        x_stop = w.env.lead.position[0]
        w.step(0.0, cfg.lead_accel[0])
        assert w.env.lead.position[0] == x_stop


def test_out_of_bounds_inputs_are_rejected(world):
    world.reset()
    with pytest.raises(BoundsError, match="u_ego"):
        world.step(10.0, 0.0)
    with pytest.raises(BoundsError, match="w_lead"):
        world.step(0.0, -100.0)
    world.step(CFG.ego_accel[1] + 1e-12, 0.0)  # float noise is clipped
    assert world.applied[0] == pytest.approx(CFG.ego_accel[1])


# (f) the observation ------------------------------------------------------------------------

def test_observation_is_gap_v_vl(world):
    obs = world.reset()
    assert obs.dtype == np.float64 and obs.shape == (3,)
    np.testing.assert_array_equal(obs, [CFG.gap0, CFG.ego_speed0, CFG.lead_speed0])
    obs = world.step(1.0, -1.0)
    ego, lead = world.env.vehicle, world.env.lead
    assert obs[0] == lead.position[0] - ego.position[0] - ego.LENGTH
    assert obs[1] == ego.speed and obs[2] == lead.speed
    assert not world.collided


def test_collision_detected():
    with World(WorldConfig(ego_speed0=30.0, lead_speed0=0.0, gap0=5.0), seed=0) as w:
        for _ in range(5):
            w.step(0.0, 0.0)
        assert w.collided


# (d) determinism per adversary ----------------------------------------------------------------

def _episode(world: World, adv: Adversary, seed: int, steps: int = 40) -> np.ndarray:
    adv.reset(seed)
    x = world.reset()
    rows = []
    for k in range(steps):
        w = adv(k, x, None)
        u = -1.0 if x[0] < 20 else 0.5
        x = world.step(u, w)
        rows.append([*x, u, w])
    return np.array(rows)


# worst-case needs the controller's model and plan: its determinism is tested with whole
# episodes in tests/test_scenarios.py
@pytest.mark.parametrize("name", sorted(set(ADVERSARIES) - {"worst-case"}))
def test_same_seed_same_trajectory(world, name):
    adv = make_adversary(name, CFG.lead_accel, CFG.period)
    a = _episode(world, adv, seed=7)
    b = _episode(world, make_adversary(name, CFG.lead_accel, CFG.period), seed=7)
    c = _episode(world, adv, seed=7)  # reset really resets
    assert a.tobytes() == b.tobytes() == c.tobytes()
    lo, hi = CFG.lead_accel
    assert np.all((a[:, 4] >= lo) & (a[:, 4] <= hi))
    assert np.all(a[:, 2] >= 0)


@pytest.mark.parametrize("name", ["hard-brake", "stop-and-go", "random"])
def test_different_seeds_differ(name):
    obs = np.array([30.0, 20.0, 20.0])
    seqs = []
    for seed in (1, 2, 3):
        adv = make_adversary(name, (-6.0, 3.0), 0.2, seed=seed)
        seqs.append(tuple(adv(k, obs, None) for k in range(60)))
    assert len(set(seqs)) > 1


def test_adversary_commands_keep_the_model_exact(world):
    """Adversaries brake at most to a stop within a step, so the model stays exact even while
    the lead stops (hard-brake from 22 m/s at -6 m/s^2 stops in ~3.7 s)."""
    sysm = _Model()
    adv = make_adversary("hard-brake", CFG.lead_accel, CFG.period, seed=0, brake_steps=(2, 2))
    x = world.reset()
    for k in range(40):
        w = adv(k, x, None)
        # the ego stops too, without a reversing command (the ego, like the lead, stops)
        u = CFG.ego_accel[0] if x[1] >= -CFG.ego_accel[0] * CFG.period else -x[1] / CFG.period
        pred = sysm.A @ x + sysm.B[:, 0] * u + sysm.C[:, 0] * w
        x = world.step(u, w)
        np.testing.assert_allclose(x, pred, rtol=0, atol=1e-9)
    assert x[2] == pytest.approx(0.0, abs=1e-12)


def test_the_ego_stops_rather_than_reverses(world):
    # full braking from 0.5 m/s would reverse within the step in the linear model; the car
    # stops (and the safe action never commands this: it stops the car exactly)
    x = world.reset()
    for _ in range(30):
        x = world.step(CFG.ego_accel[0], 0.0)
    assert x[1] == 0.0


def test_hard_brake_shape():
    adv = make_adversary("hard-brake", (-6.0, 3.0), 0.2, seed=3, brake_steps=(4, 9))
    cmds = [adv(k, np.array([30.0, 20.0, 20.0]), None) for k in range(20)]
    kb = cmds.index(-6.0)
    assert 4 <= kb <= 9 and set(cmds[:kb]) == {0.0} and set(cmds[kb:]) == {-6.0}


def test_feasible_accel_never_reverses():
    assert feasible_accel(-6.0, 0.5, (-6.0, 3.0), 0.2) == pytest.approx(-2.5)
    assert feasible_accel(-6.0, 0.0, (-6.0, 3.0), 0.2) == 0.0
    assert feasible_accel(3.0, 39.9, (-6.0, 3.0), 0.2) == pytest.approx(0.5)


# (e) unknown adversary names ------------------------------------------------------------------

def test_unknown_adversary_lists_known_names():
    with pytest.raises(ValueError) as exc:
        make_adversary("kamikaze", (-6.0, 3.0), 0.2)
    msg = str(exc.value)
    assert "kamikaze" in msg
    for name in ("hard-brake", "random", "stop-and-go"):
        assert name in msg


def test_worst_case_without_its_model_is_a_clear_error():
    # regression: "worst-case" is registered but needs the controller's model and spec
    with pytest.raises(ProblemError, match="missing system, spec, horizon, ego_bounds"):
        make_adversary("worst-case", (-6.0, 3.0), 0.2)


def test_register_adversary():
    class Zero:
        def __init__(self, bounds, period):
            pass

        def reset(self, seed):
            pass

        def __call__(self, k, obs, plan):
            return 0.0

    register_adversary("zero-test", Zero)
    try:
        adv = make_adversary("zero-test", (-1.0, 1.0), 0.2, seed=0)
        assert isinstance(adv, Adversary) and adv(0, None, None) == 0.0
    finally:
        del ADVERSARIES["zero-test"]


def test_bad_adversary_bounds():
    with pytest.raises(BoundsError):
        make_adversary("random", (1.0, 3.0), 0.2)  # must contain 0


# cut-in ---------------------------------------------------------------------------------------

def test_cut_in_switches_lead_deterministically():
    cfg = WorldConfig(ego_speed0=20.0, lead_speed0=20.0, gap0=60.0, lanes_count=2,
                      cut_in=CutIn(time=1.0, offset=30.0, speed0=20.0))
    runs = []
    for _ in range(2):
        with World(cfg, seed=0) as w:
            rows, k_switch = [], None
            for k in range(25):
                x = w.step(0.0, 0.0)
                rows.append(x)
                if w.lead_switched and k_switch is None:
                    k_switch = k
            runs.append((np.array(rows), k_switch))
            assert w.info["lead_id"] == 1 and not w.collided
    (a, ka), (b, kb) = runs
    assert a.tobytes() == b.tobytes() and ka == kb
    assert ka >= 5  # not before the cut-in time (1 s = 5 steps)
    assert a[ka - 1][0] == pytest.approx(60.0) and a[ka][0] < 30.0  # the gap jumps


def test_cut_in_needs_two_lanes():
    with pytest.raises(ProblemError, match="lanes_count"):
        WorldConfig(cut_in=CutIn(time=1.0, offset=20.0))
