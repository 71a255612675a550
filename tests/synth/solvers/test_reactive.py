"""Tests of synth.solvers.reactive: the reactive synthesizer (Sec. 4) on the paper's examples
and on random small linear games cross-checked against Z3's own quantifier solving; trees
checked with synth.oracles.verify_tree."""

from __future__ import annotations

import itertools
import random
from fractions import Fraction as Fr

import numpy as np
import pytest
import z3

from synth import Problem, ReactiveOptions, solve
from synth.arena import Arena
from synth.errors import SynthError
from synth.oracles import verify_tree
from synth.robustness import robustness
from synth.smt import at_least, in_set
from synth.solvers.reactive import solve_reactive
from synth.systems import LinearSystem
from synth.trees import Branch, DecisionTree

RPS = "scenarios/games/rps_reactive.toml"
CRPS = "scenarios/games/rps_continuous_dynamics.toml"


# =========================================================================== RPS, discrete


def paper_rps_tree() -> DecisionTree:
    """The paper's strategy i_1 = R, i_2(j_1) = j_1 (R = 0, P = 1, S = 2)."""
    return DecisionTree((0,), tuple(Branch((v,), (v,), DecisionTree((v,))) for v in (0, 1, 2)))


@pytest.fixture(scope="module")
def rps():
    return Problem.from_toml(RPS)


@pytest.mark.parametrize("method", ["naive", "eps-cegis", "z3-direct"])
def test_rps_reactive_has_no_dominant_strategy_for_either_player(rps, method):
    assert solve(rps, method=method, game="dominant").verdict == "none"
    assert solve(rps, method=method, game="env-dominant").verdict == "none"


def test_rps_reactive_tree_is_the_papers_strategy(rps):
    assert verify_tree(paper_rps_tree(), rps)
    res = solve(rps, game="reactive")
    assert res.verdict == "reactive" and verify_tree(res.tree, rps)
    t = res.tree
    assert t.policy([]) == (0,)  # i_1 = R
    for j1 in (0, 2):  # the first moves phi_j^init allows: R, S
        assert t.policy([j1]) == (j1,)  # i_2(j_1) = j_1
    assert t.depth == 2
    assert res.eps is None  # finite sets: exact search, no eps involved


def test_rps_wrong_trees_are_rejected(rps):
    # i_1 = P loses to j_1 = S; a constant second move loses to some j_2
    bad_first = DecisionTree((1,), tuple(Branch((v,), (v,), DecisionTree((v,)))
                                         for v in (0, 1, 2)))
    constant = DecisionTree.chain([(0,), (0,)], [[rps.bounds["w"]]] * 2)
    assert not verify_tree(bad_first, rps)
    assert not verify_tree(constant, rps)


# =========================================================================== RPS, continuous


@pytest.fixture(scope="module")
def crps():
    return Problem.from_toml(CRPS)


def paper_crps_tree() -> DecisionTree:
    """u_0 = 1 (i_1 = P); u_1 = 0 (stay P) while j_1 <= 1 + 1/8, else u_1 = 1 (i_2 = S)."""
    return DecisionTree((1,), (Branch((0,), (Fr(5, 8),), DecisionTree((0,))),
                               Branch((Fr(5, 8),), (1,), DecisionTree((1,)))))


def test_crps_no_dominant_strategy_for_either_player(crps):
    for method in ("eps-cegis", "z3-direct"):
        assert solve(crps, method=method, game="dominant", timeout_s=30).verdict == "none"
        assert solve(crps, method=method, game="env-dominant", timeout_s=30).verdict == "none"


def test_crps_reactive_tree(crps):
    assert verify_tree(paper_crps_tree(), crps)
    res = solve(crps, game="reactive", timeout_s=60)
    assert res.verdict == "reactive"
    t = res.tree
    assert verify_tree(t, crps)
    # every winning first move puts i_1 = 0.5 + u_0 strictly inside P only: u_0 > 5/8 (the
    # paper picks u_0 = 1; eps-cegis returns some point of the winning set)
    assert t.policy([])[0] > Fr(5, 8)
    assert len(t.branches) >= 2 and all(not b.child.branches for b in t.branches)
    _numeric_check(crps, t, n=400)
    assert res.eps == pytest.approx(1 / 8)


def test_crps_literal_reading_has_no_controller_at_all(crps):
    literal = ("G[1,2]( ((i >= 0 & i <= 1.125) -> j >= 1.875) & ((i >= 0.875 & i <= 2.125) "
               "-> j <= 1.125) & ((i >= 1.875 & i <= 3) -> (j >= 0.875 & j <= 2.125)) )")
    res = solve(crps.replace(formula=literal), game="reactive", timeout_s=60)
    assert res.verdict == "none" and "non-causal" in res.reason


# =========================================================================== random games


def _numeric_check(problem, tree, n=200, seed=0):
    """Follow the policy against sampled disturbances (and the corners): robustness >= 0."""
    rng = np.random.default_rng(seed)
    H, names = problem.horizon, problem.system.disturbances
    sets = [[problem.set_at(nm, t) for nm in names] for t in range(H)]
    samples = [np.array([[float(s.sample(rng)) for s in row] for row in sets]) for _ in range(n)]
    samples += [np.array([[float(s.lo if c else s.hi) for s in row] for row, c in
                          zip(sets, corner, strict=True)])
                for corner in itertools.product((0, 1), repeat=H)]
    for w in samples:
        u = [tree.policy([list(r) for r in w[:k]]) for k in range(H)]
        ua = np.array([[float(v) for v in row] for row in u])
        r = robustness(problem.formula, problem.simulate(ua, w), 0)
        assert r >= -1e-9, (w, ua, r)


