"""Tests of synth.games: the order-preserving games, the causal subset, extend/reveal, and the
transition system D with its 2H bound (Sec. 4), on the pure graph (no solver)."""

from __future__ import annotations

import itertools
import math
import random

import pytest

from synth.errors import SynthError
from synth.games import (
    BOTTOM,
    CAUSAL,
    Game,
    dominant,
    extend,
    fully_reactive,
    initial_game,
    initial_node,
    is_causal,
    is_order_preserving,
    order_preserving,
    reveal,
    walk,
)

# =========================================================================== games


@pytest.mark.parametrize("H", range(0, 6))
def test_order_preserving_count_and_causal_count(H):
    games = list(order_preserving(H))
    assert len(games) == math.comb(2 * H, H) == len(set(games))
    assert all(is_order_preserving(g) for g in games)
    # causal interleavings (u_k before w_k for all k) are ballot sequences: Catalan(H)
    assert sum(is_causal(g) for g in games) == math.comb(2 * H, H) // (H + 1)


def test_game_text_round_trip_and_named_games():
    g = fully_reactive(2)
    assert str(g) == "∃u0 ∀w0 ∃u1 ∀w1"
    assert Game.parse(str(g)) == g == Game.parse("Eu0 Aw0 Eu1 Aw1")
    assert str(dominant(2)) == "∃u0 ∃u1 ∀w0 ∀w1"
    assert str(initial_game(3)) == "∃u0 ∀w0 ∀w1 ∀w2 ∃u1 ∃u2"
    assert is_causal(dominant(3)) and is_causal(fully_reactive(3))
    assert not is_causal(initial_game(2))
    with pytest.raises(SynthError):
        Game.parse("∃x0")
    with pytest.raises(SynthError):
        Game((("E", "u", 0), ("E", "u", 0)))


def test_extend_and_reveal_as_the_paper_defines():
    q = initial_game(3)  # ∃u0 ∀w0 ∀w1 ∀w2 ∃u1 ∃u2
    assert str(extend(q, 0)) == "∃u0 ∃u1 ∀w0 ∀w1 ∀w2 ∃u2"
    assert str(extend(extend(q, 0), 1)) == "∃u0 ∃u1 ∃u2 ∀w0 ∀w1 ∀w2"
    # reveal moves the environment moves of rounds < k after u_k to just before u_k
    assert str(reveal(extend(q, 0), 1)) == "∃u0 ∀w0 ∃u1 ∀w1 ∀w2 ∃u2"
    assert str(reveal(dominant(3), 2)) == "∃u0 ∃u1 ∀w0 ∀w1 ∃u2 ∀w2"
    assert reveal(fully_reactive(3), 2) == fully_reactive(3)  # nothing left to reveal


def _check_path(path, H):
    assert 1 <= len(path) <= 2 * H
    assert path[0].src == initial_node(H)
    assert path[-1].dst.sink in (BOTTOM, CAUSAL)
    assert all(not t.dst.sink for t in path[:-1])
    for t in path:  # Lemma AlphaMonotonic: alpha never increases, by at most 1 per edge
        assert t.dst.alpha <= t.src.alpha
        assert t.dst.sink or t.src.alpha - t.dst.alpha <= 1
        assert is_order_preserving(t.src.game)
        if t.dst.sink == CAUSAL:
            assert t.label and is_causal(t.src.game)
    for a, b in itertools.pairwise(path):  # Lemma TwoFalseEdge
        if not a.label and not b.label:
            assert b.dst.sink == BOTTOM


@pytest.mark.parametrize("H", range(1, 6))
def test_walk_reaches_a_sink_within_2H_for_every_label_sequence(H):
    # a deterministic oracle's walk is fixed by the labels it gives along the path, so all
    # 2^(2H) label sequences cover every boolean oracle
    seen = set()
    for bits in itertools.product((False, True), repeat=2 * H):
        it = iter(bits)
        path = walk(lambda q, it=it: next(it), H)
        _check_path(path, H)
        seen.add(tuple(t.label for t in path))
    assert (True,) * H in seen  # extend all the way to the dominant game, then ℂ


@pytest.mark.parametrize("H", range(1, 6))
def test_walk_with_random_game_oracles(H):
    rng = random.Random(H)
    games = list(order_preserving(H))
    for _ in range(300):
        table = {g: rng.random() < 0.5 for g in games}
        _check_path(walk(table.__getitem__, H), H)


def test_walk_with_a_monotone_oracle_finds_the_fully_reactive_game():
    # a game is won iff it gives the system at least as much information as fully reactive
    H = 3

    def oracle(q):
        return all(q.pos("w", j) < q.pos("u", k) for k in range(H) for j in range(k))

    path = walk(oracle, H)
    assert path[-1].dst.sink == CAUSAL and path[-1].src.game == fully_reactive(H)
