"""The receding-horizon loop on its own (no simulator): windows, history, fallbacks.

Oracles: the linear model simulated by hand, exact Z3 verification of the executed window,
and analytic facts of the car-following game.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from mpc.loop import Decision, RecedingHorizon, RHCConfig, Spec
from mpc.tiers.base import Candidate, Failure
from scenarios.library import get_scenario
from synth import SynthError, parse, verify_dominant
from synth.results import GameKind, SolveOptions, SynthResult
from synth.solvers import registry
from synth.solvers.base import Solver
from synth.systems import Box, LinearSystem

SC = get_scenario("follow")


def _rhc(**cfg) -> RecedingHorizon:
    base = dict(horizon=5, eps=0.1, budget=2.0, max_calls=30)
    base.update(cfg)
    return RecedingHorizon(SC.system(), SC.spec(), RHCConfig(**base))


def test_window_fixes_the_executed_past():
    rhc = _rhc(history=5)
    sysm = SC.system()
    x = np.array([30.0, 25.0, 25.0])
    rhc.reset(x)
    ws = [-1.0, 2.0, -3.0]
    for w in ws:
        u, _ = rhc.act(x)
        x = sysm.A @ x + sysm.B @ u + sysm.C @ np.array([w])
        inferred = rhc.observe(u, x)
        assert inferred == pytest.approx([w], abs=1e-9)  # C w = x' - A x - B u, exactly
    p = rhc.window_problem()
    M = SC.spec().lookahead(sysm)
    assert M == SC.tail_steps
    assert p.horizon == 3 + 5 + M  # the 3 executed steps, H planned ones, the braking tail
    for t in range(3 + 5, 3 + 5 + M):
        assert p.set_at("a", t) == Box(-6, -6)  # the tail's input is fixed
    assert p.x0 == tuple(pytest.approx(v) for v in [30.0, 25.0, 25.0])
    for t, w in enumerate(ws):
        st = p.set_at("al", t)
        assert float(st.lo) == float(st.hi) == pytest.approx(w)
        assert float(p.set_at("a", t).lo) == pytest.approx(float(rhc.estimator.us[t][0]))
    assert p.set_at("al", 3) == Box(-6, 3)


@pytest.mark.parametrize("history", [None, 5])
def test_each_certified_step_executes_exactly_what_was_verified(history):
    rhc = _rhc(history=history)
    sysm = SC.system()
    x = np.array([25.0, 25.0, 20.0])
    rhc.reset(x)
    for k in range(8):
        p = rhc.window_problem()
        u, rec = rhc.act(x)
        assert rec.verdict == "dominant"
        cert = rec.certificate
        hp = len(cert.past_u)
        # the applied float is the certificate's first planned input, exactly
        assert Fraction(float(u[0])) == cert.controls[hp][0]
        assert [tuple(Fraction(v) for v in r) for r in cert.past_u] == list(cert.controls[:hp])
        # the search's own checker (a different encoding) agrees
        assert verify_dominant(p, [list(r) for r in cert.controls])
        x = sysm.A @ x + sysm.B @ u + sysm.C @ np.array([-6.0 if k > 2 else 0.0])
        rhc.observe(u, x)


@pytest.mark.parametrize("history", [None, 5])
def test_float_noise_in_the_past_never_makes_a_window_vacuous(history):
    # The reproduction: a stopped lead whose inferred past speed is -3e-14 made the
    # assumption G(vl >= 0) false on the fixed past, and full throttle "verified".
    rhc = _rhc(history=history, horizon=10)
    sysm = SC.system()
    x = np.array([12.0, 8.0, 0.0])
    rhc.reset(x)
    u, _ = rhc.act(x)
    x1 = sysm.A @ x + sysm.B @ u + sysm.c
    x1[0] -= 1e-13
    x1[2] = 0.0
    w = rhc.observe(u, x1)
    assert w[0] < 0  # the float noise is there: the model's past lead speed is negative
    p = rhc.window_problem()
    hp = rhc.window().hp
    M = SC.spec().lookahead(sysm)
    throttle = [[u[0]]] * hp + [[3.0]] * 10 + [[-6.0]] * M
    assert not verify_dominant(p, throttle)
    u2, rec = rhc.act(x1)
    assert rec.verdict == "dominant" and u2[0] < 0  # it brakes, with a certificate
    assert rec.certificate.assumption_satisfiable is True


def test_assumption_is_hoisted_over_future_instances_only():
    spec, sysm = SC.spec(), SC.system()
    for hp in (0, 1, 4):
        a = spec.window_assumption(sysm, hp, 5)
        # vl is a state: the instance at hp (the current state) is data, hp + 1 the first
        # one the lead still chooses
        assert (a.a, a.b) == (hp + 1, hp + 5 + spec.lookahead(sysm))


def test_a_vacuous_window_is_never_certified():
    # the assumption z >= 100 (z moved by the environment alone) cannot hold at step 1 from
    # z = 0 with |w| <= 1: every plan "wins" the implication, and the loop must refuse to
    # count that as a certificate
    sysm = LinearSystem([[1, 0], [0, 1]], [[1], [0]], [[1], [1]], states=["x", "z"],
                        inputs=["u"], disturbances=["w"])
    spec = Spec(guarantee=parse("x <= 1 & x >= -1"), assume=parse("z >= 100"),
                bounds={"u": [-1, 1], "w": [-1, 1]}, safe_action=lambda x: np.array([0.0]))
    rhc = RecedingHorizon(sysm, spec, RHCConfig(horizon=2, eps=0.05, budget=2.0,
                                                assume_width=0))
    rhc.reset(np.array([0.0, 0.0]))
    u, rec = rhc.act(np.array([0.0, 0.0]))
    assert rec.verdict == "fallback" and rec.certificate is None
    assert rec.candidate == Candidate.SAFE_ACTION
    assert any(t.failure == Failure.VACUOUS for t in rec.tiers), rec.tiers


class _Answers(Solver):
    """A method that answers every window with one fixed result (registered for a test)."""

    name, games, options_type = "fixed-answer", (GameKind.DOMINANT,), SolveOptions

    def __init__(self, result: SynthResult):
        self.result = result

    def solve(self, problem, game, eps=None, *, timeout_s=None, options=None, seed=0):
        return self.result

    def options_from(self, offer):
        return SolveOptions()


def test_a_float_that_fails_the_exact_check_is_not_executed_as_certified():
    # x' = x + u, w = 0: the only plan keeping x = 5/6 at step 1 starts with u = 5/6. A
    # synthesizer returning that exact rational is right, but the loop executes a float, and
    # 0.8333333333333334 does not keep x = 5/6: the step must not count as certified.
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    spec = Spec(guarantee=parse("x <= 5/6 & x >= 0"), terminal=parse("x >= 5/6"),
                bounds={"u": [-1, 1], "w": [0, 0]}, safe_action=lambda x: np.array([0.0]))
    exact = SynthResult(verdict="dominant", method="fixed-answer", game="dominant",
                        controls=np.array([[5 / 6]]), controls_exact=((Fraction(5, 6),),))
    registry.register(_Answers(exact))  # a new method is one registration
    try:
        rhc = RecedingHorizon(sysm, spec, RHCConfig(horizon=1, eps=0.05, budget=5.0,
                                                    method="fixed-answer"))
        rhc.reset(np.array([0.0]))
        assert verify_dominant(rhc.window_problem(), [[Fraction(5, 6)]])  # the rational wins
        u, rec = rhc.act(np.array([0.0]))
    finally:
        registry.unregister("fixed-answer")
    assert rec.verdict == "fallback" and rec.certificate is None
    first = rec.tiers[0]
    assert (first.tier, first.failure) == (Decision.DOMINANT, Failure.NOT_CERTIFIED), rec.tiers
    assert str(first) == "dominant: the executed float (7505999378950827/9007199254740992) " \
        "fails the exact check"


def test_the_shifted_plan_with_the_safe_maneuver_appended_is_certified():
    # The recursive-feasibility claim of mpc.loop, step by step in a model-exact world: after
    # every certified step, the previous plan shifted with the safe action appended verifies
    # for the next window, whatever the lead did (within its bounds, never reversing).
    # The second start brakes to a stop inside the plans: the stopping inputs leave a creep
    # speed of 1e-9 v, which a float nominal prediction (error 1e-16) would turn negative.
    sysm = SC.system()
    rng = np.random.default_rng(5)
    for H, x0 in ((3, [20.0, 25.0, 22.0]), (8, [20.0, 25.0, 22.0]), (8, [9.0, 2.5, 0.0]),
                  (20, [30.0, 22.7, 25.0])):
        rhc = _rhc(horizon=H)
        x = np.array(x0)
        rhc.reset(x)
        for _ in range(12):
            u, rec = rhc.act(x)
            assert rec.certificate is not None, rec.tiers
            w = max(float(rng.choice([-6.0, 3.0, rng.uniform(-6, 3)])), -x[2] / SC.period)
            x = sysm.A @ x + sysm.B @ u + sysm.C @ np.array([w])
            x[2] = max(x[2], 0.0)
            rhc.observe(u, x)
            shifted, _ = rhc.shifted_plan(x)
            M = SC.spec().lookahead(sysm)
            controls = [list(r) for r in shifted] + [[-6]] * M
            assert verify_dominant(rhc.window_problem(), controls), (H, x)


def test_history_is_cut_when_the_model_does_not_explain_the_observation():
    rhc = _rhc(history=5)
    x = np.array([30.0, 25.0, 25.0])
    rhc.reset(x)
    u, _ = rhc.act(x)
    jumped = np.array([12.0, 25.0, 25.0])  # a cut-in: the gap jumps by 18 m
    rhc.observe(u, jumped)
    assert rhc.estimator.anchor == 1
    p = rhc.window_problem()
    assert p.horizon == 5 + SC.tail_steps and p.x0 == tuple(pytest.approx(v) for v in jumped)


def test_budgets_give_a_fallback_not_a_stall():
    x = np.array([20.0, 25.0, 25.0])
    # a wall-clock budget too small for any oracle call: full braking, and the note says why
    rhc = _rhc(budget=1e-6)
    rhc.reset(x)
    u, rec = rhc.act(x)
    assert rec.verdict == "fallback" and "time budget" in rec.note
    assert rec.clock_bound  # the run says its outcome depended on the machine
    assert [(t.tier, t.failure) for t in rec.tiers] == [
        (Decision.DOMINANT, Failure.TIME), (Decision.REACTIVE, Failure.TIME),
        (Decision.SHIFTED, Failure.NOTHING)]
    assert rec.note == "; ".join(rec.tiers)  # the human text: each failure's own words
    assert rec.tiers[1] == "reactive: no time left"
    assert u[0] == pytest.approx(-6.0)
    # the deterministic budget: never more oracle calls than allowed
    for calls in (1, 2, 3):
        rhc = _rhc(max_calls=calls)
        rhc.reset(x)
        u, rec = rhc.act(x)
        assert rec.oracle_calls <= calls + 1  # + the shifted-plan check of a fallback step


def test_config_errors():
    with pytest.raises(SynthError, match="horizon"):
        RHCConfig(horizon=0)
    with pytest.raises(SynthError, match="eps"):
        RHCConfig(eps=0)
    with pytest.raises(SynthError, match="budget"):
        RHCConfig(budget=-1)
    with pytest.raises(SynthError, match="unknown method"):
        RHCConfig(method="magic")


def test_integrator_keeps_a_state_invariant():
    # x' = x + u + w, |u| <= 1, |w| <= 0.5: keep |x| <= 1 forever; the loop must hold it
    # against the worst disturbance (push away from 0), which needs u = -sign(x) * something.
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    spec = Spec(guarantee=parse("x <= 1 & x >= -1"), bounds={"u": [-1, 1], "w": [-0.5, 0.5]},
                safe_action=lambda x: np.array([-np.clip(x[0], -1, 1)]))
    rhc = RecedingHorizon(sysm, spec, RHCConfig(horizon=3, eps=0.05, budget=2.0))
    x = np.array([0.9])
    rhc.reset(x)
    for k in range(10):
        u, rec = rhc.act(x)
        w = 0.5 if x[0] >= 0 else -0.5
        x = x + u + w
        rhc.observe(u, x)
        assert -1 - 1e-9 <= x[0] <= 1 + 1e-9, (k, x, rec)
