"""Per-window linearization of the lane change (docs/design.md, section 'Per-window
linearization'): each window's error box against highway-env's own ``Vehicle.step`` on samples
of the window's set, the loop with per-window models (every step's model, disturbance reading
and certificate re-derived independently), ``rhsim audit`` catching a wrong ``v_hat``, and the
typed errors of bad settings."""

from __future__ import annotations

import json
import shutil
from fractions import Fraction

import numpy as np
import pytest
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from mpc.config import RHCConfig
from mpc.loop import RecedingHorizon
from mpc.spec import window_problem
from scenarios.lanechange import LaneChange, load_lane_change, run_lane_change
from scripts.audit import audit_run
from synth.errors import ProblemError
from synth.exact import certify, exact_value

WIDE = {"linearize": "window", "v_min": "18", "v_max": "30"}
MERGE = {**WIDE, "s1_0": "0", "v1_0": "25",
         "objective": "abs(y - 4) + 0.5*abs(v - 20) + 0.1*abs(a)"}


def _sim_step(road, s, x, y, psi, v, a, delta):
    """One policy step of highway-env's own Vehicle.step (N substeps, action held)."""
    car = Vehicle(road, np.array([x, y], float), psi, v)
    car.action = {"acceleration": a, "steering": delta}
    for _ in range(s.substeps):
        car.step(s.dt)
    return car.position[0], car.position[1], car.heading, car.speed


@pytest.mark.parametrize("vh", [Fraction(18), Fraction(49, 2), Fraction(30)])
def test_window_box_holds_on_the_simulator(vh):
    """Oracle: highway-env's Vehicle.step from corners and random points of the window's set
    S_k (|v - v_hat_k| <= dv: every speed the window's guarantee keeps), with the window's own
    matrices and box; the residual never leaves the box and comes within 30% of it."""
    sc = load_lane_change().with_settings(WIDE)
    s, box, sysm = sc.lateral_set(vh), sc.bound(vh), sc.system(vh)
    lo, hi = sc.window_band(vh)  # what the window's guarantee keeps lies in S_k
    assert s.v_hat - s.dv <= lo and hi <= s.v_hat + s.dv and s.v_hat == float(vh)
    A, B = sysm.A, sysm.B
    ex_min, ey, ep = float(box.ex_min), float(box.ey), float(box.epsi)
    rng = np.random.default_rng(int(vh * 2))
    road = Road(network=RoadNetwork.straight_road_network(2, length=10_000.0))
    corners = [(cv, cp, cd, ca) for cv in (-1, 1) for cp in (-1, 1) for cd in (-1, 1)
               for ca in (0, 1)]
    samples = [(*rng.uniform(-1, 1, 3), rng.uniform()) for _ in range(400)]
    worst = np.zeros(3)
    for cv, cp, cd, ca in corners + samples:
        v, psi, delta = s.v_hat + cv * s.dv, cp * s.psi_max, cd * s.delta_max
        a = s.a_min + ca * (s.a_max - s.a_min)
        y0 = float(rng.uniform(-1, 5))
        x1, y1, p1, v1 = _sim_step(road, s, 100.0, y0, psi, v, a, delta)
        state = np.array([30.0, v, 25.0, y0, psi, -12.0, 24.0])
        pred = A @ state + B @ np.array([a, delta])
        T = 1.0 / s.policy_frequency
        true = np.array([30.0 + T * 25.0 - (x1 - 100.0), v1, 25.0, y1, p1,
                         -12.0 + T * 24.0 - (x1 - 100.0), 24.0])
        r = true - pred
        assert abs(r[1]) < 1e-9 and abs(r[0] - r[5]) < 1e-9
        ex = -r[0]
        assert ex_min - 1e-12 <= ex <= 1e-12 and abs(r[3]) <= ey and abs(r[4]) <= ep, \
            (vh, ex, r[3], r[4], box)
        worst = np.maximum(worst, [abs(ex) / -ex_min, abs(r[3]) / ey, abs(r[4]) / ep])
    print(f"v_hat {float(vh)}: worst residual / box (ex, ey, epsi) = {np.round(worst, 3)}")
    assert np.all(worst > 0.7), worst  # tight, not vacuous (measured 0.82-0.89)
    # what it buys: one model over the whole band [18, 30] has a box 3x larger in y and psi
    once = load_lane_change().with_settings({"v_min": "18", "v_max": "30"}).bound()
    assert once.ey > 3 * box.ey and once.epsi > 3 * box.epsi


