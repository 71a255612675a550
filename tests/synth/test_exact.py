"""synth.exact (``synth.verify``, ``synth.satisfiable``) against oracles that share nothing with it.

* Brute force: random small games whose disturbances range over finite Choices; this file
  enumerates every disturbance sequence, simulates the system in Fractions by its own loop and
  evaluates the Boolean semantics with ``synth.reference.satisfied_naive`` on the exact trace
  (the definitions, in Fractions; it shares nothing with synth.exact).
* The search's own checker, ``synth.oracles.verify_dominant`` (synth.smt's encoding), on random
  games with box sets: the two independent implementations must agree.
* Hand-made games whose answers are known: the one-step game that only u = 5/6 wins (so the
  float 5/6 loses), inputs outside U, fixed steps, shapes, strictness, reads past the horizon,
  and a timeout.
"""

from __future__ import annotations

import itertools
import random
import re
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import synth
from synth.errors import ProblemError, ShapeError, SolverTimeout
from synth.exact import certify, certify_affine, satisfiable, verify
from synth.oracles import verify_dominant
from synth.problem import Problem
from synth.reference import satisfied_naive
from synth.stl import (
    Always,
    And,
    Eventually,
    Implies,
    Not,
    Or,
    Until,
)
from synth.systems import Box, Choices, LinearSystem

Q = Fraction


# --------------------------------------------------------------------------- the oracle


def _simulate(problem: Problem, u, w) -> dict[str, list[Fraction]]:
    """The run as exact signals: states x_0..x_H, inputs/disturbances at 0..H-1."""
    sysm, H = problem.system, problem.horizon
    A, B, C, c = sysm.A_exact, sysm.B_exact, sysm.C_exact, sysm.c_exact
    xs = [list(problem.x0)]
    for t in range(H):
        x = xs[-1]
        xs.append([sum((A[r][k] * x[k] for k in range(sysm.n_x)), Q(0))
                   + sum((B[r][i] * u[t][i] for i in range(sysm.n_u)), Q(0))
                   + sum((C[r][j] * w[t][j] for j in range(sysm.n_w)), Q(0)) + c[r]
                   for r in range(sysm.n_x)])
    tr = {n: [xs[t][i] for t in range(H + 1)] for i, n in enumerate(sysm.states)}
    tr.update({n: [u[t][i] for t in range(H)] for i, n in enumerate(sysm.inputs)})
    tr.update({n: [w[t][j] for t in range(H)] for j, n in enumerate(sysm.disturbances)})
    return tr


def _points(s) -> list[Fraction]:
    if isinstance(s, Choices):
        return list(s.values)
    assert s.lo == s.hi, "brute force needs finite sets"
    return [s.lo]


def _in(s, v: Fraction) -> bool:
    return v in s.values if isinstance(s, Choices) else s.lo <= v <= s.hi


def _all_w(problem: Problem):
    """Every disturbance sequence of W^H (finite sets only)."""
    sysm, H = problem.system, problem.horizon
    per_step = [list(itertools.product(*[_points(problem.set_at(n, t))
                                         for n in sysm.disturbances])) for t in range(H)]
    for seq in itertools.product(*per_step):
        yield [list(row) for row in seq]


def brute_verify(problem: Problem, u) -> bool:
    sysm = problem.system
    if not all(_in(problem.set_at(n, t), u[t][i]) for t in range(problem.horizon)
               for i, n in enumerate(sysm.inputs)):
        return False
    return all(satisfied_naive(problem.formula, _simulate(problem, u, w), 0)
               for w in _all_w(problem))


def brute_satisfiable(problem: Problem, u, phi) -> bool:
    return any(satisfied_naive(phi, _simulate(problem, u, w), 0) for w in _all_w(problem))


# --------------------------------------------------------------------------- random games


SMALL = [Q(-2), Q(-1), Q(-1, 2), Q(0), Q(1, 2), Q(1), Q(2)]


