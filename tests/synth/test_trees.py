"""Tests of synth.trees.DecisionTree: JSON round trip, policy and its errors, render,
size/depth, and the exact verifier (rejects a losing tree and a tree whose cells leave a gap)."""

from __future__ import annotations

import json
from fractions import Fraction as Fr

import pytest

from synth import Problem
from synth.oracles import verify_tree
from synth.systems import Box, Choices, LinearSystem
from synth.trees import Branch, DecisionTree, PolicyError, TreeError


def crps_tree(split=Fr(5, 8), u1_hi=1) -> DecisionTree:
    return DecisionTree((1,), (Branch((0,), (split,), DecisionTree((0,))),
                               Branch((split,), (1,), DecisionTree((u1_hi,)))))


@pytest.fixture(scope="module")
def crps():
    return Problem.from_toml("scenarios/games/rps_continuous_dynamics.toml")


def test_json_form_and_exact_round_trip():
    t = DecisionTree((Fr(1, 3),), (Branch((0,), (Fr(5, 8),), DecisionTree((0.5,))),
                                   Branch((Fr(5, 8),), (1,), DecisionTree((1,)))))
    js = t.to_json()
    assert js == {"u": ["1/3"], "branches": [
        {"lo": [0], "hi": [0.625], "child": {"u": [0.5], "branches": []}},
        {"lo": [0.625], "hi": [1], "child": {"u": [1], "branches": []}}]}
    back = DecisionTree.from_json(json.loads(json.dumps(js)))
    assert back == t and back.u == (Fr(1, 3),)
    with pytest.raises(TreeError):
        DecisionTree.from_json({"u": [0], "branches": [{"lo": [0]}]})
    with pytest.raises(TreeError):
        DecisionTree.from_json([1, 2])
    with pytest.raises(TreeError):
        Branch((1,), (0,), DecisionTree((0,)))  # empty cell


def test_size_depth_render_and_chain():
    t = crps_tree()
    assert (t.size, t.depth, t.leaves) == (3, 2, 2)
    assert t.render() == ("u0 = 1\n  if w0 in [0, 0.625]: u1 = 0\n"
                          "  if w0 in [0.625, 1]: u1 = 1")
    assert "a0 = 1" in t.render(inputs=["a"], disturbances=["al"])
    c = DecisionTree.chain([(1,), (2,), (3,)], [[Box(0, 1)], [Box(-1, 1)], [Box(0, 1)]])
    assert c.is_chain() and c.depth == 3 and c.chain_controls() == ((1,), (2,), (3,))
    assert not t.is_chain()
    with pytest.raises(TreeError):
        t.chain_controls()


def test_policy_and_its_errors():
    t = crps_tree()
    assert t.policy([]) == (1,)
    assert t.policy([0.3]) == (0,)
    assert t.policy([[0.9]]) == (1,)
    assert t.policy([Fr(5, 8)]) == (0,)  # a shared boundary takes the first branch
    with pytest.raises(PolicyError, match="outside every branch"):
        t.policy([1.5])
    with pytest.raises(PolicyError, match="too long"):
        t.policy([0.1, 0.2])
    with pytest.raises(PolicyError, match="entries"):
        t.policy([[0.1, 0.2]])


def test_verify_accepts_the_papers_tree_and_rejects_wrong_ones(crps):
    assert verify_tree(crps_tree(), crps)
    why = []
    # i_2 = P loses to j_1 in P
    assert not verify_tree(crps_tree(u1_hi=0), crps, reason=why)
    assert "refuting" in why[0]
    gap = DecisionTree((1,), (Branch((0,), (Fr(1, 2),), DecisionTree((0,))),
                              Branch((Fr(5, 8),), (1,), DecisionTree((1,)))))
    why = []
    assert not verify_tree(gap, crps, reason=why)  # (1/2, 5/8) is uncovered
    assert "cover" in why[0]
    assert not verify_tree(DecisionTree((1,)), crps)  # too shallow
    assert not verify_tree(DecisionTree((2,), crps_tree().branches), crps)  # u0 outside U


def test_verify_coverage_of_finite_and_two_dimensional_sets():
    # finite disturbances: every choice must be in some cell
    sysm = LinearSystem([[0]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    p = Problem(system=sysm, x0=[0], bounds={"u": [-2, 2], "w": Choices((-1, 0, 1))},
                formula="G[2,2](x >= -3 & x <= 3)", horizon=2)
    ok = DecisionTree((0,), (Branch((-1,), (0,), DecisionTree((0,))),
                             Branch((1,), (1,), DecisionTree((0,)))))
    assert verify_tree(ok, p)
    missing = DecisionTree((0,), (Branch((-1,), (-1,), DecisionTree((0,))),
                                  Branch((1,), (1,), DecisionTree((0,)))))
    assert not verify_tree(missing, p)
    # two disturbances: the Z3 coverage query
    sys2 = LinearSystem([[0]], [[1]], [[1, 1]], states=["x"], inputs=["u"],
                        disturbances=["w1", "w2"])
    p2 = Problem(system=sys2, x0=[0], bounds={"u": [-2, 2], "w1": [0, 1], "w2": [0, 1]},
                 formula="G[2,2](x >= -5 & x <= 5)", horizon=2)
    leaf = DecisionTree((0,))
    quads = [((0, 0), (Fr(1, 2), 1)), ((Fr(1, 2), 0), (1, 1))]
    assert verify_tree(DecisionTree((0,), tuple(Branch(lo, hi, leaf) for lo, hi in quads)),
                       p2)
    holes = [((0, 0), (Fr(1, 2), Fr(1, 2))), ((Fr(1, 2), 0), (1, 1))]
    assert not verify_tree(
        DecisionTree((0,), tuple(Branch(lo, hi, leaf) for lo, hi in holes)), p2)


def test_json_round_trip_is_exact_for_binary_values_and_short_decimals():
    # json_num writes a float only when from_json (shortest repr) reads back the same number
    import json
    from fractions import Fraction

    from synth.trees import DecisionTree

    for x in (Fraction(1, 10), Fraction(0.1), Fraction(11, 16), Fraction(1, 3), Fraction(-5)):
        t = DecisionTree((x,))
        back = DecisionTree.from_json(json.loads(json.dumps(t.to_json())))
        assert back.u == (x,), x


def test_policy_reads_an_observed_float_as_its_binary_value():
    from fractions import Fraction

    from synth.trees import Branch, DecisionTree

    # cells split exactly at 1/10: the float 0.1 (just above 1/10) is in the upper cell
    lo, hi = DecisionTree((Fraction(-1),)), DecisionTree((Fraction(1),))
    root = DecisionTree((Fraction(0),), (Branch((Fraction(-1),), (Fraction(1, 10),), lo),
                                         Branch((Fraction(1, 10),), (Fraction(1),), hi)))
    assert root.policy([0.1]) == (Fraction(1),)
    assert root.policy([Fraction(1, 10)]) == (Fraction(-1),)  # on the boundary: first cell
