"""Meaningful certificates (issue 19): a window whose assumption admits only a sliver of
disturbances is not counted as certified, each certified step records whether the executed
disturbance was admitted, and assumptions over the ego's own signals are refused.

Oracles: the admitted set of a one-step window written out by hand (an interval whose width
is exact arithmetic), the Chebyshev radius of the admitted polytope by an LP (HiGHS) for
two-step windows, the recorded run (its lead speeds, exact), and ``rhsim audit``.
"""

from __future__ import annotations

import json
import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc.config import ASSUME_WIDTH
from mpc.loop import RecedingHorizon, RHCConfig, Spec
from mpc.records import Failure
from scripts.cli import main
from synth import parse
from synth.admitted import admits_ball, admits_prefix, check_env_only, env_states, tighten
from synth.errors import ProblemError
from synth.problem import Problem
from synth.reference import robustness_exact, satisfied_naive
from synth.systems import LinearSystem

LEAD = LinearSystem([[1]], [[0]], [["1/5"]], states=["vl"], inputs=["a"], disturbances=["al"])


def _window(vl0, H: int, lo=-2, hi=2) -> Problem:
    return Problem(system=LEAD, x0=[vl0], bounds={"a": [-1, 1], "al": [lo, hi]},
                   formula=f"G[1,{H}](vl <= 30)", horizon=H, eps=0.1)


# ------------------------------------------------------------------- the one-step interval


@settings(max_examples=60, deadline=None)
@given(vl0=st.fractions(Fraction(2980, 100), Fraction(3045, 100), max_denominator=10**7),
       r=st.sampled_from([Fraction(1, 10**6), Fraction(1, 1000), Fraction(1, 10), Fraction(1)]))
def test_one_step_ball_is_the_intervals_width(vl0, r):
    # vl_1 = vl0 + al/5 <= 30 with al in [-2, 2]: the admitted al form [-2, min(2, 5 (30 -
    # vl0))], width 5 (30 - vl0) + 2 capped at 4. One instance, so the ball test is exact.
    phi = parse("G[1,1](vl <= 30)")
    hi = min(Fraction(2), 5 * (30 - vl0))
    width = hi + 2
    got = admits_ball(_window(vl0, 1), phi, r)
    assert got == (width >= 2 * r), (vl0, r, width)


def test_the_issues_sliver_is_not_a_ball_but_is_satisfiable():
    # the issue's step 26: vl = 30.399999999999963, admitted al in [-2, -1.99999999999982]
    vl = Fraction(30.399999999999963)
    phi = parse("G[1,1](vl <= 30)")
    p = _window(vl, 1)
    width = 5 * (30 - vl) + 2
    assert 0 < width < Fraction(2, 10**12)
    assert admits_prefix(p, phi, {})  # not vacuous ...
    assert not admits_ball(p, phi, Fraction(1, 10**12))  # ... but a sliver
    assert not admits_ball(p, phi, Fraction(repr(ASSUME_WIDTH)))


# ------------------------------------------------------------------- two steps, by LP


def _chebyshev(vl0: float, lo: float, hi: float) -> float:
    """max r: the box [c - r, c + r]^2 lies in {al in [lo, hi]^2, vl0 + (al0)/5 <= 30,
    vl0 + (al0 + al1)/5 <= 30} (an LP in (c0, c1, r))."""
    import highspy

    h = highspy.Highs()
    h.setOptionValue("output_flag", False)
    inf = highspy.kHighsInf
    for _ in range(2):
        h.addVar(-inf, inf)
    h.addVar(0, inf)
    h.changeColCost(2, -1.0)
    s = 5 * (30 - vl0)
    for idx, val, ub in (([0, 2], [1.0, 1.0], s), ([0, 1, 2], [1.0, 1.0, 2.0], s),
                         ([0, 2], [1.0, 1.0], hi), ([1, 2], [1.0, 1.0], hi),
                         ([0, 2], [1.0, -1.0], inf), ([1, 2], [1.0, -1.0], inf)):
        h.addRow(-inf, ub, len(idx), np.array(idx, np.int32), np.array(val))
    # the lower bounds: c - r >= lo
    h.addRow(lo, inf, 2, np.array([0, 2], np.int32), np.array([1.0, -1.0]))
    h.addRow(lo, inf, 2, np.array([1, 2], np.int32), np.array([1.0, -1.0]))
    h.run()
    if h.getModelStatus() != highspy.HighsModelStatus.kOptimal:
        return -math.inf
    return float(h.getSolution().col_value[2])


@settings(max_examples=40, deadline=None)
@given(vl0=st.floats(29.0, 30.6), r=st.sampled_from([1e-6, 1e-3, 0.05, 0.3, 1.0]))
def test_a_ball_found_is_a_ball(vl0, r):
    # soundness against the LP's Chebyshev radius R: True only when the inscribed box's
    # half-width is at least r (up to the LP's float tolerance)
    phi = parse("G[1,2](vl <= 30)")
    got = admits_ball(_window(vl0, 2), phi, Fraction(repr(r)))
    R = _chebyshev(vl0, -2.0, 2.0)
    if got:
        assert R >= r - 1e-9, (vl0, r, R)
    # and complete up to its Lipschitz factor: every instance is tightened by L r = 2 r / 5
    # (vl_2 moves by (al0 + al1)/5), which a centre of the LP's box of radius R >= 2 r meets
    if R >= 2 * r + 1e-7:
        assert got, (vl0, r, R)


