"""The receding-horizon loop on its own (no simulator): windows, history, fallbacks.

Oracles: the linear model simulated by hand, exact Z3 verification of the executed window,
and analytic facts of the car-following game.
"""

from __future__ import annotations

import numpy as np
import pytest

from mpc.loop import RecedingHorizon, RHCConfig, Spec
from scenarios.library import get_scenario
from synth import SynthError, parse, verify_dominant
from synth.systems import Box, LinearSystem

SC = get_scenario("follow")


def _rhc(**cfg) -> RecedingHorizon:
    base = dict(horizon=5, eps=0.1, budget=2.0, max_calls=30)
    base.update(cfg)
    return RecedingHorizon(SC.system(), SC.spec(), RHCConfig(**base))


def test_window_fixes_the_executed_past():
    rhc = _rhc()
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
    assert p.horizon == 3 + 5  # the 3 executed steps, then H planned ones
    assert p.x0 == tuple(pytest.approx(v) for v in [30.0, 25.0, 25.0])
    for t, w in enumerate(ws):
        st = p.set_at("al", t)
        assert float(st.lo) == float(st.hi) == pytest.approx(w)
        assert float(p.set_at("a", t).lo) == pytest.approx(float(rhc.us[t][0]))
    assert p.set_at("al", 3) == Box(-6, 3)


def test_each_dominant_plan_is_consistent_with_the_past_and_verified():
    rhc = _rhc()
    sysm = SC.system()
    x = np.array([25.0, 25.0, 20.0])
    rhc.reset(x)
    for k in range(8):
        u, rec = rhc.act(x)
        if rec.verdict == "dominant":
            p = rhc.window_problem()
            hp = len(rhc.us) - rhc.anchor
            hp = min(hp, 5)
            past = np.array(rhc.us[len(rhc.us) - hp:]).reshape(hp, 1)
            full = np.vstack([past, rec.plan])
            assert verify_dominant(p, full.tolist())  # independent exact check
        x = sysm.A @ x + sysm.B @ u + sysm.C @ np.array([-6.0 if k > 2 else 0.0])
        rhc.observe(u, x)


def test_history_is_cut_when_the_model_does_not_explain_the_observation():
    rhc = _rhc()
    x = np.array([30.0, 25.0, 25.0])
    rhc.reset(x)
    u, _ = rhc.act(x)
    jumped = np.array([12.0, 25.0, 25.0])  # a cut-in: the gap jumps by 18 m
    rhc.observe(u, jumped)
    assert rhc.anchor == 1
    p = rhc.window_problem()
    assert p.horizon == 5 and p.x0 == tuple(pytest.approx(v) for v in jumped)


def test_budgets_give_a_fallback_not_a_stall():
    x = np.array([20.0, 25.0, 25.0])
    # a wall-clock budget too small for any oracle call: full braking, and the note says why
    rhc = _rhc(budget=1e-6)
    rhc.reset(x)
    u, rec = rhc.act(x)
    assert rec.verdict == "fallback" and "time budget" in rec.note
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
