"""The fast path of the admitted checks (:mod:`synth.conjunctive`, ``synth.admitted.
_fast_witness``) against independent oracles.

Oracles: the exact robustness by the definitions (:func:`synth.reference.robustness_exact`
over the exact run, :func:`synth.arena.exact_trace`) for the compiled rows; Z3 asked the
same question directly (:func:`synth.exact.satisfiable` on the tightened formula over the
shrunk sets) for :func:`admits_ball` and :func:`admits_prefix` on seeded random windows and
conjunctive assumptions, with balls that fit and balls that do not.
"""

from __future__ import annotations

import itertools
import math
import random
from fractions import Fraction

import pytest

from synth import parse
from synth.admitted import (
    _any_controls,
    _fast_witness,
    _witness,
    admits_ball,
    admits_prefix,
    env_lipschitz,
    tighten,
)
from synth.arena import exact_trace
from synth.conjunctive import rows
from synth.exact import satisfiable
from synth.problem import Problem
from synth.reference import robustness_exact, satisfied_naive
from synth.stl import read_times
from synth.systems import Box, LinearSystem

# vl' = vl + al/5, s' = s + vl/5 + d/10 (environment states), v' = v + a/5 (the ego)
ENV = LinearSystem([[1, 0, 0], [Fraction(1, 5), 1, 0], [0, 0, 1]],
                   [[0], [0], [Fraction(1, 5)]],
                   [[Fraction(1, 5), 0], [0, Fraction(1, 10)], [0, 0]],
                   states=("vl", "s", "v"), inputs=("a",), disturbances=("al", "d"))
LEAD = LinearSystem([[1]], [[0]], [["1/5"]], states=["vl"], inputs=["a"], disturbances=["al"])


def _atom(rng: random.Random, hi_t: int) -> str:
    """A random linear predicate over the environment's signals, under a random window."""
    c1, c2 = rng.choice([1, 2, -1, Fraction(1, 2)]), rng.choice([0, 1, -1])
    op = rng.choice([">=", "<=", ">", "<"])
    k = Fraction(rng.randint(-40, 40), rng.choice([1, 2, 4]))
    lhs = rng.choice([f"{c1}*vl + {c2}*s", f"{c1}*vl", f"{c1}*al + {c2}*d", f"{c1}*s"])
    a = rng.randint(0, hi_t)
    b = rng.randint(a, hi_t)
    kind = rng.choice(["G", "G", "F1", "not-or", "plain"])
    atom = f"({lhs} {op} {k})"
    if kind == "G":
        return f"G[{a},{b}]{atom}"
    if kind == "F1":
        return f"F[{a},{a}]{atom}"
    if kind == "not-or":
        return f"!(F[{a},{b}]!{atom} | !{atom})"
    return atom


def _window(rng: random.Random, N: int, hp: int) -> Problem:
    step_bounds = {}
    for t in range(hp):
        step_bounds[("a", t)] = Box(*(2 * [Fraction(rng.randint(-4, 4), 4)]))
        for n in ("al", "d"):
            step_bounds[(n, t)] = Box(*(2 * [Fraction(rng.randint(-8, 8), 8)]))
    if hp < N and rng.random() < 0.3:  # a narrower set at one free step (not shrunk)
        lo = Fraction(rng.randint(-8, 16), 8)
        step_bounds[("d", rng.randint(hp, N - 1))] = Box(lo, lo + Fraction(rng.randint(1, 8), 8))
    x0 = [Fraction(rng.randint(-20, 20), rng.choice([1, 3])),
          Fraction(rng.randint(-20, 20)), Fraction(rng.randint(0, 10))]
    return Problem(system=ENV, x0=x0, bounds={"a": [-1, 1], "al": [-2, 2], "d": [-1, 3]},
                   formula="v <= 100", horizon=N, eps=0.1, step_bounds=step_bounds)