def test_tighten_is_robustness_at_least_delta():
    # the oracle: the exact robustness by the definitions against the Boolean semantics of
    # the tightened formula, at thresholds on both sides of and at the robustness itself
    tr = {"x": [Fraction(3), Fraction(1)], "y": [Fraction(0), Fraction(2)]}
    for text in ("x >= 2", "x > 2", "!(x <= 2.5)", "x >= 2 -> y >= 1", "F[0,1](y >= 1)",
                 "(x >= 2) U[0,1] (y >= 1)", "G[0,1](x >= 0.5 | y <= 0)", "!(x > 2 & y < 1)"):
        phi = parse(text)
        rho = robustness_exact(phi, tr, 0)
        for d in (Fraction(-1), Fraction(0), Fraction(1, 2), Fraction(1), Fraction(3), rho):
            assert satisfied_naive(tighten(phi, d), tr, 0) == (rho >= d), (text, d, rho)
            assert satisfied_naive(tighten(phi, d, strict=True), tr, 0) == (rho > d), \
                (text, d, rho)


# ------------------------------------------------------------------- the ego's own signals


def test_env_states_and_the_refusal():
    car = LinearSystem([[1, -0.2, 0.2], [0, 1, 0], [0, 0, 1]], [[-0.0133], [0.2], [0]],
                       [[0.0133], [0], [0.2]], states=("gap", "v", "vl"), inputs=("a",),
                       disturbances=("al",))
    assert env_states(car) == ("vl",)
    check_env_only(parse("vl >= 0 & G[0,2](al >= -1)"), car)
    for text, name in (("gap >= 0", "gap"), ("v <= 40 -> vl >= 0", "v"), ("a <= 1", "a")):
        with pytest.raises(ProblemError, match=rf"\[assume\].*reads '{name}'"):
            check_env_only(parse(text), car)
    spec = Spec(guarantee=parse("gap >= 1"), assume=parse("gap >= 0"),
                bounds={"a": [-1, 1], "al": [-1, 1]}, safe_action=lambda x: np.array([-1.0]))
    with pytest.raises(ProblemError, match="reads 'gap'"):
        RecedingHorizon(car, spec, RHCConfig(horizon=2))


