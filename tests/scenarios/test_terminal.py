"""The terminal sets are invariant under the safe action (scenarios.terminal, scenarios.specs).

This is the premise of the recursive-feasibility claims of mpc.loop. Two oracles:

* :func:`scenarios.terminal.prove_terminal_invariant` decides the claim by Z3 over the whole
  set (every state of it, every admissible lead move, every rounding of the safe action) for
  the bundled scenarios at 5 and 10 Hz; it must also *refute* sets that are not invariant
  (a look-ahead too short to stop from ``v_cap``, no slack for the stopping input's creep, a
  band parallelogram shrunk by 10 %), with a counterexample whose state is confirmed in the
  set exactly -- so a "proved" is not vacuous.
* The sampled check, independent of the prover's encoding: states at the set's boundary (the
  smallest gap that is still terminal, found by bisection with the exact checker
  :func:`synth.exact.verify` on a window with no planned steps), the next state computed
  exactly from the model with the float safe action the loop executes, and its membership
  decided by the same exact checker.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from mpc.loop import window_problem
from scenarios import specs
from scenarios.library import BUNDLED, get_scenario
from scenarios.terminal import prove_terminal_invariant
from synth.exact import verify


def _at(name: str, hz: int):
    return get_scenario(name).with_settings({"policy_frequency": str(hz),
                                             "simulation_frequency": str(3 * hz)})


# ------------------------------------------------------------------------------ Z3, whole set


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_terminal_sets_are_proved_invariant_at_5_hz(name):
    r = prove_terminal_invariant(_at(name, 5))
    assert r.status == "proved", r.summary()
    assert r.lookahead == (30 if name != "platoon" else 0)
    assert "(assert" in r.query


@pytest.mark.parametrize("name", ["follow", "platoon"])
def test_terminal_sets_are_proved_invariant_at_10_hz(name):
    # the gap scenarios share one set (same d_safe, v_cap, bounds): follow stands for them
    r = prove_terminal_invariant(_at(name, 10))
    assert r.status == "proved", r.summary()
    assert r.lookahead == (59 if name == "follow" else 0)


def _confirmed(r, sc) -> None:
    """A counterexample's state is in the set and its successor is not (exactly)."""
    assert r.status == "counterexample", r.summary()
    spec, sysm = sc.spec(), sc.system()
    M = spec.lookahead(sysm)
    if M:
        tail = [list(spec.tail)] * M
        assert verify(window_problem(sysm, spec, 0, None, list(r.state)), tail)
        assert not verify(window_problem(sysm, spec, 0, None, list(r.next_state)), tail)
    A, B, C = (np.array(m, dtype=object) for m in (sysm.A_exact, sysm.B_exact, sysm.C_exact))
    x1 = A.dot(np.array(r.state, dtype=object)) + B[:, 0] * r.action + C[:, 0] * r.lead
    assert tuple(x1) == r.next_state


def test_a_look_ahead_too_short_to_stop_is_refuted(monkeypatch):
    full = specs.GapSpec.tail_steps
    monkeypatch.setattr(specs.GapSpec, "tail_steps", lambda self, dyn: full(self, dyn) - 3)
    sc = get_scenario("follow")
    r = prove_terminal_invariant(sc)
    _confirmed(r, sc)
    assert r.state[1] > 30  # only a fast ego needs the missing steps


def test_no_slack_for_the_stopping_creep_is_refuted(monkeypatch):
    # kappa = 0: the stopping input leaves a creep speed rho <= 2 delta v that the set must
    # absorb (docs/design.md, 'The braking terminal set is invariant', case (ii))
    monkeypatch.setattr(specs, "KAPPA", Fraction(0))
    sc = get_scenario("follow")
    r = prove_terminal_invariant(sc)
    _confirmed(r, sc)
    assert 0 < r.next_state[1] < Fraction(1, 10**8)


def test_a_shrunk_band_parallelogram_is_refuted(monkeypatch):
    invariant = specs._band_invariant.__wrapped__

    def shrunk(fam, dyn):
        M, zeta = invariant(fam, dyn)
        return M, tuple(z * Fraction(9, 10) for z in zeta)
    monkeypatch.setattr(specs, "_band_invariant", shrunk)
    sc = get_scenario("platoon")
    r = prove_terminal_invariant(sc)
    _confirmed(r, sc)
    M, zeta = sc.band_invariant()
    e, r_ = r.next_state[0] - sc.family.mid, r.next_state[2] - r.next_state[1]
    assert any(abs(m[0] * e + m[1] * r_) > z for m, z in zip(M, zeta, strict=True))