def _cases(seed: int, n: int):
    rng = random.Random(seed)
    for _ in range(n):
        N = rng.randint(2, 6)
        hp = rng.randint(0, N - 1)
        phi = parse(" & ".join(_atom(rng, N - 1) for _ in range(rng.randint(1, 3))))
        yield rng, _window(rng, N, hp), hp, phi


def _trace_values(rng, problem):
    u = [[Fraction(rng.randint(-4, 4), 4)] for _ in range(problem.horizon)]
    w = [[Fraction(rng.randint(-16, 16), 8), Fraction(rng.randint(-8, 24), 8)]
         for _ in range(problem.horizon)]
    return u, w


def test_rows_are_the_robustness():
    # min over the compiled rows == the robustness by the definitions, on random runs
    seen = 0
    for rng, problem, _, phi in _cases(1, 60):
        R = rows(phi, ENV, problem.horizon)
        assert R is not None, phi
        for _ in range(3):
            u, w = _trace_values(rng, problem)
            rho = robustness_exact(phi, exact_trace(ENV, list(problem.x0), u, w), 0)
            z = [*problem.x0, *(r[0] for r in u), *(v for r in w for v in r)]
            for d in (rho, rho - Fraction(1, 10**9), rho + Fraction(1, 10**9)):
                assert R.holds(z, d, strict=False) == (rho >= d), (phi, d, rho)
                assert R.holds(z, d, strict=True) == (rho > d), (phi, d, rho)
            # each predicate as written: the Boolean semantics by the definitions
            trace = exact_trace(ENV, list(problem.x0), u, w)
            sat = satisfied_naive(phi, trace, 0)
            assert R.holds(z, Fraction(0), None) == sat, (phi, rho)
            seen += 1
    assert seen == 180
    # at ties (margin exactly 0) the predicates as written decide: vl stays 2 (al = 0)
    x0, u, w = [Fraction(2), Fraction(0), Fraction(0)], [[0]] * 3, [[0, 0]] * 3
    trace = exact_trace(ENV, x0, u, w)
    z = [*x0, 0, 0, 0, *(v for r in w for v in r)]
    z = [Fraction(v) for v in z]
    texts = ["G[0,3](vl >= 2)", "G[0,3](vl > 2)", "G[1,2](vl <= 2) & vl > 1",
             "G[1,2]!(vl > 2)", "!(F[0,3](vl >= 2))", "!(vl < 2 | F[1,1](vl > 2))",
             "!(vl >= 2 -> vl > 2)", "!(vl > 2 -> vl >= 2)"]
    got = set()
    for text in texts:
        phi = parse(text)
        assert robustness_exact(phi, trace, 0) == 0, text
        sat = satisfied_naive(phi, trace, 0)
        assert rows(phi, ENV, 3).holds(z, Fraction(0), None) == sat, text
        got.add(sat)
    assert got == {True, False}


def test_the_rows_lipschitz_constant_is_env_lipschitz():
    for _, problem, hp, phi in _cases(7, 40):
        R = rows(phi, ENV, problem.horizon)
        for free_from in {0, hp}:
            assert R.lipschitz_w(free_from) == env_lipschitz(phi, ENV, problem.horizon,
                                                             free_from), (phi, free_from)
    # an assumption reading the ego's input: no constant from the rows (env_lipschitz
    # refuses it, naming the signal)
    assert rows(parse("G[0,2](a <= 1)"), ENV, 4).lipschitz_w(0) is None
    assert rows(parse("G[0,2](a <= 1)"), ENV, 4).lipschitz_w(3) is not None


def test_non_conjunctions_take_the_general_path():
    for text in ("vl >= 0 | s >= 0", "F[0,2](vl >= 0)", "(vl >= 0) U[0,2] (s >= 1)",
                 "vl >= 0 -> s >= 0", "!(vl >= 0 & s >= 0)", "false", "G[0,1](!true)"):
        assert rows(parse(text), ENV, 4) is None, text
    for text in ("!(vl >= 0 | s >= 0)", "!F[0,2](vl >= 0)", "G[0,3]true & vl >= 1",
                 "!(vl >= 0 -> s >= 0)", "F[2,2](vl >= 0)", "!G[1,1](s <= 3)"):
        assert rows(parse(text), ENV, 4) is not None, text
    assert rows(parse("G[0,5](vl >= 0)"), ENV, 4) is None  # reads past the run


