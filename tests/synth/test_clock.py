"""The solve's clock reaches the encodings (synth.clock): a spent budget stops an encoding at
its first predicate instance with the timeout verdict, and solves report it as "unknown"
(stop "time"). No timed assertions: the clock is injected or already past."""

from __future__ import annotations

import time
from fractions import Fraction

import pytest
import z3

import synth
from synth import clock, smt
from synth.errors import SolverTimeout
from synth.lipschitz import lipschitz_bounds
from synth.stl import Always, And, Pred
from synth.systems import LinearSystem

N_PREDS, STEPS = 40, 6  # 240 predicate instances


def _formula():
    return And(tuple(Always(0, STEPS - 1, Pred((("x", Fraction(1)), ("y", Fraction(i))), ">=",
                                               Fraction(i % 5)))
                     for i in range(N_PREDS)))


def _trace():
    return {"x": [z3.Real(f"x{t}") for t in range(STEPS)],
            "y": [z3.Real(f"y{t}") for t in range(STEPS)]}


class FakeClock:
    """A clock that reads ``now`` and counts its reads."""

    def __init__(self, now: float = 0.0):
        self.now, self.reads = now, 0

    def __call__(self) -> float:
        self.reads += 1
        return self.now


def test_ticker_reads_the_clock_at_the_first_tick_then_every_EVERY():
    fake = FakeClock()
    t = clock.Ticker(deadline=10.0, seconds=10.0, clock=fake)
    for _ in range(3 * clock.EVERY + 1):
        t.tick()
    assert fake.reads == 4  # ticks 1, 1 + E, 1 + 2E, 1 + 3E
    fake.now = 10.0  # the deadline: the next read raises, and not before
    for _ in range(clock.EVERY - 1):
        t.tick()
    with pytest.raises(SolverTimeout) as exc:
        t.tick()
    assert exc.value.stop == "time" and "10 s used up" in str(exc.value)


ENCODERS = {
    "holds": lambda phi, tr: smt.holds(phi, tr),
    "at_least": lambda phi, tr: smt.at_least(phi, tr, Fraction(1, 10)),
    "at_least builder": lambda phi, tr: smt.at_least(phi, tr, Fraction(1, 10), terms=smt.CACHED),
    "robustness_term": lambda phi, tr: smt.robustness_term(phi, tr),
}


