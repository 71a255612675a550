"""Branching strategies in the loop: the reactive tier's trees of affine nodes
(``reactive_depth``), their certificates and the audit's path-by-path re-check.

Oracles: Z3's quantified query written here directly (no affine law wins the sign game's
window, a tree split at 0 does), the guarantee evaluated by hand on the executed numbers and
on a grid of disturbances through the tree's own policy, ``synth.exact.verify_affine_tree`` on
the recorded tree, the chain continuation of the branch selected by the sign of the observed
disturbance, and tampered certificates.
"""

from __future__ import annotations

import copy
import json
from fractions import Fraction

import numpy as np
import pytest
import z3

from mpc.loop import Decision, RecedingHorizon, RHCConfig, window_problem
from mpc.strategy import Played, continuation, path_rows, tree_paths
from scripts.audit import _check_tree, _tree_of
from scripts.bench.branching import sign_game, violated
from synth.errors import InputError
from synth.exact import verify_affine_tree
from synth.trees import DecisionTree

H = 2  # planned steps: the second planned move answers the first disturbance (depth 1)


def _z3_window_has(tree_cells: int) -> bool:
    """Z3 directly: is there a strategy for the sign game's first window (p0 = 1/2, H = 2
    planned steps), ``u_0`` any number and ``u_1`` affine in ``w_0`` on each of
    ``tree_cells`` equal cells of ``[-1, 1]`` (1: an affine chain; 2: a tree of depth 1 split
    at 0), that keeps ``u`` in ``[-1, 1]`` and the guarantee at both steps for every ``w``
    (Boolean semantics: weaker than the margin eps the loop asks)?"""
    s = z3.Solver()
    u0 = z3.Real("u0")
    p0 = Fraction(1, 2)

    def guarantee(p, u):
        return z3.And(z3.Implies(p >= Fraction(1, 4), u >= Fraction(1, 2)),
                      z3.Implies(p <= -Fraction(1, 4), u <= -Fraction(1, 2)))

    s.add(u0 >= -1, u0 <= 1, guarantee(z3.RealVal(p0), u0))
    w = z3.Real("w")
    width = Fraction(2, tree_cells)
    for c in range(tree_cells):
        lo, hi = -1 + c * width, -1 + (c + 1) * width
        v, k = z3.Real(f"v{c}"), z3.Real(f"k{c}")
        u1 = v + k * w  # u_1 on this cell; w_0 is the next state p_1
        s.add(z3.ForAll([w], z3.Implies(z3.And(w >= lo, w <= hi),
                                        z3.And(u1 >= -1, u1 <= 1, guarantee(w, u1)))))
    r = s.check()
    assert r != z3.unknown
    return r == z3.sat


def _run(depth: int, steps: int, seed: int = 0, assume: str | None = None):
    system, spec = sign_game(assume)
    rhc = RecedingHorizon(system, spec, RHCConfig(horizon=H, eps=0.1, budget=5.0,
                                                  reactive_depth=depth, history=0))
    rng = np.random.default_rng(seed)
    x = np.array([0.5])
    rhc.reset(x)
    out = []
    for _ in range(steps):
        u, rec = rhc.act(x)
        out.append((x.copy(), u.copy(), rec))
        x_next = np.array([rng.uniform(-1.0, 1.0)])
        rhc.observe(u, x_next)
        x = x_next
    return system, spec, out


def test_no_affine_chain_but_a_depth_1_tree_wins_the_window_z3():
    # the premise of the loop tests below, decided by Z3 directly
    assert not _z3_window_has(1)
    assert _z3_window_has(2)