def test_cli_refuses_an_assumption_over_the_ego(capsys):
    assert main(["run", "follow", "--steps", "2", "--set", "assume=v >= 0", "--quiet",
                 "--out", "/nonexistent/never"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[assume]" in err[0] and "'v'" in err[0]


# ------------------------------------------------------------------- the issue's run


class Accelerating:
    """A lead that keeps accelerating at +2 m/s^2 (past the platoon's vl_max = 30)."""

    def reset(self, seed):
        pass

    def __call__(self, k, obs, plan):
        return 2.0


def test_platoon_behind_an_accelerating_lead(tmp_path, monkeypatch):
    # the issue's steps 25 and 26, from the states that run recorded: at vl =
    # 29.999999999999964 the lead may still brake into the band (a wide admitted set): the
    # step is certified, then the lead plays +2, which its assumption did not admit; at vl =
    # 30.399999999999963 only a sliver 1.8e-13 wide is admitted: nearly vacuous, fallback
    import sys
    import types

    mod = types.ModuleType("accel_lead_19")
    mod.Accelerating = Accelerating
    monkeypatch.setitem(sys.modules, "accel_lead_19", mod)
    out = tmp_path / "run"
    args = ["run", "platoon", "--steps", "3", "--adversary", "accel_lead_19:Accelerating",
            "--set", "lead_speed0=29.999999999999964", "--set", "ego_speed0=29.999976238723114",
            "--set", "gap0=11.239987327319", "--set", "budget=10", "--out", str(out), "--quiet"]
    assert main(args) == 0
    recs = [json.loads(x) for x in (out / "certificates.jsonl").read_text().splitlines()]
    rows = (out / "trajectory.csv").read_text().splitlines()[1:]
    vl = [Fraction(float(r.split(",")[4])) for r in rows]
    # the oracle: the one-step admitted interval of al, [-2, 5 (30 - vl)], by hand
    width = [min(Fraction(2), 5 * (30 - v)) + 2 for v in vl]
    assert width[0] > 1 and 0 < width[1] < Fraction(1, 10**12), width
    assert recs[0]["verdict"] == "reactive" and recs[0]["assumption_held"] is False
    assert recs[1]["verdict"] == "fallback" and recs[1]["certificate"] is None
    assert recs[1]["assumption_held"] is None
    assert all("nearly vacuous" in t for t in recs[1]["tiers"]), recs[1]["tiers"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["assumption_broken_steps"] == [0]
    from scripts.audit import audit_run

    report = audit_run(out)
    assert report.ok, report.failures
    assert any("certified step(s) 0" in c for c in report.coverage), report.coverage


def test_the_narrow_failure_is_typed():
    # a window admitting a sliver: the loop's record carries Failure.NARROW for every tier
    # before the fallback (the oracle: the interval width, by hand, 1e-13 < 2e-6)
    sysm = LinearSystem([[1, 0], [0, 1]], [[1], [0]], [[0], ["1/5"]], states=["x", "vl"],
                        inputs=["u"], disturbances=["al"])
    spec = Spec(guarantee=parse("x <= 5 & x >= -5"), assume=parse("vl <= 30"),
                bounds={"u": [-1, 1], "al": [-2, 2]}, safe_action=lambda x: np.array([0.0]))
    rhc = RecedingHorizon(sysm, spec, RHCConfig(horizon=2, eps=0.05, budget=2.0))
    x = np.array([0.0, 30.399999999999963])
    rhc.reset(x)
    _, rec = rhc.act(x)
    assert rec.verdict == "fallback"
    assert rec.tiers and all(t.failure == Failure.NARROW for t in rec.tiers), rec.tiers
    # with the width check off (0), the sliver is satisfiable and the step is certified
    rhc = RecedingHorizon(sysm, spec, RHCConfig(horizon=2, eps=0.05, budget=2.0,
                                                assume_width=0))
    rhc.reset(x)
    _, rec = rhc.act(x)
    assert rec.verdict != "fallback" and rec.certificate.assumption_satisfiable
    rhc.observe(rec.u, np.array([float(rec.u[0]), 30.399999999999963 + 0.4]))
    assert rec.assumption_held is False


def test_assume_width_is_checked():
    for bad in (-1.0, math.nan, math.inf, 2.0, "1e-6", True):
        with pytest.raises(ValueError, match="assume_width"):
            RHCConfig(assume_width=bad)
    assert RHCConfig().assume_width == ASSUME_WIDTH == 1e-6


def test_admission_tolerates_the_estimators_noise_only():
    # a stopped lead (vl = 0) under G[1,2](vl >= 0): al_0 = -1e-13 (what float noise in the
    # inferred disturbance looks like) breaks vl_1 >= 0 by 2e-14 exactly, but lies within
    # ADMIT_TOL of the admitted al_0 = 0; al_0 = -1e-6 is a real reversal
    from mpc.config import ADMIT_TOL

    p = Problem(system=LEAD, x0=[0], bounds={"a": [-1, 1], "al": [-2, 2]},
                formula="G[1,2](vl >= 0)", horizon=2, eps=0.1)
    phi = parse("G[1,2](vl >= 0)")
    tol = Fraction(repr(ADMIT_TOL))
    noise, reversal = Fraction(-1e-13), Fraction(-1, 10**6)
    assert not admits_prefix(p, phi, {("al", 0): noise})
    assert admits_prefix(p, phi, {("al", 0): noise}, tol=tol)
    assert not admits_prefix(p, phi, {("al", 0): reversal}, tol=tol)
    assert admits_prefix(p, phi, {("al", 0): Fraction(1)}, tol=tol)
    assert not admits_prefix(p, phi, {("al", 0): Fraction(3)}, tol=tol)  # outside W


@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_the_environments_sub_run_is_the_runs(data):
    # the witnesses simulate only the states no input moves (synth.admitted._exact_trace):
    # on random systems with such states, their values equal the whole run's exactly
    from synth.admitted import _exact_trace
    from synth.arena import exact_trace

    num = st.integers(-3, 3).map(lambda k: Fraction(k, 2))
    n_e, n_o = data.draw(st.integers(1, 2)), data.draw(st.integers(1, 2))
    # env states read only env states; the others read anything and get the input
    A = [[data.draw(num) for _ in range(n_e)] + [Fraction(0)] * n_o for _ in range(n_e)] + \
        [[data.draw(num) for _ in range(n_e + n_o)] for _ in range(n_o)]
    B = [[Fraction(0)]] * n_e + [[data.draw(num.filter(bool))] for _ in range(n_o)]
    C = [[data.draw(num)] for _ in range(n_e + n_o)]
    names = [f"e{i}" for i in range(n_e)] + [f"o{i}" for i in range(n_o)]
    sysm = LinearSystem(A, B, C, states=names, inputs=["u"], disturbances=["w"])
    assert set(env_states(sysm)) <= set(names[:n_e])
    H = 4
    p = Problem(system=sysm, x0=[data.draw(num) for _ in names], bounds={"u": [-1, 1],
                "w": [-1, 1]}, formula="x >= 0".replace("x", names[0]), horizon=H, eps=0.1)
    u = [[data.draw(num)] for _ in range(H)]
    w = [[data.draw(num)] for _ in range(H)]
    only = frozenset([*env_states(sysm), "w"])
    sub = _exact_trace(p, u, w, only)
    full = exact_trace(sysm, list(p.x0), u, w)
    for n in only:
        assert sub[n] == full[n], n
