"""The loop's reactive tier and the platoon scenario that needs it.

Oracles: Z3 deciding the terminal set's invariance directly (not the vertex argument of
``Scenario.band_invariant``), the exact checks of ``synth.exact`` on the recorded strategies,
the same runs with the tier off, and tampered certificates that the audit must reject.
"""

from __future__ import annotations

import json
import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import z3

from mpc.loop import Decision
from mpc.tiers.base import Candidate
from scenarios.episode import run_episode
from scenarios.library import get_scenario
from scripts.audit import audit_run
from scripts.cli import main
from synth.robustness import robustness

# the reactive tier without an objective: the feedback law and the affine search decide
# (the bundled objective's objective-best strategies: tests/mpc/test_reactive_objective.py)
PLATOON = get_scenario("platoon").with_settings({"objective": ""})


def _invariance_counterexample(sc, scale: Fraction = Fraction(1)):
    """Z3: a state in the terminal set (``zeta`` scaled) and a lead acceleration in W whose
    successor under the feedback law leaves the set, breaks the guarantee, or needs an input
    outside U; ``None`` when there is none (the set is robustly invariant)."""
    M, zeta = sc.band_invariant()
    zeta = [z * scale for z in zeta]
    sysm, spec = sc.system(), sc.spec()
    (F,), (f,) = spec.feedback
    gap, v, vl, al = z3.Reals("gap v vl al")
    mid = (Fraction(sc.d_safe) + Fraction(sc.d_max)) / 2

    def inside(g, ve, vle):
        e, r = g - mid, vle - ve
        return z3.And(*[z3.And(m[0] * e + m[1] * r <= z, m[0] * e + m[1] * r >= -z)
                        for m, z in zip(M, zeta, strict=True)])

    a = F[0] * gap + F[1] * v + F[2] * vl + f
    A, B, C = sysm.A_exact, sysm.B_exact, sysm.C_exact
    x = (gap, v, vl)
    nxt = [sum(A[r][q] * x[q] for q in range(3)) + B[r][0] * a + C[r][0] * al for r in range(3)]
    s = z3.Solver()
    s.add(inside(gap, v, vl), al >= sc.al_min, al <= sc.al_max,
          vl >= sc.vl_min, vl <= sc.vl_max, nxt[2] >= sc.vl_min, nxt[2] <= sc.vl_max)
    bad = z3.Or(z3.Not(inside(*nxt)), a < sc.a_min, a > sc.a_max,
                nxt[0] < sc.d_safe, nxt[0] > sc.d_max, nxt[1] < 0, nxt[1] > sc.v_max)
    s.add(bad)
    return s.model() if s.check() == z3.sat else None


def test_the_platoon_terminal_set_is_invariant_under_the_feedback_law():
    # the premise of mpc.loop's recursive-feasibility claim for the reactive tier
    assert _invariance_counterexample(PLATOON) is None
    # the check can fail: half the set is not invariant (the lead's pushes leave it)
    assert _invariance_counterexample(PLATOON, Fraction(1, 2)) is not None


def test_the_terminal_formula_is_the_invariant_set():
    M, zeta = PLATOON.band_invariant()
    phi = PLATOON.spec().terminal
    mid = (PLATOON.d_safe + PLATOON.d_max) / 2
    rng = np.random.default_rng(0)
    for _ in range(300):
        gap, v = rng.uniform(PLATOON.d_safe - 1, PLATOON.d_max + 1), rng.uniform(15, 25)
        vl = v + rng.uniform(-2, 2)
        e, r = gap - mid, vl - v
        inside = all(abs(float(m[0]) * e + float(m[1]) * r) <= float(z)
                     for m, z in zip(M, zeta, strict=True))
        rho = robustness(phi, {"gap": np.array([gap]), "v": np.array([v]),
                               "vl": np.array([vl])}, 0)
        if abs(rho) > 1e-9:
            assert (rho > 0) == inside


@pytest.mark.parametrize("settings, key, match", [
    ({"d_max": "10", "gap0": "9"}, "d_max", "too narrow"),
    ({"al_min": "-3", "al_max": "3"}, "a_max", "outside \\[a_min, a_max\\]"),
    ({"gap0": "20"}, "gap0", "in the band"),
    ({"lead_speed0": "35"}, "lead_speed0", "vl_min, vl_max"),
    ({"vl_min": "35"}, "vl_min", "must be < vl_max"),
    ({"d_max": "7"}, "d_max", "must be 0"),
])
def test_platoon_settings_that_cannot_work_are_refused(settings, key, match):
    from synth import ProblemError

    with pytest.raises(ProblemError, match=match) as err:
        get_scenario("platoon").with_settings(settings)
    assert err.value.key == key


def test_platoon_runs_are_deterministic_per_seed():
    sc = PLATOON.with_settings({"plant": "model", "steps": "10"})
    a, b = (run_episode(sc, 2, adversary="random") for _ in range(2))
    assert np.array_equal(a.u, b.u) and np.array_equal(a.states, b.states)
    assert [r.certificate.strategy for r in a.records] == \
        [r.certificate.strategy for r in b.records]
    assert not a.clock_bound_steps


@pytest.fixture(scope="module")
def runs():
    sc = PLATOON.with_settings({"plant": "model", "steps": "25"})
    return {on: run_episode(sc.with_settings({"reactive": str(on)}), 1, adversary="random")
            for on in (True, False)}