def test_the_tier_certifies_a_depth_1_tree_and_the_exact_check_passes():
    system, spec, steps = _run(1, 1)
    x, u, rec = steps[0]
    assert rec.verdict == Decision.REACTIVE and rec.certificate.depth == 1
    # depth 0 was tried first and refuted
    assert any("affine causal strategy" in str(f) and f.tier == Decision.REACTIVE
               for f in rec.tiers)
    cert = json.loads(json.dumps(rec.certificate.to_json()))  # what certificates.jsonl holds
    assert cert["depth"] == 1 and set(cert["strategy"]) == {"tree"}
    tree = _tree_of(cert["strategy"]["tree"], H, "test")
    problem = window_problem(system, spec, H, 0.1, x, np.zeros((0, 1)), np.zeros((0, 1)))
    assert verify_affine_tree(problem, tree)
    assert tree.leaves == 2 and tree.policy(()) == (Fraction(float(u[0])),)
    # the tree's own policy on a grid of w_0 (and the next guarantee by hand): it answers the
    # sign of every disturbance, and its first move answers p0 = 0.5
    assert not violated(0.5, float(u[0]))
    for w0 in np.linspace(-1, 1, 81):
        u1 = float(tree.policy([Fraction(float(w0))])[0])
        assert -1 <= u1 <= 1 and not violated(float(w0), u1), (w0, u1)


def test_the_loop_falls_back_at_depth_0_and_certifies_every_step_at_depth_1():
    _, _, chain = _run(0, 4)
    _, _, trees = _run(1, 4)
    assert all(rec.verdict == Decision.FALLBACK for _, _, rec in chain)
    assert all(rec.verdict == Decision.REACTIVE and rec.certificate.depth == 1
               for _, _, rec in trees)
    # the simulator's numbers (the same seeded opponent): the trees keep the guarantee
    assert not any(violated(float(x[0]), float(u[0])) for x, u, _ in trees)
    assert any(violated(float(x[0]), float(u[0])) for x, u, _ in chain)


def test_reactive_depth_is_checked():
    for bad in (-1, 7, True, 1.0):
        with pytest.raises(InputError, match="reactive_depth"):
            RHCConfig(reactive_depth=bad)


def test_the_setting_threads_into_the_loop():
    from scenarios.library import get_scenario
    from synth.errors import ProblemError

    sc = get_scenario("follow").with_settings({"reactive_depth": "2"})
    assert sc.controller.rhc_config().reactive_depth == 2
    assert get_scenario("follow").controller.rhc_config().reactive_depth == 0
    with pytest.raises(ProblemError, match="reactive_depth"):
        get_scenario("follow").with_settings({"reactive_depth": "9"})


# ------------------------------------------------------------------- the continuation


def test_a_trees_continuation_follows_the_branch_the_observed_disturbance_took():
    system, spec, steps = _run(1, 1)
    x0, u, rec = steps[0]
    tree = _tree_of(rec.certificate.strategy["tree"], H, "test")
    played = Played(0, None, None, tree=tree)
    feedback = ([[Fraction(0)]], [Fraction(0)])  # any affine law fills the new last row
    for w0 in (-0.75, -1e-9, 0.0, 0.3, 1.0):
        got = continuation(system, played, 1, 1, H, [u], [[w0]], [], [w0], [], feedback)
        # the oracle: the lower cell [-1, 0] is listed first and holds 0, the upper [0, 1]
        branch = tree.branches[0] if w0 <= 0 else tree.branches[1]
        assert branch.contains((Fraction(w0),))
        chain = Played(0, *path_rows([tree, branch.child], 1))
        want = continuation(system, chain, 1, 1, H, [u], [[w0]], [], [w0], [], feedback)
        assert got == want and got is not None
        # its first row is the branch's move for the observed w0, folded into the offset
        assert got[0][0] == list(branch.child.play([Fraction(w0)]))


def test_a_tree_that_still_branches_is_not_continued():
    # a depth-2 tree over three steps: after one observed step its subtree still branches
    system, spec = sign_game()
    problem = window_problem(system, spec, 3, 0.1, [0.5])
    from synth.solvers.affine import solve_affine_tree

    tree = solve_affine_tree(problem, 2, 0.1, open_loop_stage=False).tree
    assert tree is not None and tree.leaves == 4
    got = continuation(system, Played(0, None, None, tree=tree), 1, 1, 3, [[0.6]], [[0.3]],
                       [], [0.3], [], ([[Fraction(0)]], [Fraction(0)]))
    assert got is None