def test_the_safe_action_model_covers_the_float_action():
    # the prover models the stopping input by the speed rho it leaves, delta v / 2 <= rho <=
    # 2 delta v; the float action the loop executes must lie in that model, exactly
    for hz in (5, 10):
        sc = _at("follow", hz)
        spec, sysm = sc.spec(), sc.system()
        T, bT = Fraction(1, hz), Fraction(6, hz)
        rng = np.random.default_rng(hz)
        for v in [0.0, 1e-12, 0.3, 0.5, 1.1999999, *rng.uniform(0, 1.2, 200)]:
            a = Fraction(float(spec.safe_action(np.array([10.0, v, 0.0]))[0]))
            vx = Fraction(v)
            if vx >= bT:
                assert a == -6
                continue
            rho = vx + sysm.B_exact[1][0] * a
            assert sysm.B_exact[1][0] == T
            assert specs.DELTA / 2 * vx <= rho <= 2 * specs.DELTA * vx, (v, rho)


# ------------------------------------------------------------------- sampled (second oracle)


def _in_terminal(spec, sysm, x) -> bool:
    p = window_problem(sysm, spec, 0, None, x)
    return verify(p, [spec.tail] * p.horizon)


def _boundary_gap(spec, sysm, v, vl) -> Fraction:
    lo, hi = Fraction(0), Fraction(400)
    for _ in range(36):  # to 6e-9 m
        mid = (lo + hi) / 2
        lo, hi = (lo, mid) if _in_terminal(spec, sysm, (mid, v, vl)) else (mid, hi)
    return hi


def test_sampled_boundary_states_stay_terminal():
    sc = get_scenario("follow")
    spec, sysm = sc.spec(), sc.system()
    A, B, C = (np.array(M, dtype=object) for M in (sysm.A_exact, sysm.B_exact, sysm.C_exact))
    T = Fraction(1, 5)
    for v, vl in [(Fraction(1, 2), Fraction(0)), (Fraction(30), Fraction(25))]:
        gap = _boundary_gap(spec, sysm, v, vl)
        x = np.array([gap, v, vl], dtype=object)
        assert _in_terminal(spec, sysm, tuple(x))
        s = Fraction(float(spec.safe_action(np.array([float(c) for c in x]))[0]))
        for al in (Fraction(-6), Fraction(3)):
            al = max(al, -vl / T)  # the assumption: the lead never reverses
            x1 = A.dot(x) + B[:, 0] * s + C[:, 0] * al
            assert x1[0] >= 5 and 0 <= x1[1] <= 40  # the guarantee at the next step
            assert _in_terminal(spec, sysm, tuple(x1)), (x, al, x1)


# ------------------------------------------------------------------ the shorter terminal sets


@pytest.mark.parametrize("terminal", ["linear", "tail:5", "tail:15"])
def test_the_shorter_terminal_sets_are_proved_invariant(terminal):
    sc = get_scenario("follow").with_settings({"terminal_set": terminal})
    r = prove_terminal_invariant(sc)
    assert r.status == "proved", r.summary()
    assert r.lookahead == (0 if terminal == "linear" else int(terminal[5:]))


def test_the_linear_set_at_10_hz_is_proved_invariant():
    r = prove_terminal_invariant(_at("follow", 10).with_settings({"terminal_set": "linear"}))
    assert r.status == "proved", r.summary()


def test_crediting_the_lead_more_than_one_step_of_travel_is_refuted(monkeypatch):
    # the stopping-distance rows may credit the lead (1 - c) T vl, the least it travels in one
    # step; twice that is not invariant (a lead that stops within the step)
    rows = specs.GapSpec._stopping_rows

    def greedy(self, dyn, K):
        out = []
        for p in rows(self, dyn, K):
            terms = {n: (2 * c if n == "vl" else c) for n, c in p.terms}
            out.append(specs.pred(terms, p.op, p.const))
        return out
    monkeypatch.setattr(specs.GapSpec, "_stopping_rows", greedy)
    sc = get_scenario("follow").with_settings({"terminal_set": "linear"})
    r = prove_terminal_invariant(sc)
    _confirmed(r, sc)
    assert r.state[2] < Fraction(6, 5)  # vl < b T: the lead stops within the step


def test_a_bad_terminal_set_is_a_clear_error():
    from synth.errors import ProblemError
    for bad, what in (("short", "must be 'tail'"), ("tail:x", "must be 'tail'"),
                      ("tail:31", r"K must be in \[0, 30\]")):
        with pytest.raises(ProblemError, match=what):
            get_scenario("follow").with_settings({"terminal_set": bad})


def test_a_guarantee_that_reads_the_input_is_unknown_not_proved():
    sc = get_scenario("follow").with_settings({"guarantee": "gap >= 5 & v >= 0 & a >= -6"})
    r = prove_terminal_invariant(sc)
    assert r.status == "unknown" and "the guarantee reads an input" in r.reason, r.summary()