def _formula(pick, depth: int, slack_x: int, slack_io: int, states, io):
    """A random formula whose reads stay within the run: evaluated at any step <= H - slack_x
    (states) and <= H - 1 - slack_io (inputs/disturbances)."""
    kind = pick(["pred"] * 2 + (["not", "and", "or", "G", "F", "U", "imp"] if depth else []))
    if kind == "pred":
        names = list(states) + (list(io) if slack_io >= 0 else [])
        k = pick([1, 1, 2])
        chosen = [pick(names) for _ in range(k)]
        coeffs = {}
        for n in chosen:
            coeffs[n] = coeffs.get(n, Q(0)) + pick([Q(-2), Q(-1), Q(1), Q(1), Q(2)])
        return synth.pred(coeffs, pick([">=", ">", "<=", "<"]), pick(SMALL + [Q(3), Q(-3)]))

    def sub(dx=0):
        return _formula(pick, depth - 1, slack_x - dx, slack_io - dx, states, io)

    if kind == "not":
        return Not(sub())
    if kind in ("and", "or"):
        parts = (sub(), sub())
        return And(parts) if kind == "and" else Or(parts)
    if kind == "imp":
        return Implies(sub(), sub())
    b = pick(list(range(0, min(slack_x, 2) + 1)))
    a = pick(list(range(0, b + 1)))
    if kind == "G":
        return Always(a, b, sub(b))
    if kind == "F":
        return Eventually(a, b, sub(b))
    return Until(a, b, sub(b), sub(b))


def _game(pick, *, finite_w: bool, depth: int = 3):
    """A random 1-2 state game with one input and one disturbance, and a control sequence."""
    nx = pick([1, 2])
    H = pick([1, 2, 3])
    A = [[pick([Q(-1), Q(0), Q(1, 2), Q(1), Q(1), Q(2)]) for _ in range(nx)] for _ in range(nx)]
    B = [[pick([Q(-1), Q(0), Q(1), Q(1), Q(2)])] for _ in range(nx)]
    C = [[pick([Q(-1), Q(0), Q(1), Q(1), Q(1, 2)])] for _ in range(nx)]
    c = [pick([Q(0), Q(0), Q(1), Q(-1, 2)]) for _ in range(nx)]
    states = ["x", "y"][:nx]
    sysm = LinearSystem(A, B, C, c, states=states, inputs=["u"], disturbances=["w"])
    x0 = [pick([Q(-1), Q(0), Q(1), Q(1, 2)]) for _ in range(nx)]
    if pick([True, False]):
        lo = pick([Q(-1), Q(0)])
        uset = Box(lo, lo + pick([Q(0), Q(1, 2), Q(1), Q(2)]))
    else:
        uset = Choices(sorted({pick(SMALL) for _ in range(3)}))
    if finite_w:
        vals = sorted({pick(SMALL) for _ in range(pick([2, 3]))})
        if len(vals) == 1:
            vals.append(vals[0] + 1)
        wset = Choices(vals)
    else:
        lo = pick([Q(-1), Q(-1, 2), Q(0)])
        wset = Box(lo, lo + pick([Q(0), Q(1, 4), Q(1, 2), Q(1)]))
    steps = {}
    if pick([False, False, True]):
        t = pick(list(range(H)))
        if finite_w:
            steps[("w", t)] = pick([Choices([wset.values[0]]), Box(wset.values[-1],
                                                                   wset.values[-1])])
        else:
            v = pick([wset.lo, wset.hi])
            steps[("w", t)] = Box(v, v)
    if pick([False, False, True]):
        t = pick(list(range(H)))
        steps[("u", t)] = Box(uset.lo, uset.lo)
    phi = _formula(pick, depth, H, H - 1, states, ["u", "w"])
    problem = Problem(sysm, x0, {"u": uset, "w": wset}, phi, H, step_bounds=steps)

    def control(t):
        s = problem.set_at("u", t)
        cands = list(s.values) if isinstance(s, Choices) else [s.lo, s.hi, (s.lo + s.hi) / 2]
        return pick(cands + [cands[0], Q(3)])  # Q(3) is outside every input set here

    u = [[control(t)] for t in range(H)]
    return problem, u


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_verify_and_satisfiable_agree_with_brute_force(data):
    def pick(xs):
        return data.draw(st.sampled_from(xs))

    problem, u = _game(pick, finite_w=True)
    assert verify(problem, u) == brute_verify(problem, u)
    if all(_in(problem.set_at("u", t), u[t][0]) for t in range(problem.horizon)):
        phi = _formula(pick, 3, problem.horizon, problem.horizon - 1,
                       problem.system.states, ["u", "w"])
        for f in (phi, problem.formula):
            assert satisfiable(problem, u, f) == brute_satisfiable(problem, u, f)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_certify_and_certify_affine_agree_with_brute_force(data):
    # the non-vacuity answer first tries one witness (each disturbance at 0 or its lowest
    # value) and asks Z3 only if it fails: both paths against enumeration of W^H
    def pick(xs):
        return data.draw(st.sampled_from(xs))

    problem, u = _game(pick, finite_w=True)
    phi = _formula(pick, 3, problem.horizon, problem.horizon - 1, problem.system.states,
                   ["u", "w"])
    zero = [[[]]] + [[[Q(0)] * t] for t in range(1, problem.horizon)]
    got = certify(problem, u, phi)
    assert certify_affine(problem, u, zero, phi) == got
    won = brute_verify(problem, u)
    assert got[0] == won
    assert got[1] == (brute_satisfiable(problem, u, phi) if won else None)