# ------------------------------------------------------------------- the audit's re-check


@pytest.fixture(scope="module")
def recorded():
    """A depth-1 tree certificate of the loop, with an assumption (p >= -1: some
    disturbance meets it, so the record says satisfiable), and its window."""
    system, spec, steps = _run(1, 2, assume="p >= -1")
    x, u, rec = steps[1]
    cert = json.loads(json.dumps(rec.certificate.to_json()))
    past_u = np.asarray(cert["past_u"], float).reshape(-1, 1)
    past_w = np.asarray(cert["past_w"], float).reshape(-1, 1)
    problem = window_problem(system, spec, H, 0.1, cert["x_start"], past_u, past_w)
    assumption = spec.window_assumption(system, len(past_u), H)
    assert cert["assumption_satisfiable"] is True and assumption is not None
    return cert, problem, assumption, float(u[0]), past_w


def _check(cert, recorded):
    _, problem, assumption, u, past_w = recorded
    return _check_tree(cert["strategy"], cert["depth"], problem, assumption, u, past_w,
                       "test", cert["assumption_satisfiable"])


def _leaf(tree: dict, path: tuple[int, ...]) -> dict:
    node = tree
    for b in path:
        node = node["branches"][b]["child"]
    return node


def test_the_audit_passes_the_recorded_tree(recorded):
    assert _check(recorded[0], recorded) is None


def _flip_leaf(c):  # the lower cell's move answers the wrong sign
    leaf = _leaf(c["strategy"]["tree"], (0,))
    leaf["u"] = [str(-Fraction(leaf["u"][0]))]


def _gap(c):  # the lower cell stops at -1/2: (-1/2, 0) is in no cell
    c["strategy"]["tree"]["branches"][0]["hi"] = ["-1/2"]


def _gain(c):  # a gain on w_0 at the upper leaf leaves U for w_0 = 1
    leaf = _leaf(c["strategy"]["tree"], (1,))
    leaf["gain"] = [["1"]]


def _depth(c):
    c["depth"] = 2


def _depth_bool(c):
    c["depth"] = True


def _move(c):  # the root move is not the applied float
    c["strategy"]["tree"]["u"] = ["1/3"]


def _sat(c):
    c["assumption_satisfiable"] = None


def _extra_key(c):
    c["strategy"]["v"] = []


def _third_branch(c):
    br = c["strategy"]["tree"]["branches"]
    br.append(copy.deepcopy(br[1]))


@pytest.mark.parametrize("tamper, message", [
    (_flip_leaf, "verify_affine_tree refutes the tree: the formula fails for some w on the "
                 "path w_0 in ['[-1, 0]']"),
    (_gap, "do not cover W_0"),
    (_gain, "input u at step 1 leaves its set"),
    (_depth, "the record says depth 2, the tree has depth 1"),
    (_depth_bool, "the record says depth True"),
    (_move, "is not the tree's first move 1/3"),
    (_sat, "the record says assumption_satisfiable None, the exact check True"),
    (_extra_key, "malformed strategy"),
    (_third_branch, "a tree with 3 paths is not a tree of affine nodes"),
])
def test_a_tampered_tree_is_caught(recorded, tamper, message):
    cert = copy.deepcopy(recorded[0])
    tamper(cert)
    why = _check(cert, recorded)
    assert why is not None and message in why, why


def test_malformed_trees_are_refused_before_they_are_built():
    with pytest.raises(ValueError, match="deeper than the window"):
        _tree_of({"u": ["0"], "branches": [{"lo": ["0"], "hi": ["0"], "child": {
            "u": ["0"], "branches": [{"lo": ["0"], "hi": ["0"], "child": {
                "u": ["0"], "branches": []}}]}}]}, 2, "test")
    with pytest.raises(ValueError, match="keys"):
        _tree_of({"u": ["0"]}, 2, "test")
    with pytest.raises(ValueError):
        _tree_of({"u": ["1e999999"], "branches": []}, 2, "test")
    assert isinstance(_tree_of({"u": ["1/3"], "branches": []}, 1, "test"), DecisionTree)