def test_window_speed_rounds_into_the_set():
    sc = load_lane_change().with_settings({**WIDE, "v_grid": "0.5", "dv": "1.5"})
    rng = np.random.default_rng(0)
    for v in [*rng.uniform(18, 30, 200), 24.25, 24.75, 18.0, 30.0]:
        vh = sc.window_speed(v)
        assert vh * 2 == int(vh * 2) and abs(exact_value(v) - vh) <= Fraction(1, 4)
    assert load_lane_change().window_speed(23.9) is None  # once: the run's model
    assert load_lane_change().model_label(None) == {"v_hat": "25"}


@pytest.fixture(scope="module")
def merge_run(tmp_path_factory):
    sc = load_lane_change().with_settings({**MERGE, "steps": "5", "horizon": "6"})
    res = run_lane_change(sc, 0, adversary="random")
    out = tmp_path_factory.mktemp("relin") / "run"
    res.write(out)
    return sc, res, out


def test_loop_uses_each_windows_model(merge_run):
    """Every step: the record names the rounding of its start speed; the disturbance the loop
    read is model k's least-squares reading of the step (recomputed here from the matrices);
    the certificate's plan is proved by synth.exact on window k's problem from model k."""
    sc, res, out = merge_run
    assert res.summary()["verdicts"]["fallback"] == 0
    speeds = set()
    for k, rec in enumerate(res.records):
        vh = sc.window_speed(res.states[k, 1])
        assert rec.model == {"v_hat": str(vh)}
        speeds.add(vh)
        m = sc.model(vh)
        x, xn, u = res.states[k], res.states[k + 1], res.u[k]
        w = np.linalg.lstsq(m.system.C, xn - m.system.A @ x - m.system.B @ u, rcond=None)[0]
        assert abs(w[0] - res.w[k]) < 1e-6  # car 1's acceleration, read with model k
        box = sc.bound(vh)
        assert float(box.ex_min) - 1e-9 <= w[1] <= 1e-9 and abs(w[2]) <= float(box.ey) + 1e-9
        problem = window_problem(m.system, m.spec, sc.horizon, sc.eps, x)
        ok, _ = certify(problem, list(rec.certificate.controls),
                        m.spec.window_assumption(m.system, 0, sc.horizon))
        assert ok
    assert len(speeds) >= 2  # the ego slowed down: more than one model was used
    summary = res.summary()
    assert summary["linearization_speeds"] == sorted(float(v) for v in speeds)
    assert summary["model_error_box"]["ey"][1] == max(float(sc.bound(v).ey) for v in speeds)
    lines = [json.loads(t) for t in (out / "certificates.jsonl").read_text().splitlines()]
    assert [r["model"] for r in lines] == [r.model for r in res.records]


