"""The platoon's reactive tier with an objective (issue 18, "The loop optimizes"): each step
applies the first move of the objective-best certified affine strategy
(:func:`synth.linear.robust_affine`); the hand-written feedback law is only a fallback.

Oracles: Z3's exact check of the recorded strategy (``synth.exact.certify_affine``, which
shares no encoding with the LP or its certificate), the nominal cost of the feedback law's
own strategy on the same window, and the same runs without an objective."""

from __future__ import annotations

from fractions import Fraction

import pytest

import mpc.tiers.reactive as reactive
from mpc.loop import Decision, window_problem
from mpc.strategy import fixed_rows, with_feedback
from mpc.tiers.base import Candidate
from scenarios.episode import run_episode
from scenarios.library import get_scenario
from synth.exact import certify_affine

OBJECTIVE = "abs(gap - 11) + 0.1*abs(a)"
OFF = {"gap0": "9.5", "ego_speed0": "21"}


def _platoon(**settings):
    return get_scenario("platoon").with_settings(
        {"plant": "model", "objective": OBJECTIVE, "budget": "30", **settings})


@pytest.fixture(scope="module")
def run():
    return run_episode(_platoon(steps="6", **OFF), 0, adversary="worst-case")


def _strategy(rec):
    data = rec.certificate.strategy
    return ([[Fraction(c) for c in row] for row in data["v"]],
            [[[Fraction(g) for g in r] for r in Kk] for Kk in data["K"]])


def test_every_step_plays_the_objective_best_strategy(run):
    assert [r.verdict for r in run.records] == [Decision.REACTIVE] * 6
    assert all(r.candidate == Candidate.OPTIMAL_STRATEGY for r in run.records), \
        [r.candidate for r in run.records]


def test_the_certificate_is_the_executed_move_and_exact(run):
    sc = run.scenario
    for k in (0, 3):
        rec = run.records[k]
        v, K = _strategy(rec)
        hp = len(rec.certificate.past_u)
        assert v[hp][0] == Fraction(float(run.u[k]))  # the applied float is certified
        problem = window_problem(sc.system(), sc.spec(), sc.horizon, sc.eps,
                                 rec.certificate.x_start, rec.certificate.past_u,
                                 rec.certificate.past_w)
        assumption = sc.spec().window_assumption(sc.system(), hp, sc.horizon)
        assert certify_affine(problem, v, K, assumption) == (True, True)


@pytest.mark.parametrize("gap0", ["10", "10.5"])
def test_cheaper_than_the_feedback_law_on_the_same_window(gap0):
    # 1 m and 0.5 m below the band's middle the feedback law's strategy wins the window (with
    # a margin: it is feasible for the LP), so the loop's choice must cost no more along the
    # nominal run; here it costs about half (it closes the gap faster)
    sc = _platoon(steps="1", gap0=gap0)
    rec = run_episode(sc, 0, adversary="worst-case").records[0]
    assert rec.candidate == Candidate.OPTIMAL_STRATEGY
    sysm, spec = sc.system(), sc.spec()
    x = [float(gap0), 20.0, 20.0]
    problem = window_problem(sysm, spec, sc.horizon, sc.eps, x)
    v0, K0 = fixed_rows(sysm, [], problem.horizon, [])
    fv, fK = with_feedback(sysm, spec.feedback, v0, K0, x, [])
    assert certify_affine(problem, fv, fK)[0]
    v, _ = _strategy(rec)
    cost = problem.objective.evaluate(problem, v)  # nominal w = 0: the inputs are v
    fcost = problem.objective.evaluate(problem, fv)
    assert cost < fcost, (float(cost), float(fcost))


def test_without_an_objective_the_feedback_law_decides_as_before():
    sc = get_scenario("platoon").with_settings({"plant": "model", "steps": "3",
                                                "budget": "30", "objective": ""})
    recs = run_episode(sc, 0, adversary="worst-case").records
    assert [r.candidate for r in recs] == [Candidate.FEEDBACK] + [Candidate.CONTINUED] * 2


def test_when_the_lp_finds_nothing_the_continuation_and_law_are_tried(monkeypatch):
    monkeypatch.setattr(reactive, "robust_affine", lambda *a, **k: None)
    recs = run_episode(_platoon(steps="3"), 0, adversary="worst-case").records
    assert [r.verdict for r in recs] == [Decision.REACTIVE] * 3
    assert recs[0].candidate == Candidate.FEEDBACK
    assert all(r.candidate == Candidate.CONTINUED for r in recs[1:])


def test_the_search_tier_optimizes_with_the_feedback_law_as_incumbent(monkeypatch):
    # the LP fast path off and the tiers before the search failing: the search tier runs
    # optimal eps-CEGIS (synth.solvers.affine, exact) with the continuation and the feedback
    # law as warm starts; its strategy costs no more than the feedback law's
    import synth.linear
    from mpc.tiers.base import Outcome
    from mpc.tiers.dominant import DominantTier
    from mpc.tiers.reactive import FeedbackTier

    monkeypatch.setattr(FeedbackTier, "run", lambda self, step: Outcome())
    monkeypatch.setattr(DominantTier, "run", lambda self, step: Outcome())
    monkeypatch.setattr(synth.linear, "robust_affine", lambda *a, **k: None)
    sc = _platoon(steps="1", gap0="10.5", horizon="4")
    rec = run_episode(sc, 0, adversary="worst-case").records[0]
    assert rec.verdict == Decision.REACTIVE and rec.candidate == Candidate.AFFINE, rec.tiers
    sysm, spec = sc.system(), sc.spec()
    x = [10.5, 20.0, 20.0]
    problem = window_problem(sysm, spec, sc.horizon, sc.eps, x)
    v0, K0 = fixed_rows(sysm, [], problem.horizon, [])
    fv, fK = with_feedback(sysm, spec.feedback, v0, K0, x, [])
    v, K = _strategy(rec)
    assert certify_affine(problem, v, K)[0]
    # strictly: the search found a cheaper strategy than its incumbent (1.72 against 1.82)
    assert problem.objective.evaluate(problem, v) < problem.objective.evaluate(problem, fv)
