"""The loop's choice between a certified open-loop plan and a reactive strategy by the
objective (docs/design.md, section "Choosing between a plan and a strategy").

The game ("go or wait"): the ego's lateral position ``y`` (``y' = y + u``, ``u in [-1, 1]``,
from ``y0 = -1/2``) and ``g`` (``g' = w``, ``w in [-1, 1]``: what the target-lane car just
did, ``w > 0`` closing the gap); the goal (``Spec.preferred``, a hint) is ``u = 1``, the
safe action steers back (``u = -1`` once ``y > 0``). The guarantee, at each step: not
committed (``y <= 0``), or the gap is not closing (``g <= 1/4``) or abort back (``y + u <=
0``); and not committed, or the gap is not opening (``g >= -1/4``) or go on (``y + u >=
1/2``): once committed, the move must answer ``w``, so no plan commits. The objective is
``abs(y - 2)`` (reach the target) along the nominal run, ``w`` at its midpoint 0.

Oracles: brute force over a grid of the moves and of the disturbance (exact rationals, by
hand, no rhsim code), and Z3's quantified query written here directly: the best plan goes
only to the edge (``u0 = 1/2``, cost 3) -- committing would leave it no abort for a closing
gap -- while a depth-1 tree commits (``u0 = 1``), goes on in the lower half of ``w_0`` (the
nominal branch) and aborts in the upper one, at nominal cost 2. The loop must apply the tree's
move, record both candidates with their exact costs, and the tree's recorded cost must be
the objective evaluated by hand along the nominal path.
"""

from __future__ import annotations

import itertools
import json
from fractions import Fraction as F

import numpy as np
import z3

from mpc.loop import Decision, RecedingHorizon, RHCConfig, Spec
from mpc.records import Candidate
from scenarios.episode import step_json
from synth.objective import parse_objective
from synth.parser import parse
from synth.systems import LinearSystem

GUARANTEE = ("((y <= 0) | (g <= 0.25) | (y + u <= 0)) & "
             "((y <= 0) | (g >= -0.25) | (y + u >= 0.5))")
Y0 = F(-1, 2)
GRID = [F(k, 8) for k in range(-8, 9)]  # u and w in [-1, 1], steps of 1/8


def game(objective: str | None = "abs(y - 2)"):
    system = LinearSystem([[1, 0], [0, 0]], [[1], [0]], [[0], [1]], states=["y", "g"],
                          inputs=["u"], disturbances=["w"])
    obj = None if objective is None else parse_objective(
        objective, states=["y", "g"], inputs=["u"], disturbances=["w"])
    spec = Spec(guarantee=parse(GUARANTEE), bounds={"u": [-1, 1], "w": [-1, 1]},
                safe_action=lambda x: np.array([-1.0 if x[0] > 0 else 0.0]),
                preferred=lambda x, H: np.ones((H, 1)), objective=obj)  # the goal: go
    return system, spec


def ok(y, g, u) -> bool:
    return (y <= 0 or g <= F(1, 4) or y + u <= 0) and (y <= 0 or g >= -F(1, 4) or y + u >= F(1, 2))


def cost(u0, u1) -> F:
    """abs(y - 2) at steps 1 and 2 along the nominal run (by hand)."""
    y1 = Y0 + u0
    return abs(y1 - 2) + abs(y1 + u1 - 2)


def best_plan() -> tuple[F, F]:
    """The cheapest open-loop plan on the grid that keeps the guarantee for every w_0 of the
    grid (w_1 is read by nothing), and its first move."""
    wins = [(cost(u0, u1), u0) for u0, u1 in itertools.product(GRID, GRID)
            if ok(Y0, F(0), u0) and all(ok(Y0 + u0, w, u1) for w in GRID)]
    return min(wins)


def best_tree() -> tuple[F, F]:
    """The cheapest depth-1 tree on the grid (u0; u1 on w_0 <= 0, the nominal branch; u1 on
    w_0 >= 0), its cost along the nominal path (w_0 = 0: the first listed cell, the lower)."""
    wins = [(cost(u0, lo), u0) for u0, lo, hi in itertools.product(GRID, GRID, GRID)
            if ok(Y0, F(0), u0) and all(ok(Y0 + u0, w, lo) for w in GRID if w <= 0)
            and all(ok(Y0 + u0, w, hi) for w in GRID if w >= 0)]
    return min(wins)