def test_reactive_off_makes_platoon_worse(runs):
    on, off = (runs[b].summary() for b in (True, False))
    assert on["verdicts"]["fallback"] == 0 and on["verdicts"]["reactive"] == 25
    assert off["verdicts"]["fallback"] > on["verdicts"]["fallback"]
    # no open-loop plan keeps the band over H = 10 against the lead's choices
    assert off["verdicts"]["dominant"] == 0 and off["verdicts"]["shifted"] == 0
    assert on["robustness"] >= 0


def test_a_certified_reactive_step_makes_the_next_one_certifiable(runs):
    # mpc.loop's claim for the reactive tier, in the model-exact world: after the first
    # step every step is the last strategy continued, one exact check
    won = [r.candidate for r in runs[True].records]
    assert won[0] in (Candidate.FEEDBACK, Candidate.AFFINE)  # no strategy to continue yet
    assert all(c == Candidate.CONTINUED for c in won[1:]), won
    assert runs[True].records[1].note == "continued the last strategy"  # the human text


def test_every_reactive_certificate_is_the_executed_move_and_exact(runs):
    from mpc.loop import window_problem
    from synth.exact import certify_affine

    res = runs[True]
    sc, k = res.scenario, 7
    rec = res.records[k]
    assert rec.verdict == Decision.REACTIVE and rec.certificate.controls is None
    data = rec.certificate.strategy
    v = [[Fraction(c) for c in row] for row in data["v"]]
    K = [[[Fraction(g) for g in r] for r in Kk] for Kk in data["K"]]
    assert v[0][0] == Fraction(float(res.u[k])) and not any(K[0][0])  # the applied float
    problem = window_problem(sc.system(), sc.spec(), sc.horizon, sc.eps, res.states[k])
    assumption = sc.spec().window_assumption(sc.system(), 0, sc.horizon)
    assert certify_affine(problem, v, K, assumption) == (True, True)
    # a strategy whose later gain is wrong is refuted by the same check
    K[3][0][1] += 5
    assert certify_affine(problem, v, K, assumption)[0] is False


def test_the_synthesizer_certifies_a_start_the_feedback_law_cannot():
    # off the band's middle and closing at 2 m/s, the feedback law alone breaks the window;
    # solve_affine finds a strategy that keeps it
    sc = PLATOON.with_settings({"plant": "model", "steps": "1", "gap0": "12.5",
                                "ego_speed0": "22", "budget": "30"})  # slack for a loaded machine
    rec = run_episode(sc, 0, adversary="worst-case").records[0]
    assert rec.verdict == Decision.REACTIVE, rec.tiers
    assert rec.candidate == Candidate.AFFINE, rec.candidate
    assert any(t.tier == Decision.REACTIVE and t.candidate == Candidate.FEEDBACK
               for t in rec.tiers), rec.tiers


@pytest.fixture(scope="module")
def platoon_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("platoon") / "platoon-0"
    assert main(["run", "platoon", "--steps", "8", "--adversary", "stop-and-go",
                 "--set", "adversary_start=0", "--out", str(out)]) == 0
    return out


def _tamper(run_dir: Path, tmp_path: Path, k: int, edit) -> Path:
    d = tmp_path / "copy"
    shutil.copytree(run_dir, d)
    path = d / "certificates.jsonl"
    lines = path.read_text().splitlines()
    rec = json.loads(lines[k])
    edit(rec["certificate"]["strategy"])
    lines[k] = json.dumps(rec)
    path.write_text("\n".join(lines) + "\n")
    return d


def test_a_platoon_run_passes_its_audit(platoon_run):
    report = audit_run(platoon_run)
    assert report.ok, report.failures
    assert report.passed["reactive"] == 8


def test_a_tampered_strategy_fails_the_audit(platoon_run, tmp_path):
    def full_throttle_later(s):  # keep the first move, break the continuation
        for t in range(2, len(s["v"])):
            s["v"][t] = ["3"]
            s["K"][t] = [["0"] * len(s["K"][t][0])]

    report = audit_run(_tamper(platoon_run, tmp_path, 4, full_throttle_later))
    assert report.failed["reactive"] == 1 and "refutes" in report.failures[0]


def test_a_moved_first_move_fails_the_audit(platoon_run, tmp_path):
    def move(s):
        s["v"][0] = [str(Fraction(s["v"][0][0]) + Fraction(1, 2**20))]

    report = audit_run(_tamper(platoon_run, tmp_path, 3, move))
    assert report.failed["reactive"] == 1 and "first move" in report.failures[0]


def test_the_continuation_carries_over_a_window_with_executed_past():
    # with history kept in each window (hp grows 0, 1, 2, then the window slides), the old
    # strategy's rows are re-indexed and the executed past fixed; each step still continues
    import dataclasses

    from mpc.loop import RecedingHorizon

    sysm, spec = PLATOON.system(), PLATOON.spec()
    rhc = RecedingHorizon(sysm, spec, dataclasses.replace(PLATOON.rhc_config(), history=2))
    x = np.array([11.0, 20.0, 20.0])
    rhc.reset(x)
    rng = np.random.default_rng(0)
    for k in range(6):
        u, rec = rhc.act(x)
        assert rec.verdict == Decision.REACTIVE, rec.tiers
        assert len(rec.certificate.past_u) == min(k, 2)
        assert rec.candidate == (Candidate.FEEDBACK if k == 0 else Candidate.CONTINUED)
        x = sysm.A @ x + sysm.B @ u + sysm.C @ np.array([rng.uniform(-2, 2)]) + sysm.c
        rhc.observe(u, x)
