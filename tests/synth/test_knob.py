"""The tunability knob of the reactive solver (ReactiveOptions.reactivity: the paper's game
with k revealed stages) and the pure data of D behind ``rhsim games``."""

from __future__ import annotations

from math import comb

import pytest

from synth import Problem, ReactiveOptions, Verdict, solve
from synth.errors import InputError, SynthError
from synth.games import (
    dominant,
    fully_reactive,
    initial_game,
    is_causal,
    k_reactive,
    order_preserving,
    revealed,
    transitions,
)
from synth.trees import DecisionTree

RPS = "scenarios/games/rps_reactive.toml"

# u_t must copy the previous disturbance: i' = u, j' = w, so at step t+1 i = u_t, j = w_t;
# "i at step t+1 equals j at step t" for t = 1..T. COPY1 asks it for u_1 only (won with one
# revealed stage), COPY2 for u_1 and u_2 (needs two).
COPY = """
[system]
states = ["i", "j"]
inputs = ["u"]
disturbances = ["w"]
A = [[0, 0], [0, 0]]
B = [[1], [0]]
C = [[0], [1]]
x0 = [0, 0]

[bounds]
u = {{ choices = [0, 1] }}
w = {{ choices = [0, 1] }}

[spec]
horizon = 3
formula = "G[1,{T}]((j <= 0.5 -> G[1,1](i <= 0.5)) & (j >= 0.5 -> G[1,1](i >= 0.5)))"

[synth]
eps = 0.25
"""


def _copy(tmp_path, T: int) -> Problem:
    f = tmp_path / f"copy{T}.toml"
    f.write_text(COPY.format(T=T))
    return Problem.from_toml(str(f))


def _branching_depths(tree: DecisionTree, depth: int = 0) -> set[int]:
    """Depths of the nodes with more than one branch."""
    out = {depth} if len(tree.branches) > 1 else set()
    for b in tree.branches:
        out |= _branching_depths(b.child, depth + 1)
    return out


def _chain_below(tree: DecisionTree, k: int, depth: int = 0) -> bool:
    if depth >= k and len(tree.branches) > 1:
        return False
    return all(_chain_below(b.child, k, depth + 1) for b in tree.branches)


# =========================================================================== D, pure data


@pytest.mark.parametrize("H", [1, 2, 3, 4])
def test_k_reactive_spans_dominant_to_fully_reactive(H):
    assert k_reactive(H, 0) == dominant(H)
    assert k_reactive(H, H - 1) == fully_reactive(H)
    for k in range(H):
        g = k_reactive(H, k)
        assert is_causal(g) and revealed(g) == k and g in set(order_preserving(H))
    with pytest.raises(SynthError):
        k_reactive(H, H)


@pytest.mark.parametrize("H", [1, 2, 3, 4, 5])
def test_transitions_reach_2_to_the_H_minus_1_nodes(H):
    trans = transitions(H)
    nodes = {t.src for t in trans}
    assert len(nodes) == 2 ** H - 1 and len(trans) == 2 * len(nodes)
    assert {t.src.game for t in trans} <= set(order_preserving(H))
    assert initial_game(H) in {n.game for n in nodes}
    assert dominant(H) in {n.game for n in nodes}
    assert fully_reactive(H) in {n.game for n in nodes}
    assert len(list(order_preserving(H))) == comb(2 * H, H)


# =========================================================================== the knob


def test_rps_reactivity_0_has_no_reactive_win():
    p = Problem.from_toml(RPS)
    res = solve(p, game="reactive", options=ReactiveOptions(reactivity=0))
    assert res.verdict in (Verdict.NONE, Verdict.DOMINANT)
    assert res.verdict == Verdict.NONE  # RPS is won only reactively
    assert res.tree is None
    assert "at most 0 revealed stages" in res.reason and "PathToBot" in res.reason


@pytest.mark.parametrize("reactivity", [None, 1])
def test_rps_full_reactivity_gives_the_reactive_tree(reactivity):
    p = Problem.from_toml(RPS)
    res = solve(p, game="reactive", options=ReactiveOptions(reactivity=reactivity))
    assert res.verdict == Verdict.REACTIVE
    assert res.tree is not None and _branching_depths(res.tree) == {0}
    assert "UpdateReact" in res.reason


def test_reactivity_k_tree_is_a_chain_below_depth_k(tmp_path):
    one = _copy(tmp_path, 1)  # u_1 = w_0: one revealed stage is enough
    for k in (1, 2):
        res = solve(one, game="reactive", options=ReactiveOptions(reactivity=k))
        assert res.verdict == Verdict.REACTIVE, res.reason
        assert _chain_below(res.tree, k) and res.tree.depth == 3  # u0, u1, u2
        assert _branching_depths(res.tree) == {0}
    assert solve(one, game="reactive",
                 options=ReactiveOptions(reactivity=0)).verdict == Verdict.NONE
    two = _copy(tmp_path, 2)  # u_1 = w_0 and u_2 = w_1: needs both reveals
    r1 = solve(two, game="reactive", options=ReactiveOptions(reactivity=1))
    assert r1.verdict == Verdict.NONE and r1.tree is None
    assert "at most 1 revealed stages" in r1.reason
    r2 = solve(two, game="reactive", options=ReactiveOptions(reactivity=2))
    assert r2.verdict == Verdict.REACTIVE
    assert _branching_depths(r2.tree) == {0, 1} and _chain_below(r2.tree, 2)


@pytest.mark.parametrize("bad", [-1, True, 1.5, "1"])
def test_bad_reactivity_values(bad):
    with pytest.raises(InputError):
        ReactiveOptions(reactivity=bad)


def test_reactivity_above_H_minus_1_is_refused():
    p = Problem.from_toml(RPS)
    with pytest.raises(InputError, match=r"0\.\.1"):
        solve(p, game="reactive", options=ReactiveOptions(reactivity=2))