def test_the_premise_by_brute_force_and_z3():
    plan_cost, plan_u0 = best_plan()
    tree_cost, tree_u0 = best_tree()
    assert (plan_cost, plan_u0) == (3, F(1, 2))  # the plan waits at the edge
    assert (tree_cost, tree_u0) == (2, 1)  # the tree commits and goes on the nominal branch
    # Z3 directly, over the reals: no plan that wins for every w_0 costs less than 3
    u0, u1, w = z3.Reals("u0 u1 w")
    y1 = z3.RealVal(Y0) + u0

    def holds(y, g, u):
        return z3.And(z3.Or(y <= 0, g <= z3.RealVal(F(1, 4)), y + u <= 0),
                      z3.Or(y <= 0, g >= -z3.RealVal(F(1, 4)), y + u >= z3.RealVal(F(1, 2))))

    s = z3.Solver()
    s.add(u0 >= -1, u0 <= 1, u1 >= -1, u1 <= 1, holds(z3.RealVal(Y0), z3.RealVal(0), u0),
          z3.ForAll([w], z3.Implies(z3.And(w >= -1, w <= 1), holds(y1, w, u1))),
          z3.If(y1 >= 2, y1 - 2, 2 - y1) + z3.If(y1 + u1 >= 2, y1 + u1 - 2, 2 - y1 - u1) < 3)
    assert s.check() == z3.unsat


def _first(objective="abs(y - 2)", depth=1):
    system, spec = game(objective)
    rhc = RecedingHorizon(system, spec, RHCConfig(horizon=2, eps=0.05, budget=5.0,
                                                  reactive_depth=depth, history=0))
    x = np.array([float(Y0), 0.0])
    rhc.reset(x)
    return rhc.act(x)


def test_the_loop_applies_the_tree_when_it_is_cheaper_along_the_nominal_path():
    u, rec = _first()
    assert rec.verdict == Decision.REACTIVE and rec.candidate == Candidate.BRANCH_PLANS
    assert rec.certificate.depth == 1
    plan, tree = rec.compared
    assert plan.tier == Decision.DOMINANT and plan.depth is None and not plan.applied
    assert tree.tier == Decision.REACTIVE and tree.depth == 1 and tree.applied
    # the tree's move is applied; the plan's would have been another (it waits at the edge)
    tree_dt = rec.certificate.strategy["tree"]
    assert float(u[0]) == float(F(tree_dt["u"][0]))
    assert tree.u == (float(u[0]),) and plan.u != tree.u and plan.u[0] <= 0.5
    # the recorded cost of the tree is the objective by hand along its nominal path: w_0 = 0
    # (the midpoint) lies in both closed halves; the first listed (the lower) is taken
    lower = tree_dt["branches"][0]
    assert F(lower["lo"][0]) == -1 and F(lower["hi"][0]) == 0
    u0, u1 = F(tree_dt["u"][0]), F(lower["child"]["u"][0])
    assert tree.cost == cost(u0, u1)
    # lower than the plan's, and than any plan's (brute force, Z3 above): the tree pays off
    assert tree.cost < plan.cost and plan.cost >= best_plan()[0] - F(1, 100)
    assert tree.cost < best_plan()[0]
    # the record as certificates.jsonl holds it
    line = json.loads(json.dumps(step_json(rec)))
    assert [c["applied"] for c in line["compared"]] == [False, True]
    assert F(line["compared"][1]["cost"]) == tree.cost


def test_without_an_objective_or_trees_nothing_is_compared():
    for objective, depth in ((None, 1), ("abs(y - 2)", 0)):
        u, rec = _first(objective, depth)
        assert rec.verdict == Decision.DOMINANT and rec.compared == ()
        assert "compared" not in step_json(rec)


def test_a_tie_goes_to_the_plan():
    # abs(g) reads only the disturbance: every candidate costs 0 along the nominal run
    u, rec = _first("abs(g)")
    assert rec.verdict == Decision.DOMINANT
    assert len(rec.compared) == 2 and rec.compared[0].applied and not rec.compared[1].applied
    assert rec.compared[0].cost == rec.compared[1].cost == 0
    assert tuple(float(v) for v in u) == rec.compared[0].u