def test_brute_force_sample_is_not_one_sided():
    """The random games above reach both verdicts often (a generator that only makes losing
    games would let a verify() that always says False pass)."""
    rng = random.Random(7)
    verdicts = []
    sats = []
    for _ in range(150):
        problem, u = _game(rng.choice, finite_w=True)
        got = verify(problem, u)
        assert got == brute_verify(problem, u)
        assert got == verify_dominant(problem, u)
        verdicts.append(got)
        if all(_in(problem.set_at("u", t), u[t][0]) for t in range(problem.horizon)):
            s = satisfiable(problem, u, problem.formula)
            assert s == brute_satisfiable(problem, u, problem.formula)
            sats.append(s)
    assert 20 <= sum(verdicts) <= 130
    assert 20 <= sum(sats) <= len(sats) - 20


def test_agrees_with_verify_dominant_on_box_games():
    rng = random.Random(2024)
    verdicts = []
    for _ in range(40):
        problem, u = _game(rng.choice, finite_w=False)
        ours = verify(problem, u)
        theirs = verify_dominant(problem, u)
        assert ours == theirs, (str(problem.formula), u)
        verdicts.append(ours)
    assert 5 <= sum(verdicts) <= 35


def test_game_files():
    """The shipped games: car following's synthesized controller passes, a losing one does
    not, and no pure strategy of discrete rock/paper/scissors does (brute force)."""
    games = Path(__file__).resolve().parents[2] / "scenarios" / "games"
    car = Problem.from_toml(games / "car_following.toml")
    res = synth.solve(car)
    assert res.verdict == "dominant"
    assert verify(car, res.controls_exact) is True
    # from a gap of 8 m, coasting (a = 0) loses to a braking lead; full braking still wins
    close = car.replace(x0=[8, 20, 20])
    coast = [[Q(0)] for _ in range(car.horizon)]
    brake = [[Q(-6)] for _ in range(car.horizon)]
    assert brute_w_corners(close, coast) is False
    assert verify(close, coast) is False
    assert verify_dominant(close, coast) is False
    assert verify(close, brake) is verify_dominant(close, brake) is True
    rps = Problem.from_toml(games / "rps_discrete.toml")
    (name,) = rps.system.inputs
    for v in rps.bounds[name].values:
        assert verify(rps, [[v]]) is brute_verify(rps, [[v]]) is False


def brute_w_corners(problem: Problem, u) -> bool:
    """A necessary condition on box games: phi at every corner sequence of W^H (enough to
    refute; here used only where it refutes)."""
    corners = [[[s.lo, s.hi] for s in (problem.set_at(n, t) for n in problem.system.disturbances)]
               for t in range(problem.horizon)]
    for seq in itertools.product(*[list(itertools.product(*row)) for row in corners]):
        if not satisfied_naive(problem.formula, _simulate(problem, u, [list(r) for r in seq]), 0):
            return False
    return True


# --------------------------------------------------------------------------- known games


@pytest.fixture
def tight():
    """x' = x + u + w, x0 = 0, u in [0, 1], w in [0, 1/6]; phi: 5/6 <= x_1 <= 1. For every w
    that needs u >= 5/6 and u + 1/6 <= 1: the only winning input is exactly 5/6."""
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    return Problem(sysm, [0], {"u": [0, 1], "w": [0, "1/6"]}, "G[1,1](6*x >= 5 & 6*x <= 6)", 1)


def test_tight_game_only_five_sixths_wins(tight):
    assert verify(tight, [[Q(5, 6)]]) is True
    assert synth.verify(tight, [["5/6"]]) is True
    assert verify(tight, np.array([[Q(5, 6)]], dtype=object)) is True
    # the float 5/6 is 0.83333333333333337034..., a little more than 5/6: w = 1/6 breaks x <= 1
    assert Q(5 / 6) > Q(5, 6)
    assert verify(tight, [[5 / 6]]) is False
    assert verify(tight, np.array([[5 / 6]])) is False
    for v in (Q(5, 6) - Q(1, 10**30), Q(5, 6) + Q(1, 10**30), 0, 1):
        assert verify(tight, [[v]]) is False
    assert verify_dominant(tight, [[Q(5, 6)]]) is True


