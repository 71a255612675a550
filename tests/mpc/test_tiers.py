"""The loop's parts on their own: the tier order as data, the typed outcomes, the estimator,
the exact propagation of strategies.

Oracles: hand-computed dynamics, float simulation of the feedback law on sampled
disturbances, pickling and JSON round trips.
"""

from __future__ import annotations

import json
import pickle
from fractions import Fraction

import numpy as np
import pytest

from mpc.estimator import Estimator
from mpc.loop import Decision, RecedingHorizon, RHCConfig
from mpc.strategy import fixed_rows, with_feedback
from mpc.tiers.base import Candidate, Failed, Failure, Off
from mpc.tiers.dominant import DominantTier
from mpc.tiers.fallback import FallbackTier
from mpc.tiers.order import tier_order
from mpc.tiers.reactive import FeedbackTier, SearchTier
from mpc.tiers.shifted import ShiftedTier
from scenarios.library import get_scenario
from synth.solvers.base import UnknownSolverError
from synth.systems import LinearSystem, step_affine_exact, step_exact

PLATOON, FOLLOW = get_scenario("platoon"), get_scenario("follow")


def _kinds(spec, cfg):
    return [type(t) for t in tier_order(spec, cfg)]


def test_the_tier_order_is_built_from_the_spec_and_the_config():
    on, off = RHCConfig(), RHCConfig(reactive=False)
    # a spec with a feedback law tries its cheap reactive candidates first
    assert _kinds(PLATOON.spec(), on) == [FeedbackTier, DominantTier, SearchTier, ShiftedTier,
                                         FallbackTier]
    assert _kinds(FOLLOW.spec(), on) == [DominantTier, SearchTier, ShiftedTier, FallbackTier]
    assert _kinds(PLATOON.spec(), off) == [DominantTier, Off, ShiftedTier, FallbackTier]
    rhc = RecedingHorizon(FOLLOW.system(), FOLLOW.spec(), off)
    assert [t.decision for t in rhc.tiers] == [Decision.DOMINANT, Decision.REACTIVE,
                                               Decision.SHIFTED, Decision.FALLBACK]


def test_reactive_off_is_a_typed_failure_of_its_own():
    rhc = RecedingHorizon(PLATOON.system(), PLATOON.spec(), RHCConfig(reactive=False))
    x = np.array([11.0, 20.0, 20.0])
    rhc.reset(x)
    _, rec = rhc.act(x)
    off = [t for t in rec.tiers if t.failure == Failure.OFF]
    assert len(off) == 1 and off[0].tier == Decision.REACTIVE and off[0] == "reactive: off"


def test_an_unknown_method_is_a_typed_error_listing_the_known_ones():
    with pytest.raises(UnknownSolverError, match="eps-cegis, naive") as err:
        RHCConfig(method="magic")
    assert err.value.name == "magic" and "z3-direct" in err.value.known
    with pytest.raises(UnknownSolverError):  # affine strategies are not open-loop plans
        RHCConfig(method="affine")


def test_a_failure_is_typed_and_its_text_is_what_the_record_stores():
    f = Failed(Decision.REACTIVE, Failure.VACUOUS, "vacuous (why)", candidate=Candidate.FEEDBACK,
               label="the feedback law")
    assert f == "reactive (the feedback law): vacuous (why)" == f.to_json()
    assert (f.tier, f.failure, f.candidate) == (Decision.REACTIVE, Failure.VACUOUS,
                                                Candidate.FEEDBACK)
    assert json.loads(json.dumps({"tiers": [f]})) == {"tiers": [str(f)]}
    g = pickle.loads(pickle.dumps(f))  # records cross process boundaries in sweeps
    assert g == f and (g.tier, g.failure, g.candidate) == (f.tier, f.failure, f.candidate)
    assert Failure.TIME.clock_bound and Failure.GAVE_UP.clock_bound
    assert not Failure.CALLS.clock_bound and not Failure.REFUTED.clock_bound


def test_the_estimator_infers_clips_and_cuts():
    # x' = x + u + w, W = [-1, 1]
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    est = Estimator(sysm, {"u": [-1, 1], "w": [-1, 1]})
    est.reset([0.0])
    w, cut = est.observe([0.5], [0.25])  # w = 0.25 - 0 - 0.5
    assert w == pytest.approx([-0.25]) and not cut
    w, cut = est.observe([0.0], [3.25])  # w = 3 is outside W: clipped to 1, unexplained
    assert w == pytest.approx([1.0]) and cut and est.anchor == 2
    assert est.window(5).hp == 0 and est.window(5).x_start == pytest.approx([3.25])


def test_the_exact_step_is_the_model():
    sysm = PLATOON.system()
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, u, w = rng.uniform(-20, 20, 3), rng.uniform(-3, 3, 1), rng.uniform(-2, 2, 1)
        want = sysm.A @ x + sysm.B @ u + sysm.C @ w + sysm.c
        assert [float(v) for v in step_exact(sysm, x, u, w)] == pytest.approx(want, abs=1e-12)
    # affine in a variable: x' = x + z0 for x' = x + u + w with u = 0, w = z0
    one = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    nxt = step_affine_exact(one, [(Fraction(2), {})], [(Fraction(0), {})],
                            [(Fraction(0), {0: Fraction(1)})])
    assert nxt == [(Fraction(2), {0: Fraction(1)})]


def test_the_feedback_strategy_plays_the_feedback_law_on_every_trajectory():
    # with_feedback writes u_t = F x_t + f as an affine function of the disturbances; played
    # against sampled disturbances it must give the law's input on the simulated state
    sysm, spec = PLATOON.system(), PLATOON.spec()
    (F,), (f,) = spec.feedback
    F, f = np.array([float(c) for c in F]), float(f)
    H, x0 = 6, np.array([11.0, 20.0, 21.0])
    v, K = with_feedback(sysm, spec.feedback, *fixed_rows(sysm, [], H, []), x0, [])
    rng = np.random.default_rng(0)
    for _ in range(10):
        ws = rng.uniform(-2, 2, (H, 1))
        x = x0.copy()
        for t in range(H):
            u = float(v[t][0]) + sum(float(g) * ws[j, 0] for j, g in enumerate(K[t][0]))
            assert u == pytest.approx(F @ x + f, abs=1e-9)
            x = sysm.A @ x + sysm.B @ [u] + sysm.C @ ws[t] + sysm.c
