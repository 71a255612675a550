"""Closed-loop outcomes of the named scenarios (issue: closed loop).

Oracles: the simulator itself (collision flag, gap), the numpy robustness of G(phi) over the
executed run, an analytic braking bound, and the IDM baseline as the control group that
shows the adversary is real.
"""

from __future__ import annotations

import numpy as np
import pytest

from mpc.loop import RecedingHorizon
from scenarios.episode import adversary_names, run_episode
from scenarios.library import SCENARIOS, get_scenario
from synth import ProblemError
from synth.robustness import robustness

# Shortened runs (same dynamics, spec, horizon and budgets as the defaults): long enough for the
# adversary to act (it starts at step 10), brake the lead to a stop, and for the cut-in.
STEPS = {"follow": 50, "stop-and-go": 70, "cut-in": 70, "platoon": 40}


@pytest.mark.slow
@pytest.mark.parametrize("adversary", sorted(adversary_names()))
@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_every_scenario_and_adversary_is_safe(name, adversary):
    sc = get_scenario(name).with_settings({"steps": str(STEPS[name])})
    for seed in (0, 1):
        r = run_episode(sc, seed, adversary=adversary)
        s = r.summary()
        assert not s["collided"], (name, adversary, seed, r.notes)
        assert s["robustness"] >= 0, (name, adversary, seed, s["robustness"], r.notes)
        assert s["min_gap"] >= sc.d_safe
        if sc.band:  # platoon: the gap also stays below the band's top
            assert r.states[:, 0].max() <= sc.d_max
        # the run's robustness is G(phi) recomputed independently by the reference evaluator
        # over every state, the final one included, and equal to it (not merely above it)
        trace = {"gap": r.states[:, 0], "v": r.states[:, 1], "vl": r.states[:, 2]}
        phi = sc.spec().phi
        direct = min(robustness(phi, trace, t) for t in range(len(r.states)))
        assert abs(direct - r.robustness) <= 1e-9, (direct, r.robustness)


def test_idm_baseline_violates_phi_where_rhc_is_safe():
    # A hard-braking lead from the default start: highway-env's IDM ends closer than the
    # spec's 5 m (it brakes comfortably, then too late), the receding-horizon loop does not.
    sc = get_scenario("follow").with_settings({"steps": "70"})  # until both cars stop
    idm = run_episode(sc, 0, controller="idm", adversary="hard-brake").summary()
    rhc = run_episode(sc, 0, controller="rhc", adversary="hard-brake").summary()
    assert idm["collided"] or idm["robustness"] < 0, idm
    assert idm["min_gap"] < sc.d_safe
    assert not rhc["collided"] and rhc["robustness"] >= 0, rhc


@pytest.mark.parametrize("adversary", ["worst-case", "random"])
def test_same_seed_same_trajectory(adversary):
    sc = get_scenario("follow").with_settings({"steps": "25"})
    a = run_episode(sc, 3, adversary=adversary)
    b = run_episode(sc, 3, adversary=adversary)
    assert a.states.tobytes() == b.states.tobytes()
    assert a.u.tobytes() == b.u.tobytes() and a.w.tobytes() == b.w.tobytes()
    assert a.verdicts == b.verdicts


def test_rhc_first_step_matches_analytic_braking_need():
    # Closing at 10 m/s with only 12 m of gap: even full braking (-6 m/s^2) loses
    # 10^2 / (2*6) = 8.3 m before the speeds match, so any safe first input must brake
    # hard; the controller must not accelerate.
    sc = get_scenario("follow").with_settings({"gap0": "20", "ego_speed0": "30",
                                               "lead_speed0": "20", "steps": "1"})
    rhc = RecedingHorizon(sc.system(), sc.spec(), sc.rhc_config())
    x = np.array([20.0, 30.0, 20.0])
    rhc.reset(x)
    u, rec = rhc.act(x)
    assert rec.verdict in ("dominant", "fallback")
    assert u[0] <= -3.0


def test_infeasible_start_is_reported():
    # 2 m behind a lead 15 m/s slower: no input keeps 5 m; the run still completes
    sc = get_scenario("follow").with_settings({"gap0": "2", "ego_speed0": "30",
                                               "lead_speed0": "15", "steps": "3"})
    r = run_episode(sc, 0, adversary="hard-brake")
    assert not r.feasible_start
    assert any("no safe controller" in n for n in r.notes)
    assert r.verdicts[0] == "fallback"


def test_bad_names_list_the_known_ones():
    with pytest.raises(ProblemError, match="known scenarios: follow"):
        get_scenario("nope")
    sc = get_scenario("follow")
    with pytest.raises(ProblemError, match="known adversaries: .*worst-case"):
        run_episode(sc, 0, adversary="nope")
    with pytest.raises(ProblemError, match="unknown setting 'nope'; known: steps"):
        sc.with_settings({"nope": "1"})
    with pytest.raises(ProblemError, match="expected a int"):
        sc.with_settings({"steps": "many"})
    with pytest.raises(ProblemError, match="unknown controller"):
        run_episode(sc, 0, controller="pid")