def test_tree_paths_are_the_trees_paths():
    system, spec, steps = _run(1, 1)
    tree = _tree_of(steps[0][2].certificate.strategy["tree"], H, "test")
    paths = list(tree_paths(tree))
    assert [[n.u for n in nodes] for nodes, _ in paths] == [list(us) for us, _ in tree.paths()]
    assert [cells for _, cells in paths] == [list(c) for _, c in tree.paths()]


# ------------------------------------------------------------------- rhsim audit, end to end


def _as_tree(cert: dict, sc) -> dict:
    """A recorded affine chain rewritten as the tree of depth 1 that splits the first
    planned step's disturbance at its midpoint and plays the same chain on both halves (a
    tree of T_1 that wins wherever the chain does)."""
    from mpc.strategy import tree_json
    from synth.trees import Branch

    system = sc.system()
    past_u = np.asarray(cert["past_u"], float).reshape(-1, system.n_u)
    past_w = np.asarray(cert["past_w"], float).reshape(-1, system.n_w)
    problem = window_problem(system, sc.spec(), sc.horizon, sc.eps, cert["x_start"], past_u,
                             past_w)
    v = [[Fraction(c) for c in row] for row in cert["strategy"]["v"]]
    K = [[[Fraction(g) for g in r] for r in Kk] for Kk in cert["strategy"]["K"]]
    hp, N = len(past_u), problem.horizon

    def node(t: int) -> DecisionTree:
        if t == N - 1:
            return DecisionTree(tuple(v[t]), (), tuple(tuple(r) for r in K[t]))
        W = [problem.set_at(n, t) for n in system.disturbances]
        lo, hi = tuple(s.lo for s in W), tuple(s.hi for s in W)
        cells = [(lo, hi)]
        if t == hp:
            mid = (lo[0] + hi[0]) / 2
            cells = [(lo, (mid, *hi[1:])), ((mid, *lo[1:]), hi)]
        child = node(t + 1)
        return DecisionTree(tuple(v[t]), tuple(Branch(a, b, child) for a, b in cells),
                            tuple(tuple(r) for r in K[t]))

    return {"tree": tree_json(node(0))}


def test_rhsim_audit_rechecks_a_tree_certificate_in_a_run(tmp_path):
    from scenarios.episode import run_episode
    from scenarios.library import get_scenario
    from scripts.audit import audit_run

    sc = get_scenario("platoon").with_settings({"objective": "", "steps": "2",
                                                "plant": "model"})
    run_episode(sc, 0).write(tmp_path)
    path = tmp_path / "certificates.jsonl"
    recs = [json.loads(line) for line in path.read_text().splitlines()]
    assert recs[1]["verdict"] == "reactive" and recs[1]["certificate"]["depth"] == 0
    recs[1]["certificate"]["strategy"] = _as_tree(recs[1]["certificate"], sc)
    recs[1]["certificate"]["depth"] = 1

    def audit(recs):
        path.write_text("".join(json.dumps(r) + "\n" for r in recs))
        return audit_run(tmp_path)

    report = audit(recs)
    assert report.ok and report.passed["reactive"] == 2, report.failures
    bad = copy.deepcopy(recs)  # the upper half plays full throttle from the next step on
    upper = bad[1]["certificate"]["strategy"]["tree"]
    for _ in range(len(bad[1]["certificate"]["past_u"])):
        upper = upper["branches"][0]["child"]
    upper = upper["branches"][1]["child"]
    upper["u"] = [str(Fraction(sc.a_max))]
    upper["gain"] = [["0"] * len(r) for r in upper["gain"]]
    report = audit(bad)
    assert not report.ok
    assert any(f.startswith("step 1 (reactive): synth.exact.verify_affine_tree refutes the "
                            "tree") for f in report.failures), report.failures
    bad = copy.deepcopy(recs)
    bad[1]["certificate"]["depth"] = 0
    report = audit(bad)
    assert any("the record says depth 0, the tree has depth 1" in f
               for f in report.failures), report.failures
