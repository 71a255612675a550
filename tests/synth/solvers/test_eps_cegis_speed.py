"""eps-cegis on the games where it used to stall (issue 10), and its agreement with z3-direct.

No timing assertions: speed is measured by ``scripts/bench/games.py`` only. Budgets here are
generous guards (an oracle-call limit or a wall-clock limit far above the measured times).
"""

from __future__ import annotations

from fractions import Fraction

import pytest

import synth
from scripts.bench.games import random_game
from synth import solve
from synth.arena import Arena
from synth.oracles import worst_case
from synth.problem import Problem
from synth.results import SolveOptions
from synth.solvers.eps_cegis import EpsCegisOptions
from synth.systems import LinearSystem


def stall_game() -> Problem:
    """The 2-state, 2-input, H = 4 reach-avoid game of issue 10 that the old default
    (candidate="latest") could only refute by covering U with boxes."""
    sysm = LinearSystem([[Fraction(6, 5), 0], [Fraction(1, 5), 1]],
                        [[Fraction(1, 2), Fraction(1, 2)], [1, Fraction(-1, 2)]],
                        [[1], [1]], states=["x", "y"], inputs=["u1", "u2"], disturbances=["w"])
    return Problem(system=sysm, x0=[Fraction(-1, 2), 0],
                   bounds={"u1": [-1, 1], "u2": [-1, 1],
                           "w": [Fraction(-1, 4), Fraction(1, 4)]},
                   formula="G[1,4](-0.5*y >= 0) & F[1,4](0.5*y + 2*x - 2 >= 0)", horizon=4,
                   eps=Fraction(1, 20))


def test_stall_game_answers_none_and_agrees_with_z3_direct():
    P = stall_game()
    res = solve(P, timeout_s=60, options=EpsCegisOptions(max_calls=500))
    assert res.verdict == "none", res.reason
    assert res.oracle_calls <= res.oracle_call_bound
    ref = solve(P, method="z3-direct", eps=P.eps, timeout_s=60)
    assert ref.verdict == "none"


@pytest.mark.parametrize("candidate", ["latest", "all", "none"])
def test_stall_game_every_candidate_mode_stays_sound(candidate):
    # "latest" may still run out of calls here (that is the stall); it must never say dominant
    res = solve(stall_game(), options=EpsCegisOptions(candidate=candidate, max_calls=300))
    assert res.verdict in ("none", "unknown")
    assert res.oracle_calls <= res.oracle_call_bound
    if candidate == "all":
        assert res.verdict == "none"


@pytest.mark.parametrize("chunk", range(3))
def test_random_games_agree_with_z3_direct(chunk):
    decided = 0
    for seed in range(chunk * 10, chunk * 10 + 10):
        P = random_game(seed)
        res = solve(P, timeout_s=20, options=EpsCegisOptions(worst_case_robustness=False))
        ref = solve(P, method="z3-direct", eps=P.eps, timeout_s=20,
                    options=SolveOptions(worst_case_robustness=False))
        assert res.oracle_calls <= res.oracle_call_bound, seed
        if res.verdict == "dominant":
            assert synth.verify(P, res.controls_exact), seed
        if "unknown" not in (res.verdict, ref.verdict):
            # z3-direct "dominant": a controller of worst-case robustness >= eps exists, so an
            # eps-cegis "none" would break eps-completeness. eps-cegis "dominant" against
            # z3-direct "none" is allowed only for a controller winning with margin < eps.
            assert not (res.verdict == "none" and ref.verdict == "dominant"), seed
            if res.verdict == "dominant" and ref.verdict == "none":
                flat = [c for row in res.controls_exact for c in row]
                assert worst_case(Arena(P), flat) < float(P.eps), seed
            decided += 1
    assert decided >= 8