def _ball_by_z3(problem, phi, r, free_from):
    L = env_lipschitz(phi, problem.system, problem.horizon, free_from)
    steps = dict(problem.step_bounds)
    for t in range(free_from, problem.horizon):
        for n in problem.system.disturbances:
            if (n, t) in problem.step_bounds:
                continue
            s = problem.set_at(n, t)
            if s.hi - s.lo < 2 * r:
                return False
            steps[(n, t)] = Box(s.lo + r, s.hi - r)
    strict = any(p.strict for p in read_times(phi))
    return satisfiable(problem.replace(step_bounds=steps), _any_controls(problem),
                       tighten(phi, r * L, strict=strict))


def test_admits_ball_is_z3s_answer():
    # the fast path's answer equals Z3's on the same question, over random conjunctive
    # assumptions, windows, pasts and radii; both answers occur (the test can fail)
    got, fast = {True: 0, False: 0}, {True: 0, False: 0}
    for rng, problem, hp, phi in _cases(2, 50):
        r = rng.choice([Fraction(1, 1000), Fraction(1, 20), Fraction(1, 4), Fraction(3, 4)])
        want = _ball_by_z3(problem, phi, r, hp)
        assert admits_ball(problem, phi, r, free_from=hp) == want, (phi, problem.x0, r, hp)
        got[want] += 1
        # the fast path alone: a True is Z3's True too (and it decides most of them)
        L = env_lipschitz(phi, ENV, problem.horizon, hp)
        boxes = {(n, t): (problem.set_at(n, t).lo + r, problem.set_at(n, t).hi - r)
                 for t in range(hp, problem.horizon) for n in ENV.disturbances
                 if (n, t) not in problem.step_bounds}  # as admits_ball shrinks them
        strict = any(p.strict for p in read_times(phi))
        if all(lo <= hi for lo, hi in boxes.values()):
            decided = _fast_witness(problem, phi, r * L, strict, boxes, {})
            if decided is not None:  # a witness or a refutation, each a proof
                assert decided == want, (phi, problem.x0, r, hp)
                fast[decided] += 1
    assert got[True] >= 10 and got[False] >= 10, got
    assert fast[True] >= got[True] // 2 and fast[False] >= 3, (fast, got)


def test_admits_prefix_is_z3s_answer():
    got = {True: 0, False: 0}
    for rng, problem, hp, phi in _cases(3, 70):
        if hp >= problem.horizon:
            continue
        fixed = {("al", hp): Fraction(rng.randint(-24, 24), 8),
                 ("d", hp): Fraction(rng.randint(-8, 24), 8)}
        tol = rng.choice([Fraction(0), Fraction(1, 10**9), Fraction(1, 2)])
        steps = dict(problem.step_bounds)
        out = False
        for (n, t), v in fixed.items():
            s = problem.set_at(n, t)
            lo, hi = max(s.lo, v - tol), min(s.hi, v + tol)
            out = out or lo > hi
            if not out:
                steps[(n, t)] = Box(lo, hi)
        want = not out and satisfiable(problem.replace(step_bounds=steps),
                                       _any_controls(problem), phi)
        assert admits_prefix(problem, phi, fixed, tol=tol) == want, (phi, fixed, tol)
        got[want] += 1
    assert got[True] >= 10 and got[False] >= 10, got