def test_float_is_its_binary_value():
    """No disturbance: x' = x + u, phi: x_1 <= 1/10. The float 0.1 is a bit above 1/10."""
    sysm = LinearSystem([[1]], [[1]], None, states=["x"], inputs=["u"])
    p = Problem(sysm, [0], {"u": [0, 1]}, "G[1,1](x <= 1/10)", 1)
    assert verify(p, [["0.1"]]) is True
    assert verify(p, [[Q(1, 10)]]) is True
    assert verify(p, [[0.1]]) is False
    assert verify(p, [[np.float32(0.1)]]) is False  # 0.100000001490116..., also above
    assert verify(p, [[np.float32(0.09375)]]) is True  # 3/32 exactly
    assert verify(p, [[0.0999]]) is True


def test_controls_outside_U_or_fixed_steps(tight):
    assert verify(tight, [[Q(11, 10)]]) is False  # 1.1 is not in [0, 1]
    fixed = tight.replace(step_bounds={("u", 0): Box("1/2", "1/2")})
    assert verify(fixed, [[Q(5, 6)]]) is False  # 5/6 would win, but step 0 is fixed to 1/2
    pinned = tight.replace(step_bounds={("u", 0): Box("5/6", "5/6")})
    assert verify(pinned, [[Q(5, 6)]]) is True
    choices = tight.replace(bounds={"u": Choices([0, 1]), "w": [0, "1/6"]})
    assert verify(choices, [[Q(5, 6)]]) is False  # 5/6 is not a choice
    # a disturbance fixed at one step is no longer free: any u in [5/6, 1] then wins
    w_fixed = tight.replace(step_bounds={("w", 0): Choices(["1/6"])})
    assert verify(w_fixed, [[Q(5, 6)]]) is True
    assert verify(w_fixed, [[Q(9, 10)]]) is False
    assert verify(w_fixed, [[Q(2, 3)]]) is True


def test_shape_errors(tight):
    for bad, got in (([[Q(1, 2)], [Q(1, 2)]], "(2, 1)"), ([Q(1, 2)], "(1,)"),
                     ([[Q(1, 2), 0]], "(1, 2)"), (np.zeros((1, 2)), "(1, 2)"),
                     (np.zeros(1), "(1,)"), (np.zeros((1, 1, 1)), "(1, 1, 1)"),
                     (Q(1, 2), "scalar"), ("5/6", "scalar")):
        with pytest.raises(ShapeError, match=re.escape(got)) as exc:
            verify(tight, bad)
        assert "(1, 1)" in str(exc.value)  # the expected shape is named too
        assert isinstance(exc.value, ValueError)
    sysm = LinearSystem([[1]], [[1, 1]], None, states=["x"], inputs=["a", "b"])
    p = Problem(sysm, [0], {"a": [0, 1], "b": [0, 1]}, "G[0,2](x >= 0)", 2)
    with pytest.raises(ShapeError, match=r"2 ragged rows of lengths \[2, 1\]"):
        verify(p, [[0, 0], [0]])
    assert verify(p, [[0, 1], ["1/2", 0.25]]) is True


def test_bad_numbers_and_timeouts_rejected(tight):
    for bad in (float("nan"), float("inf"), "five", True, None, object()):
        with pytest.raises(ProblemError):
            verify(tight, [[bad]])
    for t in (0, -1.0, float("nan"), "1"):
        with pytest.raises(ProblemError):
            verify(tight, [[Q(5, 6)]], timeout_s=t)


def test_no_inputs():
    sysm = LinearSystem([[1]], None, [[1]], states=["x"], disturbances=["w"])
    p = Problem(sysm, [0], {"w": [0, 1]}, "G[0,2](x >= 0)", 2)
    assert verify(p, [[], []]) is True
    assert verify(p, None) is True
    assert verify(p, np.zeros((2, 0))) is True
    assert verify(p.replace(formula=synth.parse("F[1,2](x >= 1)")), None) is False
    assert satisfiable(p, None, "F[1,2](x >= 2)") is True
    assert satisfiable(p, None, "F[1,2](x > 2)") is False


def test_formula_folded_to_constants_without_disturbances():
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    p = Problem(sysm, [1], {"u": [0, 1], "w": [0, 0]}, "x >= 1 & G[1,1](x > 1)", 1)
    assert verify(p, [[Q(1, 3)]]) is True
    assert verify(p, [[0]]) is False
    assert verify(p.replace(formula=synth.TRUE), [[0]]) is True
    assert verify(p.replace(formula=synth.FALSE), [[0]]) is False


# --------------------------------------------------------------------------- satisfiable


