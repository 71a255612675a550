"""Trees of affine nodes of a fixed depth (synth.solvers.affine.solve_affine_tree, the class T_d
of issue 11): eps-completeness against Z3's quantified query over the class itself, soundness
through synth.exact.verify_affine_tree, which is checked against a brute-force vertex oracle and
with deliberately broken trees; the DecisionTree gain extension (policy, JSON), and the dispatch
synth.solve(game="affine")."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from fractions import Fraction as Fr
from pathlib import Path

import numpy as np
import pytest
import z3

import synth
from synth.errors import InputError, InputTypeError
from synth.exact import verify_affine_tree
from synth.problem import Problem
from synth.smt import at_least, symbolic_trace
from synth.solvers.affine import MAX_DEPTH, AffineOptions, solve_affine, solve_affine_tree
from synth.systems import Box, LinearSystem
from synth.trees import Branch, DecisionTree, PolicyError, TreeError

EPS = Fr(1, 40)
PURSUIT = Path(__file__).resolve().parents[2] / "scenarios" / "games" / "pursuit.toml"


def tent(H: int, c, eps=EPS) -> Problem:
    """x' = x + u (|u| <= 1), z1' = w, z2' = z1 (|w| <= 1), keep |x_H - |z2_H|| <= c, where
    z2_H = w_{H-2}: u must reproduce a tent function |w_{H-2}|. One affine law cannot (its best
    margin is c - 1/2); one split of w_{H-2} at 0 can (margin c)."""
    sysm = LinearSystem([[1, 0, 0], [0, 0, 0], [0, 1, 0]], [[1], [0], [0]], [[0], [1], [0]],
                        states=["x", "z1", "z2"], inputs=["u"], disturbances=["w"])
    c = Fr(c)
    f = (f"G[{H},{H}]((x - z2 >= -{c}) & (x + z2 >= -{c}) & "
         f"((x - z2 <= {c}) | (x + z2 <= {c})))")
    return Problem(sysm, (0, 0, 0), {"u": Box(-1, 1), "w": Box(-1, 1)}, f, H, eps=eps)


def pursuit(H: int, r, c, eps=EPS) -> Problem:
    sysm = LinearSystem([[1, 0], [0, 1]], [[1], [0]], [[0], [1]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    return Problem(sysm, (0, 0), {"u": Box(-1, 1), "w": Box(-r, r)},
                   f"G[2,{H}](x - y <= {Fr(c)} & y - x <= {Fr(c)})", H, eps=eps)


# --------------------------------------------------------------------------- oracles


def class_query(problem: Problem, depth: int, eps) -> bool | None:
    """Z3's quantified query restricted to T_d, built independently of the search (its own
    unrolling, synth.smt's robustness encoding, Z3's quantifier elimination): exists the
    parameters of every node such that, for each path and all w in the path's closed cell
    (the first ``depth`` coordinates w_0, w_1, ... halved at their midpoints; n_w = 1 here),
    u in U and rho(phi) >= eps. By continuity along a path (u affine in w) this is the
    half-open cells' condition too. True iff some tree of T_d has worst-case robustness >=
    eps; None if Z3 gives up."""
    H = problem.horizon
    assert problem.n_w == 1 and problem.n_u == 1
    W = [problem.set_at("w", t) for t in range(H)]
    U = [problem.set_at("u", t) for t in range(H)]
    nodes = {}
    for t in range(H):
        for node in itertools.product((0, 1), repeat=min(t, depth)):
            nodes[t, node] = (z3.Real(f"cq_v{t}_{node}"),
                              [z3.Real(f"cq_g{t}_{node}_{j}") for j in range(t)])
    parts = []
    for path in itertools.product((0, 1), repeat=depth):
        w = [z3.Real(f"cq_w{t}_{path}") for t in range(H)]
        dom = []
        for t in range(H):
            lo, hi = W[t].lo, W[t].hi
            if t < depth:
                mid = (lo + hi) / 2
                lo, hi = (mid, hi) if path[t] else (lo, mid)
            dom += [w[t] >= lo, w[t] <= hi]
        u = []
        for t in range(H):
            v, g = nodes[t, path[:min(t, depth)]]
            u.append(v + sum((gj * w[j] for j, gj in enumerate(g)), z3.RealVal(0)))
        tr = symbolic_trace(problem.system, problem.x0, [[x] for x in u], [[x] for x in w])
        ok = [z3.And(x >= U[t].lo, x <= U[t].hi) for t, x in enumerate(u)]
        ok.append(at_least(problem.formula, tr, eps))
        parts.append(z3.ForAll(w, z3.Implies(z3.And(dom), z3.And(ok))))
    s = z3.Then("qe", "smt").solver()
    s.set("timeout", 20000)
    s.add(z3.And(parts))
    r = s.check()
    return None if r == z3.unknown else r == z3.sat


def pursuit_brute(problem: Problem, tree: DecisionTree, c: Fr) -> bool:
    """A brute-force oracle for a pursuit game (n_w = n_u = 1, phi a conjunction of linear
    predicates): on each path the run is affine in w, so rho is a min of affine functions (and
    u affine): their minima over a path's closed cell are at its vertices. Enumerate every
    path, every vertex, simulate exactly; coverage of each node's W_k by its cells is checked
    on a fine grid (cells here have endpoints on it)."""
    H = problem.horizon
    W = [problem.set_at("w", t) for t in range(H)]

    def grid(s):
        return [s.lo + (s.hi - s.lo) * Fr(i, 16) for i in range(17)]

    def covered(node, t):
        if t == H - 1:
            return not node.branches
        return all(any(b.lo[0] <= x <= b.hi[0] for b in node.branches) for x in grid(W[t])) \
            and all(covered(b.child, t + 1) for b in node.branches)

    if not covered(tree, 0):
        return False

    def paths(node):
        if not node.branches:
            yield [node], []
            return
        for b in node.branches:
            for ns, cs in paths(b.child):
                yield [node, *ns], [(b.lo[0], b.hi[0]), *cs]

    for nodes, cells in paths(tree):
        ranges = []
        for t in range(H):
            lo, hi = (W[t].lo, W[t].hi) if t == H - 1 else \
                (max(W[t].lo, cells[t][0]), min(W[t].hi, cells[t][1]))
            if lo > hi:
                break
            ranges.append((lo, hi))
        else:
            for w in itertools.product(*ranges):
                x = y = Fr(0)
                for t in range(H):
                    u = nodes[t].play(list(w[:t]))[0]
                    if not -1 <= u <= 1:
                        return False
                    x, y = x + u, y + w[t]
                    if t + 1 >= 2 and abs(x - y) > c:
                        return False
    return True


def simulate_grid(problem: Problem, tree: DecisionTree, n: int = 9) -> float:
    """The least robustness of the tree's runs (played by DecisionTree.policy, exactly) over a
    grid of n points per disturbance."""
    H, sysm = problem.horizon, problem.system
    W = [problem.set_at("w", t) for t in range(H)]
    worst = float("inf")
    for w in itertools.product(*[[s.lo + (s.hi - s.lo) * Fr(i, n - 1) for i in range(n)]
                                 for s in W]):
        us = [tree.policy([[x] for x in w[:t]]) for t in range(H)]
        assert all(-1 <= u[0] <= 1 for u in us)
        x = [Fr(v) for v in problem.x0]
        xs = [x]
        for t in range(H):
            x = [sum((a * xi for a, xi in zip(row, x, strict=True)), Fr(0)) + b[0] * us[t][0]
                 + cw[0] * w[t] for row, b, cw in
                 zip(sysm.A_exact, sysm.B_exact, sysm.C_exact, strict=True)]
            xs.append(x)
        trace = {name: [float(xs[t][i]) for t in range(H + 1)]
                 for i, name in enumerate(sysm.states)}
        trace["u"] = [float(u[0]) for u in us] + [0.0]
        trace["w"] = [float(v) for v in w] + [0.0]
        worst = min(worst, synth.robustness(problem.formula, trace))
    return worst


# --------------------------------------------------------------------------- the class T_d


def test_tent_needs_one_split_affine_says_none():
    p = tent(2, Fr(1, 4))
    assert solve_affine(p).verdict == "none"
    res = solve_affine_tree(p, 1)
    assert res.verdict == "reactive" and res.verified and res.open_loop_excluded
    assert res.tree.leaves == 2 and res.tree.affine
    assert res.oracle_calls <= res.oracle_call_bound
    assert verify_affine_tree(p, res.tree)
    # a brute-force simulation over a grid of w, played by the tree's own policy
    assert simulate_grid(p, res.tree, 17) >= -1e-12
    # the same for depth 1 vs 2 one step later: the split must be on w_1
    p3 = tent(3, Fr(1, 4))
    assert solve_affine_tree(p3, 1).verdict == "none"
    res3 = solve_affine_tree(p3, 2)
    assert res3.verdict == "reactive" and verify_affine_tree(p3, res3.tree)
    assert simulate_grid(p3, res3.tree, 5) >= -1e-12


def class_query_fresh(H: int, c: Fr, depth: int) -> bool | None:
    """:func:`class_query` on ``tent(H, c)`` in a fresh interpreter: Z3's quantifier
    elimination on these queries takes under 1 s in a new process but more than its 20 s
    budget after the other Z3 work of a test session (measured on the H = 3 instance)."""
    code = ("import importlib.util; from fractions import Fraction as F; "
            f"s = importlib.util.spec_from_file_location('m', {str(Path(__file__))!r}); "
            "m = importlib.util.module_from_spec(s); s.loader.exec_module(m); "
            f"print(m.class_query(m.tent({H}, F({c.numerator}, {c.denominator})), {depth}, "
            "m.EPS))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True)
    return {"True": True, "False": False, "None": None}[out.stdout.split()[-1]]


@pytest.mark.parametrize("H, c, depth", [(2, Fr(1, 4), 0), (2, Fr(1, 4), 1),
                                         (2, Fr(1, 2), 0), (2, Fr(3, 5), 0),
                                         (3, Fr(1, 4), 1), (3, Fr(3, 5), 1)])
def test_eps_completeness_against_the_class_query(H, c, depth):
    # "none" at depth d must mean: no tree of T_d has worst-case robustness >= eps, which
    # Z3's quantified query over the class decides independently; a returned tree is checked
    # by the exact path-by-path check and by simulation.
    p = tent(H, c)
    res = solve_affine_tree(p, depth)
    # the threshold is where the docstring of tent() says: c - 1/2 for one law, c with a split
    needs = Fr(1, 2) if depth < H - 1 else Fr(0)
    winnable = c - needs >= EPS
    if res.verdict == "none":
        assert class_query_fresh(H, c, depth) is False
        assert not winnable
    else:
        assert res.verdict in ("dominant", "reactive") and verify_affine_tree(p, res.tree)
        assert simulate_grid(p, res.tree, 9) >= -1e-12
        assert winnable


def test_the_class_query_decides_both_ways():
    # the oracle itself is not one-sided: winnable and unwinnable instances of T_0 at H = 2
    assert class_query_fresh(2, Fr(3, 5), 0) is True
    assert class_query_fresh(2, Fr(1, 2), 0) is False
    assert class_query_fresh(3, Fr(3, 5), 1) is True


def test_pursuit_solves_at_depth_0_and_1():
    p = Problem.from_toml(PURSUIT)
    c = Fr(3, 4)
    for depth in (0, 1):
        res = solve_affine_tree(p, depth)
        assert res.verdict == "reactive" and res.verified, res.reason
        assert res.tree.leaves == 2 ** depth
        assert verify_affine_tree(p, res.tree) and pursuit_brute(p, res.tree, c)
        assert simulate_grid(p, res.tree, 5) >= -1e-12
        assert res.oracle_calls <= res.oracle_call_bound
    r0 = solve_affine(p)
    assert r0.v is not None and DecisionTree.from_json(r0.to_json()["tree"]) == r0.tree


def test_lipschitz_and_packing_grow_with_depth():
    p = pursuit(3, Fr(1, 2), Fr(3, 4))
    r0, r1 = solve_affine_tree(p, 0), solve_affine_tree(p, 1)
    # L_theta = L_u (1 + M) with M over W: a path's cells never exceed W
    assert r0.lipschitz_theta == r1.lipschitz_theta == 3 * (1 + 2 * Fr(1, 2))
    assert r1.packing_number > r0.packing_number  # twice the nodes at steps 1, 2
    assert r1.oracle_call_bound > r0.oracle_call_bound


# --------------------------------------------------------------------------- the exact check


def _pursuit_tree(v0, leaves, cells=((-Fr(1, 2), Fr(0)), (Fr(0), Fr(1, 2)))):
    """A depth-1 tree for pursuit(2, 1/2, .): root u0 = v0, leaf i plays v + g w0."""
    return DecisionTree((v0,), tuple(Branch((lo,), (hi,), DecisionTree((v,), (), ((g,),)))
                                     for (lo, hi), (v, g) in zip(cells, leaves, strict=True)))


def test_verify_affine_tree_agrees_with_brute_force():
    # |x_2 - y_2| <= 3/4 with |w_1| <= 1/2 unseen: u_0 + u_1 must follow w_0 within 1/4
    rng = np.random.default_rng(3)
    p = pursuit(2, Fr(1, 2), Fr(3, 4))
    vals = [Fr(k, 4) for k in range(-4, 5)]
    outcomes = []
    for _ in range(40):
        v0 = vals[rng.integers(len(vals))]
        leaves = [(-v0 + Fr(int(rng.integers(-2, 3)), 8), Fr(int(rng.integers(0, 5)), 2))
                  for _ in range(2)]
        cut = [Fr(0), Fr(0), Fr(-1, 4)][rng.integers(3)]
        tree = _pursuit_tree(v0, leaves, ((-Fr(1, 2), cut), (Fr(0), Fr(1, 2))))
        ok = verify_affine_tree(p, tree)
        assert ok == pursuit_brute(p, tree, Fr(3, 4)), tree.to_json()
        outcomes.append(ok)
    assert 3 <= sum(outcomes) <= 37  # both answers occur


def test_verify_affine_tree_rejects_broken_trees():
    p = pursuit(2, Fr(1, 2), Fr(3, 4))
    good = _pursuit_tree(0, [(0, 1), (0, 1)])  # u1 = w0 tracks y up to the unseen w1
    assert verify_affine_tree(p, good) and pursuit_brute(p, good, Fr(3, 4))
    broken = {
        "a gap": _pursuit_tree(0, [(0, 1), (0, 1)], ((-Fr(1, 2), -Fr(1, 8)), (0, Fr(1, 2)))),
        "u out of U": _pursuit_tree(0, [(0, 1), (Fr(3, 4), 1)]),  # u1 = 3/4 + w0 > 1 at 1/2
        "a wrong gain": _pursuit_tree(0, [(0, -1), (0, 1)]),
        "depth": DecisionTree((0,)),
    }
    for what, tree in broken.items():
        reason: list = []
        assert not verify_affine_tree(p, tree, reason=reason), what
        assert reason and not pursuit_brute(p, tree, Fr(3, 4)), what
    reason = []
    verify_affine_tree(p, broken["a gap"], reason=reason)
    assert "cover" in reason[0]
    with pytest.raises(PolicyError):
        broken["a gap"].policy([Fr(-1, 16)])
    reason = []
    verify_affine_tree(p, broken["u out of U"], reason=reason)
    assert "leaves its set" in reason[0]
    # gain rows of the wrong length (a node at step 1 reads one value)
    bad = DecisionTree((0,), (Branch((-Fr(1, 2),), (Fr(1, 2),),
                                     DecisionTree((0,), (), ((1, 0),))),))
    assert not verify_affine_tree(p, bad)


# --------------------------------------------------------------------------- DecisionTree gain


def test_gain_nodes_play_exactly_and_round_trip():
    tree = _pursuit_tree(Fr(1, 3), [(Fr(1, 7), Fr(2, 3)), (0, Fr(-5, 3))])
    assert tree.policy([]) == (Fr(1, 3),)
    assert tree.policy([Fr(-1, 5)]) == (Fr(1, 7) + Fr(2, 3) * Fr(-1, 5),)
    assert tree.policy([Fr(1, 5)]) == (Fr(-5, 3) * Fr(1, 5),)
    data = json.loads(json.dumps(tree.to_json()))
    assert data["branches"][0]["child"]["gain"] == [["2/3"]] and "gain" not in data
    back = DecisionTree.from_json(data)
    assert back == tree and back.size == 3 and back.depth == 2 and back.affine
    assert "[0.666667] . w_seen" in tree.render()
    with pytest.raises(TreeError):
        DecisionTree((0,), (), ((1,), (2,)))  # two gain rows for one input
    with pytest.raises(TreeError):
        DecisionTree.from_json({"u": [0], "gain": "1", "branches": []})
    with pytest.raises(PolicyError):
        DecisionTree((0,), (), ((1, 2),)).policy([])  # the root reads no disturbance
    # the constant-node checker refuses affine nodes instead of ignoring their gains
    reason: list = []
    assert not synth.verify_tree(tree, pursuit(2, Fr(1, 2), Fr(1, 4)), reason=reason)
    assert "verify_affine_tree" in reason[0]


# --------------------------------------------------------------------------- dispatch, errors


def test_solve_game_affine_agrees_with_solve_affine():
    for p in (Problem.from_toml(PURSUIT), tent(2, Fr(1, 4)), pursuit(2, Fr(1, 2), 3)):
        direct = solve_affine(p)
        res = synth.solve(p, game="affine")
        assert res.verdict == direct.verdict and res.game == synth.GameKind.AFFINE
        assert res.oracle_calls <= res.oracle_call_bound == direct.oracle_call_bound
        if res.tree is not None:
            assert DecisionTree.from_json(res.to_json()["tree"]) == res.tree
            assert verify_affine_tree(p, res.tree)
        if res.verdict == "dominant":
            assert res.controls_exact is not None and res.float_certified
            assert synth.verify(p, res.controls_exact)
        json.dumps(res.to_json(), allow_nan=False)
    res = synth.solve(tent(2, Fr(1, 4)), game="affine", options=AffineOptions(depth=1))
    assert res.verdict == "reactive" and res.tree.leaves == 2
    assert "depth 1" in res.reason


def test_bad_depth_and_options_are_typed_errors():
    p = Problem.from_toml(PURSUIT)  # H = 3: w_0, w_1 are splittable
    for depth in (-1, MAX_DEPTH + 1, 1.5, True):
        with pytest.raises(InputError, match="depth"):
            AffineOptions(depth=depth)
        with pytest.raises(InputError, match="depth"):
            solve_affine_tree(p, depth)
    with pytest.raises(InputError, match="2 splittable"):
        solve_affine_tree(p, 3)
    with pytest.raises(InputTypeError):
        synth.solve(p, game="affine", options=synth.ReactiveOptions())
    with pytest.raises(InputError, match="candidate"):
        AffineOptions(candidate="best")
    with pytest.raises(InputError, match="batch"):
        AffineOptions(batch=0)
