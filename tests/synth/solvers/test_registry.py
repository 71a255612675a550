"""The solver registry and contract (synth.solvers.registry, synth.solvers.base).

Oracles: brute force over the finite input set against the vertices of the disturbance box
(the dynamics are linear and the constraints on x a box, so the worst disturbance sequence of
a fixed input sequence is a vertex sequence), and synth.exact.verify on every returned plan.
"""

from __future__ import annotations

import itertools
from fractions import Fraction

import pytest

import synth
from synth.errors import InputError, InputTypeError, InternalError
from synth.exact import verify
from synth.problem import Problem
from synth.results import GameKind, SolveOptions, Stop, SynthResult, Verdict
from synth.solvers import registry
from synth.solvers.base import Offer, Solver, UnknownSolverError
from synth.systems import LinearSystem

SYS = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
CHOICES = (-1, 0, 1)


def _game(w: float, bound: float, H: int) -> Problem:
    """x' = x + u + w from x = 1, u in {-1, 0, 1}, |w| <= w: keep |x| <= bound at 1..H."""
    return Problem(system=SYS, x0=[1], bounds={"u": {"choices": list(CHOICES)},
                                               "w": [-w, w]},
                   formula=f"G[1,{H}](x <= {bound} & x >= -{bound})", horizon=H, eps=0.1)


GAMES = {"a plan wins": (_game(0.5, 1.2, 2), 0.5, 1.2),
         "nothing wins": (_game(2, 1, 1), 2, 1)}


def _wins(us, w: float, bound: float) -> bool:
    """Brute force: the plan ``us`` keeps |x| <= bound against every vertex sequence."""
    for ws in itertools.product((-w, w), repeat=len(us)):
        x = Fraction(1)
        for u, d in zip(us, ws, strict=True):
            x += u + Fraction(d)
            if abs(x) > Fraction(bound):
                return False
    return True


@pytest.mark.parametrize("game", list(GAMES))
def test_every_registered_method_solves_a_small_game_and_they_agree(game):
    problem, w, bound = GAMES[game]
    exists = any(_wins(us, w, bound) for us in itertools.product(CHOICES, repeat=problem.horizon))
    verdicts = {}
    for name in registry.names():
        solver = registry.get(name)
        res = solver.solve(problem, solver.games[0], timeout_s=60)
        assert isinstance(res, SynthResult) and res.stop == Stop.DECIDED, (name, res.reason)
        verdicts[name] = res.verdict
        if res.verdict == Verdict.DOMINANT:
            plan = [row[0] for row in res.controls_exact]
            assert _wins(plan, w, bound) and verify(problem, res.controls_exact), name
    want = Verdict.DOMINANT if exists else Verdict.NONE
    assert set(verdicts.values()) == {want}, verdicts


def test_the_names():
    assert registry.names(GameKind.DOMINANT) == synth.METHODS  # the open-loop algorithms
    assert registry.names(GameKind.AFFINE) == ("affine",)
    assert set(registry.names()) == {*synth.METHODS, "affine"}


def test_unknown_names_are_a_typed_error_listing_the_known_ones():
    with pytest.raises(UnknownSolverError) as err:
        registry.get("bogus")
    assert isinstance(err.value, InputError) and isinstance(err.value, ValueError)
    assert err.value.name == "bogus" and err.value.known == registry.names()
    assert "eps-cegis, naive, memoryless, z3-direct, affine" in str(err.value)
    with pytest.raises(InputError, match="unknown method 'bogus'"):
        synth.solve(GAMES["a plan wins"][0], method="bogus")
    # a method that does not decide the game: the error lists those that do
    with pytest.raises(UnknownSolverError, match="game 'dominant'") as err:
        registry.for_game(GameKind.DOMINANT, "affine")
    assert err.value.known == synth.METHODS
    with pytest.raises(InputTypeError):  # each method checks its options' type
        synth.solve(GAMES["a plan wins"][0], method="naive", options=synth.EpsCegisOptions())


class _Constant(Solver):
    """A method that plays u = 0 at every step, without checking anything."""

    name, games, options_type = "constant-zero", (GameKind.DOMINANT,), SolveOptions

    def solve(self, problem, game, eps=None, *, timeout_s=None, options=None, seed=0):
        plan = tuple((Fraction(0),) for _ in range(problem.horizon))
        return SynthResult(verdict=Verdict.DOMINANT, method=self.name, game=str(game),
                           controls_exact=plan)

    def options_from(self, offer):
        return SolveOptions()


def test_a_new_method_is_one_registration():
    registry.register(_Constant())
    try:
        assert "constant-zero" in registry.names(GameKind.DOMINANT)
        res = synth.solve(GAMES["a plan wins"][0], method="constant-zero")
        assert res.method == "constant-zero" and res.controls_exact == ((0,), (0,))
        with pytest.raises(InternalError, match="already registered"):
            registry.register(_Constant())
    finally:
        registry.unregister("constant-zero")
    with pytest.raises(UnknownSolverError):
        registry.get("constant-zero")


def test_a_budget_that_runs_out_is_a_typed_stop():
    problem = Problem(system=SYS, x0=[1], bounds={"u": [-1, 1], "w": [-0.5, 0.5]},
                      formula="G[1,3](x <= 1.2 & x >= -1.2)", horizon=3, eps=0.1)
    offer = Offer(max_calls=1)
    for name in ("eps-cegis", "affine"):
        solver = registry.get(name)
        res = solver.solve(problem, solver.games[0], options=solver.options_from(offer))
        assert (res.verdict, res.stop) == (Verdict.UNKNOWN, Stop.CALLS), (name, res.reason)
    res = synth.solve(problem, method="memoryless",
                      options=synth.MemorylessOptions(max_rounds=1))
    assert (res.verdict, res.stop) == (Verdict.UNKNOWN, Stop.CALLS), res.reason


def test_each_method_takes_what_it_can_use_of_an_offer():
    offer = Offer(hints=[[[0], [0]]], warm=(), max_calls=7, winner_only=True)
    assert registry.get("eps-cegis").uses() == {"hints", "warm", "max_calls", "cache"}
    o = registry.get("eps-cegis").options_from(offer)
    assert (o.max_calls, list(o.hints), o.reverify, o.worst_case_robustness) == \
        (7, [[[0], [0]]], False, False)
    for name in ("naive", "memoryless", "z3-direct"):
        solver = registry.get(name)
        o = solver.options_from(offer)
        assert type(o) is solver.options_type and not o.reverify and solver.uses() == set()
        assert solver.cache(GAMES["a plan wins"][0]) is None
    o = registry.get("affine").options_from(offer)
    assert (o.max_calls, o.open_loop_stage, o.reverify) == (7, False, False)
    # the encoding cache is kept while it fits and replaced when it does not
    solver, p = registry.get("eps-cegis"), GAMES["a plan wins"][0]
    cache = solver.cache(p)
    assert cache is not None and solver.cache(p, cache) is cache
    assert solver.cache(_game(0.5, 1.2, 4), cache) is not cache