def test_audit_catches_a_wrong_model(merge_run, tmp_path):
    sc, res, out = merge_run
    report = audit_run(out)
    assert report.ok, report.lines()
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    lines = [json.loads(t) for t in (bad / "certificates.jsonl").read_text().splitlines()]
    k = len(lines) - 1
    true = Fraction(lines[k]["model"]["v_hat"])
    lines[k]["model"] = {"v_hat": str(true + Fraction(1, 2))}  # the neighbouring grid speed
    (bad / "certificates.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    report = audit_run(bad)
    assert not report.ok
    assert any(f"step {k}: the record's model is v_hat" in f for f in report.failures), \
        report.lines()


def test_models_with_history_are_refused():
    sc = load_lane_change().with_settings(WIDE)
    base = sc.model(sc.window_speed(sc.ego_speed0))
    with pytest.raises(ProblemError, match="history") as exc:
        RecedingHorizon(base.system, base.spec, RHCConfig(history=2), models=sc.model_at)
    assert exc.value.key == "history"
    RecedingHorizon(base.system, base.spec, RHCConfig(history=0), models=sc.model_at)


@pytest.mark.parametrize("settings, key", [
    ({"linearize": "twice"}, "linearize"),
    ({**WIDE, "v_min": "26"}, "ego_speed0"),  # the band must contain the start speed
    ({**WIDE, "v_max": "24"}, "ego_speed0"),
    ({**WIDE, "v_min": "30", "v_max": "18"}, "v_min"),
    ({**WIDE, "v_grid": "4"}, "v_grid"),  # v_grid/2 > dv: a start outside its model's set
    ({**WIDE, "v_grid": "-0.5"}, "v_grid"),
    ({**WIDE, "v_min": "25.5", "v_max": "30"}, "ego_speed0"),
    ({**WIDE, "v_min": "24.5"}, "v1_max"),  # car 1 may be slower than the ego may drive
    ({**WIDE, "v_max": "45"}, "dv"),  # beyond highway-env's MAX_SPEED: outside the proof
])
def test_bad_band_settings_are_typed_errors(settings, key):
    with pytest.raises(ProblemError) as exc:
        load_lane_change().with_settings(settings)
    assert exc.value.key == key, exc.value


def test_band_settings_parse_and_default():
    sc = load_lane_change().with_settings({"v_min": "none", "v_max": "none"})
    assert sc == load_lane_change()
    assert sc.speed_band == (Fraction(47, 2), Fraction(53, 2))
    with pytest.raises(ProblemError, match="v_min"):
        load_lane_change().with_settings({"v_min": "fast"})
    with pytest.raises(ProblemError, match="finite"):
        LaneChange(v_max=float("inf"))


def test_estimator_reads_each_step_with_its_model():
    """The loop driven by hand for a few steps: the estimator's reading of step k is model
    k's least squares (not the first model's), clipped into model k's W."""
    from scenarios.lanechange import LaneChangeWorld

    sc = load_lane_change().with_settings({**MERGE, "steps": "3", "horizon": "4"})
    world, rhc = LaneChangeWorld(sc, 0), sc.rhc()
    x = world.reset()
    rhc.reset(x)
    first = sc.model_at(x)
    differs = False
    for k in range(3):
        u, rec = rhc.act(x)
        xn = world.step(u, 0.5)
        rhc.observe(u, xn)
        m = sc.model_at(x)
        assert rec.model == m.label and rec.certificate is not None
        for model, same in ((m, True), (first, False)):
            w = np.linalg.lstsq(model.system.C, xn - model.system.A @ x - model.system.B @ u,
                                rcond=None)[0]
            lim = [float(model.spec.bounds[n][0]) for n in model.system.disturbances], \
                [float(model.spec.bounds[n][1]) for n in model.system.disturbances]
            w = np.clip(w, *lim)
            if same:
                assert np.array_equal(w, rhc.estimator.ws[k])
            else:
                differs |= not np.array_equal(w, rhc.estimator.ws[k])
        x = xn
    assert sc.model_at(x) is not first and differs  # the model changed, and it mattered


def test_one_model_over_the_wide_band_is_refuted_where_the_window_model_certifies():
    """What it buys, on the first window of the merge (car 1 beside the ego): with one model
    over [18, 30] the open-loop tier refutes the window (no plan has robustness >= eps,
    Lemma 2: a proof, not a timeout), with the window's own model it certifies it."""
    from mpc.records import Failure
    from scenarios.lanechange import LaneChangeWorld

    fixed = {**MERGE, "reactive": "false", "budget": "10", "horizon": "6"}
    verdicts = {}
    for mode in ("once", "window"):
        sc = load_lane_change().with_settings({**fixed, "linearize": mode})
        world, rhc = LaneChangeWorld(sc, 0), sc.rhc()
        x = world.reset()
        rhc.reset(x)
        _, rec = rhc.act(x)
        verdicts[mode] = rec
        world.close()
    once, window = verdicts["once"], verdicts["window"]
    assert once.certificate is None and window.certificate is not None
    dominant = [f for f in once.tiers if f.tier == "dominant"]
    assert [f.failure for f in dominant] == [Failure.REFUTED] and not once.clock_bound


def test_a_speed_outside_the_band_gets_the_nearest_model():
    sc = load_lane_change().with_settings(WIDE)
    assert sc.window_speed(17.2) == 18 and sc.window_speed(31.0) == 30
    assert sc.model_speeds()[0] == 18 and sc.model_speeds()[-1] == 30