@pytest.fixture
def walk():
    """x' = x + w, x0 = 0, w in [-1, 1], H = 2 (a dummy input u in [0, 0])."""
    sysm = LinearSystem([[1]], [[0]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    return Problem(sysm, [0], {"u": [0, 0], "w": [-1, 1]}, "true", 2)


def test_satisfiable_with_fixed_past(walk):
    u = [[0], [0]]
    assert satisfiable(walk, u, "G[1,1](x >= 0)") is True
    past = walk.replace(step_bounds={("w", 0): Box(-1, -1)})
    assert satisfiable(past, u, "G[1,1](x >= 0)") is False  # x_1 = -1
    assert satisfiable(past, u, "G[2,2](x >= 0)") is True  # w_1 = 1 brings x_2 back to 0
    assert satisfiable(past, u, "G[2,2](x > 0)") is False  # ... but never above
    assert satisfiable(past, u, "G[1,1](x >= -1) & G[0,1](w <= -1)") is True
    # x = (0, -1, 0) with w_1 = 1: the rhs holds at step 2, the lhs must hold at steps 0, 1
    assert satisfiable(past, u, "x >= -1 U[1,2] x >= 0") is True
    assert satisfiable(past, u, "x > -1 U[1,2] x >= 0") is False
    assert satisfiable(past, u, "x >= 0 U[1,2] x >= 0") is False
    assert satisfiable(walk, u, synth.parse("G[1,2](x >= 1)")) is True  # w = (1, 0)
    assert satisfiable(walk, u, synth.parse("G[1,2](x > 1)")) is False  # x_1 <= 1
    assert satisfiable(walk, u, "G[1,1](x >= 1) & G[2,2](x >= 2)") is True
    assert satisfiable(walk, u, "G[1,1](x >= 1) & G[2,2](x > 2)") is False


def test_satisfiable_rejects_bad_inputs(walk):
    with pytest.raises(ProblemError, match="outside the input sets"):
        satisfiable(walk, [[1], [0]], "x >= 0")
    with pytest.raises(ShapeError):
        satisfiable(walk, [[0]], "x >= 0")
    with pytest.raises(ProblemError):
        satisfiable(walk, [[0], [0]], 3)


def test_reads_outside_the_run_raise(walk):
    u = [[0], [0]]
    for text, msg in (("G[3,3](x >= 0)", "state 'x' at step 3"),
                      ("F[2,2](w >= 0)", "disturbance 'w' at step 2"),
                      ("G[0,2](u >= 0)", "input 'u' at step 2"),
                      ("x >= 0 U[0,3] x >= 0", "step 3"),
                      ("z >= 0", "unknown signal 'z'")):
        with pytest.raises(ProblemError, match=re.escape(msg)) as exc:
            satisfiable(walk, u, text)
        assert isinstance(exc.value, ValueError)
    # a read past the run is reported even where the rest of the formula decides the value
    with pytest.raises(ProblemError, match="step 3"):
        satisfiable(walk, u, And((synth.FALSE, Always(3, 3, synth.parse("x >= 0")))))


# --------------------------------------------------------------------------- timeout


def test_timeout_raises_solver_timeout():
    """Subset sum, made unsatisfiable by parity (even weights, odd target): Z3's real arithmetic
    cannot see the parity argument and has to search; it does not finish in 50 ms."""
    rng = random.Random(1)
    n = 40
    # 23-bit weights: the sum stays below the 1e9 magnitude limit of problem numbers
    # (synth.validate), and Z3 still needs more than 2 s here
    weights = [2 * rng.randrange(2**22, 2**23) for _ in range(n)]
    target = sum(weights) // 2 + 1
    names = [f"w{i}" for i in range(n)]
    sysm = LinearSystem([[1]], [[0]], [weights], states=["x"], inputs=["u"], disturbances=names)
    bounds = {"u": [0, 0], **{nm: {"choices": [0, 1]} for nm in names}}
    p = Problem(sysm, [0], bounds, f"G[1,1](x < {target} | x > {target})", 1)
    with pytest.raises(SolverTimeout, match="50 ms"):
        verify(p, [[0]], timeout_s=0.05)
    with pytest.raises(SolverTimeout):
        satisfiable(p, [[0]], f"G[1,1](x >= {target} & x <= {target})", timeout_s=0.05)


# --------------------------------------------------------------------------- independence


def test_shares_no_encoding_with_the_search():
    src = (Path(synth.__file__).parent / "exact.py").read_text()
    code = src.split('"""', 2)[2]  # past the module docstring
    for banned in ("from .smt", "import smt", "synth.smt", "symbolic_trace(", ".affine(",
                   "holds(", "robustness_term", "Arena", "cegis"):
        assert banned not in code, banned
    assert synth.verify is verify and synth.satisfiable is satisfiable
    assert {"verify", "satisfiable"} <= set(synth.__all__)