def test_the_lp_centre_finds_what_the_corner_witnesses_miss(monkeypatch):
    # a lead 0.5 above the band [10, 30] for steps 3..60: holding (al = 0) and the top speed
    # stay above 30, full braking (-2: -0.4 m/s a step) falls below 10, and one step of
    # braking then holding stays above 30; a ball of radius 0.001 exists (brake three
    # steps, then hold; every instance tightened by L r = 60/5 r), which only the LP's
    # centre shows
    import synth.admitted as admitted

    calls = []
    lp = admitted._lp_centre
    monkeypatch.setattr(admitted, "_lp_centre", lambda *a: calls.append(1) or lp(*a))
    phi = parse("G[3,60](vl >= 10 & vl <= 30)")
    p = Problem(system=LEAD, x0=[Fraction(305, 10)], bounds={"a": [-1, 1], "al": [-2, 2]},
                formula="G[1,60](vl <= 30)", horizon=60, eps=0.1)
    r = Fraction(1, 1000)
    L = env_lipschitz(phi, LEAD, 60, 0)
    assert L == 12
    shrunk = {("al", t): Box(r - 2, 2 - r) for t in range(60)}
    assert not _witness(p, phi, r * L, False, shrunk, {})  # no corner is a witness
    boxes = {k: (b.lo, b.hi) for k, b in shrunk.items()}
    assert _fast_witness(p, phi, r * L, False, boxes, {}) is True
    assert calls == [1]  # decided by the LP's point
    assert admits_ball(p, phi, r)
    assert _ball_by_z3(p, phi, r, 0)
    # a lead 0.1 above it: one step of braking then holding does (no LP)
    p1 = p.replace(x0=[Fraction(301, 10)])
    assert not _witness(p1, phi, r * L, False, shrunk, {})
    n = len(calls)
    assert _fast_witness(p1, phi, r * L, False, boxes, {}) is True and len(calls) == n
    # and a band too narrow for the ball is refused, by the LP's duals checked exactly
    # (a Farkas certificate), as Z3 refuses it
    narrow = parse("G[1,60](vl >= 29.9 & vl <= 30)")
    r = Fraction(1, 100)
    L = env_lipschitz(narrow, LEAD, 60, 0)
    boxes = {("al", t): (r - 2, 2 - r) for t in range(60)}
    assert _fast_witness(p, narrow, r * L, False, boxes, {}) is False
    assert not admits_ball(p, narrow, r)
    assert not _ball_by_z3(p, narrow, r, 0)


@pytest.mark.parametrize("text", ["vl >= 0 | s >= 100", "F[0,3](vl >= 5)"])
def test_general_assumptions_still_z3s_answer(text):
    rng = random.Random(4)
    phi = parse(text)
    for _ in range(6):
        problem = _window(rng, 4, 1)
        r = Fraction(1, 20)
        assert admits_ball(problem, phi, r, free_from=1) == _ball_by_z3(problem, phi, r, 1)


def test_a_stopped_lead_read_within_tol_is_admitted_without_z3():
    # follow under the worst-case adversary: the lead stopped (vl = 1.1e-16) and the read
    # acceleration -3.5e-15 (float noise) makes vl_1 < 0 at the value itself; within the
    # tolerance 1e-9 an acceleration >= 0 is admitted, which a corner of the interval shows
    phi = parse("G[1,8](vl >= 0)")
    p = Problem(system=LEAD, x0=[Fraction(1.1102230246251565e-16)],
                bounds={"a": [-1, 1], "al": [-6, 3]}, formula="vl <= 40", horizon=8, eps=0.1)
    v, tol = Fraction(-3.4771227195464234e-15), Fraction(1, 10**9)
    box = {("al", 0): (v - tol, v + tol)}
    assert not _witness(p, phi, Fraction(0), False, {}, {("al", 0): v})
    assert _fast_witness(p, phi, Fraction(0), False, box, {("al", 0): v}) is True
    assert admits_prefix(p, phi, {("al", 0): v}, tol=tol)
    assert satisfiable(p.replace(step_bounds={("al", 0): Box(*box[("al", 0)])}),
                       _any_controls(p), phi)
    # and without the tolerance it is not (Z3 says so)
    assert not admits_prefix(p, phi, {("al", 0): v})