def random_game(seed: int) -> Problem:
    rng = random.Random(seed)

    def fr(lo, hi, den=8):
        return Fr(rng.randint(int(lo * den), int(hi * den)), den)

    if seed % 2 == 0:
        sysm = LinearSystem([[fr(0.5, 1.25)]], [[fr(0.5, 1.5)]], [[fr(0.25, 1)]], states=["x"],
                            inputs=["u"], disturbances=["w"])
        x0 = [fr(-1, 1)]
        lo = fr(-1.5, 0)
        hi = lo + fr(0.5, 3)
        f = [f"G[1,2](x >= {lo} & x <= {hi})",
             f"G[2,2](x >= {lo} & x <= {hi}) & G[1,1](x <= {hi + 1})",
             f"F[1,2](x >= {hi}) & G[1,2](x <= {hi + fr(0.25, 1.5)})"][rng.randint(0, 2)]
    else:
        sysm = LinearSystem([[1, fr(0.25, 1)], [0, 1]], [[0], [1]],
                            [[fr(0, 0.5)], [fr(0.25, 1)]], states=["p", "v"], inputs=["u"],
                            disturbances=["w"])
        x0 = [fr(-1, 1), fr(-0.5, 0.5)]
        lo = fr(-1, 0.5)
        hi = lo + fr(0.5, 2.5)
        f = f"G[1,2](p >= {lo} & p <= {hi}) & G[2,2](v <= {fr(0, 1.5)} & v >= {fr(-1.5, 0)})"
    W = fr(0.25, 1)
    return Problem(system=sysm, x0=x0, bounds={"u": [-1, 1], "w": [-W, W]}, formula=f,
                   horizon=2, eps=Fr(1, 8))


def z3_alternating(problem: Problem, eps) -> bool:
    """Z3 decides ∃u0 ∀w0 ∃u1 ∀w1 .. rho(phi) >= eps with nested quantifiers."""
    ar = Arena(problem, "u")
    sysm = problem.system
    body = at_least(problem.formula, ar.sym_trace(ar.ctrl_flat, ar.adv_flat), eps)
    for t in reversed(range(problem.horizon)):
        dw = z3.And(in_set(ar.w_vars[t], [problem.set_at(n, t) for n in sysm.disturbances]))
        du = z3.And(in_set(ar.u_vars[t], [problem.set_at(n, t) for n in sysm.inputs]))
        body = z3.Exists(ar.u_vars[t], z3.And(du, z3.ForAll(ar.w_vars[t], z3.Implies(dw, body))))
    s = z3.Solver()
    s.add(body)
    r = s.check()
    assert r != z3.unknown
    return r == z3.sat


def test_random_linear_games_against_z3_nested_quantifiers():
    counts = {"reactive": 0, "dominant": 0, "none": 0, "z3_true": 0}
    for seed in range(30):
        p = random_game(seed)
        truth = z3_alternating(p, p.eps)
        res = solve_reactive(p, timeout_s=60)
        assert res.verdict != "unknown", (seed, res.reason)
        counts[res.verdict] += 1
        counts["z3_true"] += truth
        if truth:  # eps-completeness: a causal strategy with margin eps exists
            assert res.verdict in ("reactive", "dominant"), (seed, res.reason)
        if res.tree is not None:
            assert verify_tree(res.tree, p), seed
            _numeric_check(p, res.tree, n=100, seed=seed)
            if res.verdict == "dominant":
                assert res.tree.is_chain() and res.controls.shape == (2, 1)
    # the random family exercises every verdict
    assert counts["reactive"] >= 2 and counts["dominant"] >= 2 and counts["none"] >= 5


def test_dominant_problem_gives_a_verified_chain():
    p = Problem.from_toml("scenarios/games/car_following.toml")
    p = p.replace(horizon=3, formula="G[1,3](vl >= 0) -> G[1,3](gap >= 5 & v >= 0 & v <= 40)")
    res = solve(p, game="reactive", timeout_s=60)
    assert res.verdict == "dominant" and res.tree.is_chain() and res.tree.size == 3
    assert res.controls.shape == (3, 1)


def test_bad_arguments():
    p = random_game(0)
    with pytest.raises(SynthError):
        solve_reactive(p, eps=0)
    with pytest.raises(SynthError):
        solve_reactive(p, options=ReactiveOptions(cells="tiny"))
    with pytest.raises(SynthError):
        solve_reactive(p, timeout_s=-1)


def test_timeout_gives_unknown():
    """The budget is honoured: the game is decided without one (14 oracle calls), and with
    1 us -- spent before the first call, whatever the machine -- it is unknown for time."""
    p = random_game(24)
    free = solve_reactive(p)
    assert free.verdict != "unknown" and free.oracle_calls > 0
    res = solve_reactive(p, timeout_s=1e-6)
    assert res.verdict == "unknown" and "time budget" in res.reason
    assert res.oracle_calls == 0
