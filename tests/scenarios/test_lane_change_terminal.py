"""The lane change's proven terminal set (scenarios.lanechange_terminal): Z3 proves each mode
robustly invariant under its law for the bundled settings and refutes a set whose margins are
removed; an independent sampled closed loop of the linear model under the laws, with random
disturbances the assumption admits, never leaves the set nor breaks the guarantee; the loop
with the set certifies every step and its continuation."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from scenarios.lanechange import load_lane_change, run_lane_change
from scenarios.lanechange_terminal import lane_change_terminal, prove_lane_change_terminal
from scenarios.lateral import STATES
from synth.robustness import robustness_trace


@pytest.fixture(scope="module")
def sc():
    return load_lane_change().with_settings({"terminal_set": "proven"})


@pytest.mark.parametrize("mode", ["lane0", "lane1-behind", "lane1-ahead"])
def test_each_mode_is_proved_invariant(sc, mode):
    r = prove_lane_change_terminal(sc, only=(mode,), disjoint=False)
    assert r.proved, r.summary()
    assert set(r.per_mode) == {mode}


def test_modes_are_disjoint_and_not_empty(sc):
    r = prove_lane_change_terminal(sc, only=())
    assert r.proved, r.summary()


@pytest.mark.parametrize("mode", ["lane0", "lane1-behind"])
def test_the_set_without_its_margins_is_refuted(sc, mode):
    broken = lane_change_terminal(sc, margin=0)
    r = prove_lane_change_terminal(sc, broken, only=(mode,), disjoint=False)
    assert r.status == "counterexample" and r.mode == mode, r.summary()
    # the counterexample is one: its state is in the broken mode, and one step of the exact
    # model under the law with its disturbance leaves the mode or breaks the guarantee
    m = next(m for m in broken.modes if m.name == mode)
    sysm = sc.system()
    x = [Fraction(v) for v in r.state]
    def dot(row, vec):
        return sum(c * v for c, v in zip(row, vec, strict=True))

    u = [dot(row, x) + f for row, f in zip(m.F, m.f, strict=True)]
    x1 = [dot(ra, x) + dot(rb, u) + dot(rc, r.disturbance)
          for ra, rb, rc in zip(sysm.A_exact, sysm.B_exact, sysm.C_exact, strict=True)]
    assert _rob(m.formula, x) >= -1e-9
    assert min(_rob(m.formula, x1), _rob(sc.guarantee(), x1)) < 0


def _rob(phi, x) -> float:
    trace = {n: np.array([float(x[i])]) for i, n in enumerate(STATES)}
    return float(robustness_trace(phi, trace)[0])


def test_sampled_closed_loop_never_leaves_the_set(sc):
    """Independent of Z3: random member states of each mode (rejection sampling), 40 steps
    of the linear model under the mode's law with random disturbances in W (corners half the
    time) that keep car 1's speed in [v1_min, v1_max], membership and the guarantee checked
    by the robustness of the formulas in floats at every state."""
    term = lane_change_terminal(sc)
    sysm = sc.system()
    A, B, C = (np.array(M, float) for M in (sysm.A, sysm.B, sysm.C))
    b = sc.bounds()
    W = np.array([[float(b[n][0]), float(b[n][1])] for n in sysm.disturbances])
    U = np.array([[float(b[n][0]), float(b[n][1])] for n in sysm.inputs])
    rng = np.random.default_rng(0)
    T, n, steps = sc.period, 20, 40
    starts = {"lane0": ((-0.85, 0.85), (-10, 10)), "lane1-behind": ((1.0, 4.85), (-40, -10)),
              "lane1-ahead": ((1.0, 4.85), (10, 40))}
    for m in term.modes:
        (ylo, yhi), (slo, shi) = starts[m.name]
        lo = np.array([5, 23.5, 23.5, ylo, -0.06, slo, 24])
        hi = np.array([40, 26.5, 26.5, yhi, 0.06, shi, 26])
        cand = rng.uniform(lo, hi, size=(3000, 7))
        x = cand[_robs(m.formula, cand) >= 0][:n]
        assert len(x) == n, m.name  # the sampling reached the mode
        states = [x]
        for _ in range(steps):
            u = np.array([m.law(xi) for xi in x])
            assert np.all(u >= U[:, 0] - 1e-12) and np.all(u <= U[:, 1] + 1e-12)
            corner = W[np.arange(4), rng.integers(0, 2, (n, 4))]
            w = np.where(rng.random((n, 4)) < 0.5, corner, rng.uniform(W[:, 0], W[:, 1], (n, 4)))
            # car 1's acceleration kept inside the assumed speed range
            w[:, 0] = np.clip(w[:, 0], (sc.v1_min - x[:, 6]) / T, (sc.v1_max - x[:, 6]) / T)
            x = x @ A.T + u @ B.T + w @ C.T
            states.append(x)
        allx = np.vstack(states[1:])
        assert _robs(sc.guarantee(), allx).min() >= -1e-9, m.name
        assert _robs(m.formula, allx).min() >= -1e-9, m.name


def _robs(phi, xs) -> np.ndarray:
    """The robustness of a state-only formula at each row of ``xs``."""
    return robustness_trace(phi, {k: xs[:, i] for i, k in enumerate(STATES)})


def test_loop_with_the_proven_set_certifies_its_continuations():
    sc = load_lane_change().with_settings({"terminal_set": "proven", "steps": "2"})
    probe: list = []
    res = run_lane_change(sc, 0, adversary="gap-closer", probe=probe)
    assert res.verdicts.count("fallback") == 0 and not res.collided
    assert all(r.certificate is not None for r in res.records)
    assert len(probe) == 1 and all(ok for _, ok, _ in probe), probe


def test_gap_closer_makes_the_loop_wait_with_the_proven_set():
    """As tests/scenarios/test_lane_change.py's gap-closer test, with the proven set: car 1
    4 m behind closes as soon as the ego moves; the loop never overlaps lane 1 while car 1 is
    within L + d_safe, every step is certified, no collision (4 steps: the audit of such a run,
    which re-proves every window, is too slow for the suite)."""
    sc = load_lane_change().with_settings({"steps": "4", "s1_0": "-4.0",
                                           "terminal_set": "proven"})
    res = run_lane_change(sc, 0, adversary="gap-closer")
    w = float(sc.half_width)
    assert not res.collided and res.robustness >= 0
    assert all(r.certificate is not None for r in res.records)
    overlap = res.states[:, 3] > 2 - w
    close = np.abs(res.states[:, 5]) < 5 + sc.d_safe
    assert not np.any(overlap & close)
    assert not res.summary()["lane_changed"]