@pytest.mark.parametrize("name", ENCODERS)
def test_an_encoding_stops_where_the_clock_runs_out(name):
    encode, phi, tr = ENCODERS[name], _formula(), _trace()
    full = encode(phi, tr)  # outside every guard: no clock, the whole encoding
    fake = FakeClock()
    with clock.guard(5.0, 5.0, clock=fake):
        assert encode(phi, tr).eq(full)  # a guard not yet reached changes nothing
    n_reads = fake.reads
    assert n_reads == 1 + (N_PREDS * STEPS - 1) // clock.EVERY  # every instance ticked
    # spent: stops at the first instance; half-way: after the read that finds it spent
    for spent_after in (0, n_reads // 2):
        fake = FakeClock()
        fake_reads = [0]

        def reading(fake=fake, fake_reads=fake_reads, after=spent_after):
            fake_reads[0] += 1
            return 0.0 if fake_reads[0] <= after else 9.0

        with clock.guard(5.0, 5.0, clock=reading), pytest.raises(SolverTimeout) as exc:
            encode(phi, tr)
        assert exc.value.stop == "time" and "(encoding)" in str(exc.value)
        assert fake_reads[0] == spent_after + 1


def test_a_spent_guard_stops_the_lipschitz_reads(monkeypatch):
    p = _car(_big_formula())
    expect = lipschitz_bounds(p.formula, p.system, p.horizon)  # no guard: computed
    assert expect.L_u > 0
    calls = _count(monkeypatch, "synth.lipschitz.predicate_gradient")
    with clock.guard(time.perf_counter() - 1), pytest.raises(SolverTimeout) as exc:
        lipschitz_bounds(p.formula, p.system, p.horizon)
    assert calls[0] == 0
    assert exc.value.stop == "time" and "Lipschitz" in str(exc.value)


def test_nested_guards_and_budgets_keep_the_nearest_deadline():
    from synth.arena import Budget

    now = time.perf_counter()
    with clock.guard(now + 100):
        with clock.guard(now + 200):
            assert clock.deadline() == now + 100
        with clock.guard(now + 50):
            assert clock.deadline() == now + 50
        assert Budget(1000).deadline == now + 100  # ends no later than its caller's guard
        assert Budget(None).deadline == now + 100
        assert Budget(1).deadline < now + 100
    assert clock.deadline() is None
    assert Budget(None).deadline is None


# ------------------------------------------------------------------ whole solves


def _big_formula(n: int = 60) -> str:
    return " & ".join(f"G[1,10](gap + {i}*v >= {i % 7})" for i in range(n))


def _car(formula: str, horizon: int = 10):
    car = LinearSystem(A=[[1, -0.2, 0.2], [0, 1, 0], [0, 0, 1]],
                       B=[[-1 / 75], [0.2], [0]], C=[[1 / 75], [0], [0.2]],
                       states=["gap", "v", "vl"], inputs=["a"], disturbances=["al"])
    return synth.Problem(system=car, x0=[30, 20, 20], bounds={"a": [-6, 3], "al": [-1, 1]},
                         formula=formula, horizon=horizon, eps=0.1)


def _count(monkeypatch, target: str) -> list[int]:
    import importlib

    mod, name = target.rsplit(".", 1)
    if mod.endswith("._AtLeast"):  # a method of the encoder class
        m = smt._AtLeast
    else:
        m = importlib.import_module(mod)
    real, calls = getattr(m, name), [0]

    def counted(*a, **k):
        calls[0] += 1
        return real(*a, **k)

    monkeypatch.setattr(m, name, counted)
    return calls


SOLVES = [("eps-cegis", "dominant"), ("z3-direct", "dominant"), ("memoryless", "dominant"),
          ("eps-cegis", "env-dominant"), ("eps-cegis", "reactive"), ("eps-cegis", "affine")]


@pytest.mark.parametrize("method, game", SOLVES, ids=[f"{m}-{g}" for m, g in SOLVES])
def test_a_spent_budget_stops_the_encoding_with_verdict_unknown(monkeypatch, method, game):
    ok = synth.solve(_car("G[1,3](gap + v >= 1) & G[1,3](gap >= 5)", horizon=3),
                     method=method, game=game, timeout_s=60)
    assert ok.verdict != "unknown"  # the oracle: with time left the same solve decides
    p = _car(_big_formula())
    assert p.lipschitz.L_u > 0  # computed first (cached): the encodings are timed first
    preds = _count(monkeypatch, "synth.smt.linear_value")
    builder = _count(monkeypatch, "synth.smt._AtLeast._compare")  # builder form (affine)
    with clock.guard(time.perf_counter() - 1):  # the caller's clock ran out already
        res = synth.solve(p, method=method, game=game, timeout_s=60)
    assert res.verdict == "unknown" and res.stop == "time", res.reason
    assert "used up" in res.reason or "exhausted" in res.reason, res.reason
    assert preds[0] == 0 and builder[0] == 0  # no predicate instance was encoded
    assert res.controls is None and res.controls_exact is None
    assert res.game == ("affine" if game == "affine" else game)


@pytest.mark.parametrize("seed, game", [(9, "dominant"), (0, "reactive")])
def test_a_clock_that_runs_out_mid_search_keeps_what_was_found(seed, game):
    # a clock that runs out after k reads of the encoders' clock, for every k short of the
    # whole search: verdict "unknown" (stop "time") with the calls and counterexamples made
    # until then -- a prefix of the uninterrupted search's
    from scripts.bench.problems import random_game

    class Reads:
        def __init__(self, limit):
            self.n, self.limit = 0, limit

        def __call__(self):
            self.n += 1
            return 0.0 if self.n <= self.limit else 9.0

    full_clock = Reads(10**9)
    with clock.guard(5.0, 5.0, clock=full_clock):
        full = synth.solve(random_game(seed), game=game, timeout_s=60)
    assert full.verdict != "unknown" and full.oracle_calls >= 4
    kept = []
    for k in range(full_clock.n):
        cut = Reads(k)
        with clock.guard(5.0, 5.0, clock=cut):
            res = synth.solve(random_game(seed), game=game, timeout_s=60)
        assert res.oracle_calls <= full.oracle_calls
        assert len(res.counterexamples) <= len(full.counterexamples)
        for a, b in zip(res.counterexamples, full.counterexamples, strict=False):
            assert (a == b).all()
        if res.verdict != "unknown":  # the cut fell in a statistic after the answer
            assert res.verdict == full.verdict and res.stop == "decided", (k, res.reason)
            if game == "dominant" and cut.n > k:  # the worst-case robustness was cut
                assert res.robustness is None and full.robustness is not None
            continue
        assert res.stop == "time" and cut.n > k, (k, res.reason)  # stopped by the cut
        kept.append(res.oracle_calls)
    assert kept and kept == sorted(kept) and kept[-1] >= 1  # later cuts keep more