def test_refutes_is_the_farkas_bound_over_the_corners():
    # Rows.refutes against the brute-force maximum of sum_i y_i (rho_i(z) - theta) over the
    # box's corners (a linear function's maximum over a box is at a corner), exactly
    rng = random.Random(5)
    seen = {True: 0, False: 0}
    for _, problem, _hp, phi in _cases(6, 60):
        R = rows(phi, ENV, problem.horizon)
        N = problem.horizon
        head = [*problem.x0, *([Fraction(0)] * N)]
        los, his = [], []
        for t in range(N):
            for n in ENV.disturbances:
                s = problem.set_at(n, t)
                los.append(s.lo)
                his.append(s.hi)
        theta = Fraction(rng.randint(-10, 10), 4)
        y = [rng.choice([0.0, 0.5, 1.0, 0.25, 3.0]) for _ in range(len(R))]
        Dz = math.lcm(*(v.denominator for v in (*head, *los, *his)))
        Zh = [int(v * Dz) for v in head]
        Zlo, Zhi = Zh + [int(v * Dz) for v in los], Zh + [int(v * Dz) for v in his]
        free = [i for i in range(len(los)) if los[i] < his[i]]
        if len(free) > 6:
            continue  # (few corners: a fast test)
        best = None
        for corner in itertools.product((0, 1), repeat=len(free)):
            w = list(los)
            for i, c in zip(free, corner, strict=True):
                w[i] = his[i] if c else los[i]
            z = head + w
            total = sum(Fraction(yi) * (
                (sum(c * z[j] for j, c in zip(ix, cf, strict=True)) + b) / R.D - theta)
                for yi, ix, cf, b in zip(y, R.idx, R.coef, R.const, strict=True))
            best = total if best is None else max(best, total)
        nonzero = any(y)
        for strict in (False, True, None):
            on_strict = any(yi > 0 and (st if strict is None else strict)
                            for yi, st in zip(y, R.strict, strict=True))
            want = nonzero and (best < 0 or (on_strict and best == 0))
            assert R.refutes(y, Zlo, Zhi, Dz, theta, strict) == want, (phi, y, best)
            seen[want] += 1
    assert seen[True] >= 5 and seen[False] >= 5, seen


def test_admission_reads_each_predicate_as_written():
    # admits_prefix asks Z3 whether the assumption itself holds (x <= c non-strict, x > c
    # strict, each as written), not the robustness > 0 of the whole: a lead at 0 that holds
    # its speed meets vl <= 0 with margin 0 while vl > -1 is strict
    phi = parse("G[1,1](vl <= 0) & G[1,1](vl > -1)")
    p = Problem(system=LEAD, x0=[0], bounds={"a": [-1, 1], "al": [0, 3]}, formula="vl <= 40",
                horizon=1, eps=0.1)
    assert satisfiable(p.replace(step_bounds={("al", 0): Box(0, 0)}), _any_controls(p), phi)
    assert admits_prefix(p, phi, {("al", 0): Fraction(0)})
    # and the same with a free continuation (the LP's margin is 0 there)
    p2 = Problem(system=LEAD, x0=[0], bounds={"a": [-1, 1], "al": [0, 3]},
                 formula="vl <= 40", horizon=3, eps=0.1)
    phi2 = parse("G[1,3](vl <= 0) & G[1,3](vl > -1)")
    assert admits_prefix(p2, phi2, {("al", 0): Fraction(0)})
    # negated predicates flip: !(vl > 0) is vl <= 0 (non-strict), !(vl >= 0) is vl < 0
    assert admits_prefix(p, parse("G[1,1]!(vl > 0) & G[1,1]!(vl <= -1)"),
                         {("al", 0): Fraction(0)})
    assert not admits_prefix(p, parse("G[1,1]!(vl >= 0) & G[1,1](vl > -1)"),
                             {("al", 0): Fraction(0)})
