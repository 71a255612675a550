"""Objectives (synth.objective) and optimal eps-CEGIS (issue 18).

Oracles: a direct numpy evaluation of the generated terms (not the parser's normal form);
the exact optimum among controllers of worst-case robustness >= eps, computed independently
for conjunctions of linear predicates under box disturbances (the worst case of each
predicate is at a vertex: an LP in floats, ``scipy.optimize.linprog``), and by brute force
over a grid for a disjunctive spec under a finite disturbance set; the exact optimum of
``scripts/bench/optimal.py`` (Z3's quantifier elimination, then ``Optimize``, each answer
proved; itself checked against the LP) on random games with disjunctive specs;
``synth.exact.verify`` for dominance; and results of eps-cegis recorded before the
objective existed.
"""

from __future__ import annotations

import itertools
import json
from fractions import Fraction as Fr
from pathlib import Path

import numpy as np
import pytest
import z3
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

import synth
from synth import Problem
from synth.errors import ProblemError
from synth.objective import Linear, Objective, ObjectiveError, parse_objective
from synth.smt import fresh_context, value_of
from synth.solve import solve
from synth.solvers.eps_cegis import EpsCegisOptions
from synth.systems import LinearSystem

GAMES = Path(__file__).resolve().parents[2] / "scenarios" / "games"
STATES, INPUTS, DISTS = ["v", "gap"], ["a"], ["al"]


def parse(text, **kw):
    return parse_objective(text, states=STATES, inputs=INPUTS, disturbances=DISTS, **kw)


# --------------------------------------------------------------------------- the parser


@pytest.mark.parametrize("text, printed", [
    ("abs(v - 25) + 0.1*abs(a)", "abs(v - 25) + 0.1*abs(a)"),
    ("0.1*abs(a) + abs(v - 25)", "0.1*abs(a) + abs(v - 25)"),
    ("abs(2*v - 50)", "2*abs(v - 25)"),          # scaled to a leading coefficient 1
    ("abs(25 - v)", "abs(v - 25)"),              # |-l| = |l|
    ("2*abs(v) - abs(v)", "abs(v)"),             # merged: convex after all
    ("-(1 - abs(gap))", "-1 + abs(gap)"),        # a double negation of abs is convex
    ("abs(v)/4 + abs(a)*3", "0.25*abs(v) + 3*abs(a)"),
    ("v - gap/3 + 2", "-1/3*gap + v + 2"),       # linear terms sorted, rationals exact
    ("abs(3 - 5) + v", "v + 2"),                 # a constant abs folds away
    ("abs(v - a) - abs(a - v) + a", "a"),        # equal forms cancel
    ("abs(gap - v) + abs(2*v - 2*gap)", "3*abs(gap - v)"),
    ("0", "0"),
    ("  abs( ( v ) ) ", "abs(v)"),
])
def test_valid_forms(text, printed):
    obj = parse(text)
    assert str(obj) == printed
    assert parse(str(obj)) == obj


def test_terms_and_nominal():
    obj = parse("abs(v - 25) + 0.1*abs(a) - 2*gap", nominal={"al": 0})
    assert obj.linear == Linear((("gap", Fr(-2)),), Fr(0))
    assert obj.abs_terms == ((Fr(1), Linear((("v", Fr(1)),), Fr(-25))),
                             (Fr(1, 10), Linear((("a", Fr(1)),), Fr(0))))
    assert obj.nominal == (("al", Fr(0)),)


@pytest.mark.parametrize("text, words, pos", [
    ("", "empty objective", None),
    ("   ", "empty objective", None),
    ("-abs(v)", "not convex", 1),
    ("abs(v) - 2*abs(v)", "not convex", 0),
    ("3*abs(a) - abs(2*v - 2*a) + abs(v)", "not convex", 11),
    ("abs(v)*abs(a)", "not convex", 6),
    ("gap*abs(a)", "not convex", 3),
    ("abs(abs(v) - 1)", "abs(...) of an expression that contains abs", 0),
    ("v*a", "nonlinear term", 1),
    ("a/v", "divides by an expression", 1),
    ("v/0", "division by zero", 1),
    ("max(v, a)", "max(a, b) is convex", 0),
    ("min(v, a)", "concave", 0),
    ("sqrt(v)", "unknown function 'sqrt'", 0),
    ("v^2", "powers are not supported", 1),
    ("v**2", "powers are not supported", 1),
    ("nan*abs(v)", "not a finite number", 0),
    ("abs(v) + inf", "not a finite number", 9),
    ("1e400*v", "too large", 0),
    ("abs(vv - 25)", "unknown name 'vv'", 4),
    ("abs(v) + al", "'al' is a disturbance", 9),
    ("v >= 25", "not a comparison", 2),
    ("abs(v", "expected ')'", 5),
    ("abs(v, a)", "one argument", 5),
    ("v)", "unbalanced", 1),
    ("v +", "missing operand", 3),
    ("v ~ 2", "unexpected character '~'", 2),
])
def test_errors(text, words, pos):
    with pytest.raises(ObjectiveError) as info:
        parse(text)
    err = info.value
    assert isinstance(err, ProblemError) and isinstance(err, ValueError)
    msg = str(err)
    assert words in msg and "\n" not in msg
    assert err.pos == pos
    if pos is not None:
        assert f"{text[:pos]}>>>{text[pos:]}" in msg


@pytest.mark.parametrize("kwargs, words", [
    ({"linear": Linear((("v", float("nan")),))}, "finite number"),
    ({"abs_terms": ((float("inf"), Linear((("v", 1),))),)}, "finite number"),
    ({"abs_terms": ((-1, Linear((("v", 1),))),)}, "not convex"),
    ({"nominal": {"al": float("nan")}}, "finite number"),
])
def test_constructor_errors(kwargs, words):
    with pytest.raises(ObjectiveError, match=words):
        Objective(**kwargs)


def test_not_text():
    with pytest.raises(ObjectiveError, match="must be text"):
        parse_objective(3)


# --------------------------------------------------------------------------- round trip

NAMES = ["x", "y", "u"]  # states x, y; input u
coef = st.fractions(min_value=-20, max_value=20, max_denominator=12)
weight = st.fractions(min_value=0, max_value=20, max_denominator=12)
lin = st.tuples(st.dictionaries(st.sampled_from(NAMES), coef, max_size=3), coef)
raw_objective = st.tuples(lin, st.lists(st.tuples(weight, lin), max_size=4))


def build(raw) -> Objective:
    (lc, k), terms = raw
    return Objective(Linear.of(lc, k), tuple((w, Linear.of(c, b)) for w, (c, b) in terms))


def numpy_cost(raw, X, U) -> float:
    """sum_k f(x_{k+1}, u_k) from the generated terms directly, in floats."""
    (lc, k), terms = raw
    total = 0.0
    for step in range(len(U)):
        vals = {"x": X[step + 1, 0], "y": X[step + 1, 1], "u": U[step, 0]}

        def f(c, b, vals=vals):
            return sum(float(v) * vals[n] for n, v in c.items()) + float(b)

        total += f(lc, k) + sum(float(w) * abs(f(c, b)) for w, (c, b) in terms)
    return total


@settings(max_examples=150)
@given(raw_objective, st.integers(1, 3), st.integers(0, 2**31))
def test_round_trip_and_evaluation(raw, H, seed):
    obj = build(raw)
    assert parse_objective(str(obj)) == obj
    rng = np.random.default_rng(seed)
    X = rng.integers(-40, 40, size=(H + 1, 2)) / 8
    U = rng.integers(-40, 40, size=(H, 1)) / 8
    trace = {"x": [Fr(v) for v in X[:, 0]], "y": [Fr(v) for v in X[:, 1]],
             "u": [Fr(v) for v in U[:, 0]]}
    exact = obj.evaluate_trace(trace, H)
    assert isinstance(exact, Fr)
    assert float(exact) == pytest.approx(numpy_cost(raw, X, U), rel=1e-9, abs=1e-9)


@settings(max_examples=40)
@given(raw_objective, st.integers(0, 2**31))
def test_z3_encoding_and_lp_form_give_the_cost(raw, seed):
    """min over the auxiliary variables of the Z3 terms, and the LP form's value, equal the
    exact cost at fixed inputs."""
    sysm = LinearSystem([[1, Fr(1, 2)], [0, 1]], [[0], [1]], [[1], [0]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    p = Problem(system=sysm, x0=[1, -2], bounds={"u": [-3, 3], "w": [-1, 2]},
                formula="G[1,2](x >= -100)", horizon=2, objective=build(raw))
    u = (np.random.default_rng(seed).integers(-24, 24, size=(2, 1)) / 8).tolist()
    want = p.objective.evaluate(p, u)
    opt = z3.Optimize()
    cost, side = p.objective.encode_nominal(p, [[z3.RealVal(str(Fr(r[0])))] for r in u])
    opt.add(*side)
    opt.minimize(cost)
    assert opt.check() == z3.sat
    assert value_of(opt.model(), cost) == want
    lp = p.objective.lp_form(p)
    assert lp.value([Fr(r[0]) for r in u]) == want


def test_lp_form_arrays_solve_the_lp():
    """linprog over the LP form's arrays and Z3's Optimize over the Z3 terms find the same
    minimum of J over the input box (no spec)."""
    p = Problem.from_toml(GAMES / "car_following.toml").replace(
        horizon=3, formula="G[1,3](gap >= -1000)", objective="abs(v - 21) + 0.1*abs(a) - 0.01*gap")
    c, A, b, const = p.objective.lp_form(p).arrays()
    n = p.horizon * p.n_u
    lp = linprog(c, A_ub=A, b_ub=b, bounds=[(-6, 3)] * n + [(None, None)] * (len(c) - n),
                 method="highs")
    u = [[z3.Real(f"a{k}")] for k in range(p.horizon)]
    opt = z3.Optimize()
    opt.add(*[x for row in u for x in (row[0] >= -6, row[0] <= 3)])
    cost, side = p.objective.encode_nominal(p, u)
    opt.add(*side)
    opt.minimize(cost)
    assert opt.check() == z3.sat
    best = value_of(opt.model(), cost)
    assert lp.fun + const == pytest.approx(float(best), abs=1e-9)
    assert p.objective.evaluate(p, [[value_of(opt.model(), r[0])] for r in u]) == best


def test_affine_strategy_cost_is_linear_in_v_and_k():
    """Over the nominal run the inputs v_k + K_k . w_nom are linear in (v, K), and so are the
    objective's terms: the query is in QF_LRA (what the affine candidate query needs)."""
    p = Problem.from_toml(GAMES / "car_following.toml").replace(
        horizon=3, formula="G[1,3](gap >= 5)", objective="abs(v - 25) + 0.1*abs(a) + abs(vl - gap)")
    w = p.objective.nominal_disturbances(p)
    assert w[0] == [Fr(-3, 2)]
    v = [z3.Real(f"v{k}") for k in range(3)]
    K = [[z3.Real(f"K{k}_{j}") for j in range(k)] for k in range(3)]
    u = [[v[k] + sum((K[k][j] * z3.RealVal(str(w[j][0])) for j in range(k)), z3.RealVal(0))]
         for k in range(3)]
    cost, side = p.objective.encode_nominal(p, u)
    goal = z3.Goal()
    goal.add(*side, cost <= 100)
    lra = z3.Probe("is-qflra")  # after simplify (the probe wants monomials in normal form)
    assert lra(z3.Tactic("simplify")(goal)[0]) == 1.0
    bad = z3.Goal()
    bad.add(v[0] * K[1][0] <= 1)  # the probe does reject a product of parameters
    assert lra(z3.Tactic("simplify")(bad)[0]) == 0.0
    # at fixed parameters the minimum over the auxiliaries is the exact cost
    vals = {v[0]: Fr(1), v[1]: Fr(-2), v[2]: Fr(3, 2), K[1][0]: Fr(1, 3), K[2][0]: Fr(2),
            K[2][1]: Fr(-1)}
    opt = z3.Optimize()
    opt.add(*side, *[x == z3.RealVal(str(c)) for x, c in vals.items()])
    opt.minimize(cost)
    assert opt.check() == z3.sat
    nominal_u = [[Fr(1)], [Fr(-2) + Fr(1, 3) * w[0][0]], [Fr(3, 2) + 2 * w[0][0] - w[1][0]]]
    assert value_of(opt.model(), cost) == p.objective.evaluate(p, nominal_u)


def test_json_objective_needs_controls():
    from synth.results import SynthResult, Verdict

    r = SynthResult(verdict=Verdict.UNKNOWN, method="eps-cegis", game="dominant",
                    objective=Fr(1, 3))
    assert r.to_json()["objective"] is None
    r.controls_exact = ((Fr(0),),)
    assert r.to_json()["objective"] == "1/3"


def test_nominal_disturbance_is_the_midpoint_or_given():
    p = Problem.from_toml(f"{GAMES}/car_following.toml")
    q = p.replace(objective="gap")
    assert q.objective.nominal_disturbances(q)[0] == [Fr(-3, 2)]  # al in [-6, 3]
    r = q.replace(objective=Objective(Linear.of({"gap": 1}), nominal={"al": 0}))
    assert r.objective.nominal_disturbances(r)[0] == [Fr(0)]
    # a step the problem fixes keeps its value
    s = r.replace(step_bounds={("al", 0): [2, 2]})
    assert s.objective.nominal_disturbances(s)[:2] == [[Fr(2)], [Fr(0)]]
    # gap along the nominal run, by hand: gap' = gap - 0.2 v + 0.2 vl + 0.0133 (al - a)
    u = np.zeros((10, 1))
    gaps = [Fr(30)]
    v, vl, al = Fr(20), Fr(20), Fr(-3, 2)
    for _ in range(10):
        gaps.append(gaps[-1] - Fr(1, 5) * v + Fr(1, 5) * vl + Fr(133, 10000) * al)
        vl += Fr(1, 5) * al
    assert q.objective.evaluate(q, u) == sum(gaps[1:])


# --------------------------------------------------------------------------- problems

OBJECTIVE_TOML = """
[objective]
minimize = "abs(v - 25) + 0.1*abs(a)"
nominal = { al = 0 }
"""


def test_problem_file_objective(tmp_path):
    text = open(f"{GAMES}/car_following.toml").read() + OBJECTIVE_TOML
    f = tmp_path / "g.toml"
    f.write_text(text)
    p = Problem.from_toml(f)
    assert str(p.objective) == "abs(v - 25) + 0.1*abs(a)"
    assert p.objective.nominal == (("al", Fr(0)),)
    assert Problem.from_toml(f"{GAMES}/car_following_objective.toml").objective is not None


@pytest.mark.parametrize("table, key, words", [
    ('[objective]\nminimize = "-abs(v)"', "objective.minimize", "not convex"),
    ('[objective]\nminimize = "abs(vv)"', "objective.minimize", "unknown name 'vv'"),
    ('[objective]\nminimize = ""', "objective.minimize", "empty objective"),
    ('[objective]\nminimize = 3', "objective.minimize", "must be text such as"),
    ('[objective]\nnominal = { al = 0 }', "objective.minimize", "missing key 'minimize'"),
    ('[objective]\nminimize = "v"\nmaximize = "v"', "objective.maximize", "unknown key"),
    ('[objective]\nminimize = "v"\nnominal = { a = 0 }', "objective.nominal", "not a disturb"),
    ('[objective]\nminimize = "v"\nnominal = { al = nan }', "objective.nominal", "finite"),
    ('[objective]\nminimize = "v"\nnominal = { al = "0" }', "objective.nominal", "number"),
    ('[objective]\nminimize = "v"\nnominal = { al = 7 }', "objective.nominal", "outside"),
    ('[objective]\nminimize = "2e9*v"', "objective", "too large"),
    ('objective = "v"', "objective", "must be a table"),
])
def test_problem_file_objective_errors(tmp_path, table, key, words):
    base = open(f"{GAMES}/car_following.toml").read()
    if table.startswith("objective ="):  # a top-level key must come before the tables
        text = table + "\n" + base
    else:
        text = base + "\n" + table + "\n"
    f = tmp_path / "g.toml"
    f.write_text(text)
    with pytest.raises(ProblemError) as info:
        Problem.from_toml(f)
    assert info.value.key == key and words in str(info.value)
    assert "\n" not in str(info.value) and str(f) in str(info.value)


def test_problem_objective_argument():
    p = Problem.from_toml(f"{GAMES}/car_following.toml")
    with pytest.raises(ObjectiveError, match="unknown name 'speed'"):
        p.replace(objective="abs(speed)")
    with pytest.raises(ObjectiveError, match="unknown name 'z'"):
        p.replace(objective=Objective(Linear.of({"z": 1})))
    with pytest.raises(ProblemError, match="must be a synth.objective.Objective or text"):
        p.replace(objective=3)
    assert p.objective is None and p.replace(objective="v").objective == parse("v")


# --------------------------------------------------------------------------- small games


def small_game(seed: int) -> Problem:
    """A random linear game: 1-2 states, 1-2 inputs, one box disturbance, H = 1..2, a
    conjunction of interval constraints on the states at steps 1..H (x0 = 0 lies outside)."""
    rng = np.random.default_rng(seed)
    nx, nu, H = int(rng.integers(1, 3)), int(rng.integers(1, 3)), int(rng.integers(1, 3))
    states = [f"x{i}" for i in range(nx)]
    inputs = [f"u{i}" for i in range(nu)]
    A = [[Fr(int(rng.integers(-2, 3)), 2) if i != j else Fr(1) for j in range(nx)]
         for i in range(nx)]
    B = [[Fr(int(rng.integers(-2, 3)), 2) for _ in range(nu)] for _ in range(nx)]
    for i in range(min(nx, nu)):
        B[i][i] = Fr(1)
    C = [[Fr(int(rng.integers(-1, 2)), 2)] for _ in range(nx)]
    sysm = LinearSystem(A, B, C, states=states, inputs=inputs, disturbances=["w"])
    bounds = {n: [-2, 2] for n in inputs}
    bounds["w"] = [Fr(-1, 4), Fr(1, 4)]
    lo = [Fr(int(rng.integers(1, 5)), 4) for _ in states]
    parts = [f"{s} >= {lo_} & {s} <= {lo_ + Fr(int(rng.integers(3, 9)), 4)}"
             for s, lo_ in zip(states, lo, strict=True)]
    formula = f"G[1,{H}]({' & '.join(parts)})"
    return Problem(system=sysm, x0=[Fr(0)] * nx, bounds=bounds, formula=formula, horizon=H,
                   eps=Fr(1, 20))


# (seed, candidate mode, verdict, oracle calls, boxes, controls) of eps-cegis without an
# objective, recorded at 769088e (before synth.objective existed), each in a fresh Z3 context
RECORDED = [
    (0, "all", "none", 1, 0, None),
    (0, "latest", "none", 1, 0, None),
    (1, "all", "dominant", 4, 1,
     (("93244669/83886080", "-1064295/16777216"), ("0", "-1/8"))),
    (1, "latest", "dominant", 4, 1,
     (("93244669/83886080", "-1064295/16777216"), ("0", "-1/8"))),
    (2, "all", "none", 1, 0, None),
    (3, "all", "dominant", 2, 0, (("3291879/5242880",),)),
    (4, "all", "dominant", 4, 1, (("-3/16", "59/80"), ("17/80", "-17/80"))),
    (4, "latest", "dominant", 4, 1, (("-3/16", "59/80"), ("17/80", "-17/80"))),
    (5, "all", "dominant", 4, 1, (("17/100", "101/100"),)),
    (6, "all", "dominant", 2, 0, (("4/5", "0"), ("0", "0"))),
    (7, "all", "none", 5, 2, None),
    (8, "all", "dominant", 4, 1, (("47/40",),)),
    (10, "all", "dominant", 4, 1, (("3/10", "39/40"),)),
    (11, "all", "dominant", 2, 0, (("4/5",), ("0",))),
]


@pytest.mark.parametrize("seed, cand, verdict, calls, boxes, controls", RECORDED)
def test_without_an_objective_nothing_changes(seed, cand, verdict, calls, boxes, controls):
    fresh_context()  # Z3's models depend on the terms made before (synth.smt.fresh_context)
    r = solve(small_game(seed), options=EpsCegisOptions(candidate=cand), seed=seed)
    got = None if r.controls_exact is None else \
        tuple(tuple(str(c) for c in row) for row in r.controls_exact)
    assert (str(r.verdict), r.oracle_calls, len(r.boxes), got) == \
        (verdict, calls, boxes, controls)
    assert r.objective is None and r.to_json()["objective"] is None


def random_objective(seed: int, p: Problem):
    """Raw terms ``[(weight, {name: coef}, const)]`` (weight None: a linear term) and their
    text, written here (not by synth's printer)."""
    rng = np.random.default_rng(1000 + seed)
    terms = []
    for s in p.system.states:
        terms.append((Fr(int(rng.integers(1, 5)), 2), {s: Fr(1)}, -Fr(int(rng.integers(0, 9)), 4)))
    for u in p.system.inputs:
        terms.append((Fr(int(rng.integers(0, 3)), 4), {u: Fr(1)}, Fr(0)))
    if rng.random() < 0.5:
        terms.append((None, {p.system.inputs[0]: Fr(int(rng.integers(-2, 3)), 4)}, Fr(0)))
    text = []
    for w, c, k in terms:
        body = " + ".join(f"({v})*{n}" for n, v in c.items()) + f" + ({k})"
        text.append(f"({body})" if w is None else f"({w})*abs({body})")
    return terms, " + ".join(text)


def affine_maps(p: Problem, w_nom: float):
    """Each state at steps 0..H as (matrix over the flat inputs, vector over the flat
    disturbances, constant), by simulating unit inputs (floats)."""
    H, nu = p.horizon, p.n_u
    base = p.simulate(np.zeros((H, nu)), np.zeros((H, 1)))
    out = {}
    for s in p.system.states:
        M = np.zeros((H + 1, H * nu))
        N = np.zeros((H + 1, H))
        for j in range(H * nu):
            e = np.zeros(H * nu)
            e[j] = 1
            M[:, j] = p.simulate(e.reshape(H, nu), np.zeros((H, 1)))[s] - base[s]
        for j in range(H):
            e = np.zeros(H)
            e[j] = 1
            N[:, j] = p.simulate(np.zeros((H, nu)), e.reshape(H, 1))[s] - base[s]
        out[s] = (M, N, base[s])
    return out


def lp_optimum(p: Problem, terms, eps: float, w_nom: float = 0.0):
    """min J over controllers of worst-case robustness >= eps: every predicate's worst case
    over the box W^H is at a vertex (a sum of per-coordinate minima), so the set is a
    polytope; the abs terms get epigraph variables. None when infeasible."""
    H, nu = p.horizon, p.n_u
    n = H * nu
    maps = affine_maps(p, w_nom)
    w_lo, w_hi = -0.25, 0.25

    def form(name, k):  # (gradient over u, constant) of signal name at cost step k
        if name in maps:
            M, N, m = maps[name]
            return M[k + 1], m[k + 1] + N[k + 1].sum() * w_nom
        g = np.zeros(n)
        g[k * nu + p.system.inputs.index(name)] = 1
        return g, 0.0

    n_abs = sum(w is not None for w, _, _ in terms) * H
    c = np.zeros(n + n_abs)
    const, A_ub, b_ub, r = 0.0, [], [], 0
    for k in range(H):
        for w, coefs, k0 in terms:
            g = sum(float(v) * form(nm, k)[0] for nm, v in coefs.items())
            g0 = sum(float(v) * form(nm, k)[1] for nm, v in coefs.items()) + float(k0)
            if w is None:
                c[:n] += g
                const += g0
                continue
            c[n + r] = float(w)
            for sgn in (1, -1):  # sgn (g u + g0) <= t
                row = np.zeros(n + n_abs)
                row[:n], row[n + r] = sgn * g, -1
                A_ub.append(row)
                b_ub.append(-sgn * g0)
            r += 1
    for pr in synth.predicates(p.formula):
        (s, a), = pr.terms  # rho = sign (a x - const): x >= l or h - x
        a, k0 = float(a * pr.sign), float(pr.const * pr.sign)
        M, N, m = maps[s]
        for t in range(1, H + 1):
            # a (M u + N w + m) >= const + eps for all w: worst w per coordinate
            worst = sum(min(a * N[t, j] * w_lo, a * N[t, j] * w_hi) for j in range(H))
            row = np.zeros(n + n_abs)
            row[:n] = -a * M[t]
            A_ub.append(row)
            b_ub.append(a * m[t] + worst - k0 - eps)
    bounds = [(-2, 2)] * n + [(None, None)] * n_abs
    res = linprog(c, A_ub=np.array(A_ub), b_ub=np.array(b_ub), bounds=bounds, method="highs")
    return res.fun + const if res.status == 0 else None


def check_optimal(p: Problem, terms, r, w_nom: float = 0.0, tol: float = 1e-7):
    eps = float(p.eps)
    opt_eps, opt_0 = lp_optimum(p, terms, eps, w_nom), lp_optimum(p, terms, 0.0, w_nom)
    if opt_0 is None:
        assert r.verdict == "none"
        return
    if opt_eps is not None:
        assert r.verdict == "dominant", "a controller of robustness >= eps exists (Lemma 2)"
    if r.verdict != "dominant":
        assert r.verdict == "none" and opt_eps is None
        return
    assert synth.exact.verify(p, r.controls_exact)
    assert r.objective == p.objective.evaluate(p, r.controls_exact)
    assert r.oracle_calls <= r.oracle_call_bound
    J = float(r.objective)
    assert J >= opt_0 - tol  # it is dominant: robustness >= 0
    if opt_eps is not None:
        assert J <= opt_eps + tol  # no worse than the best eps-robust controller


@pytest.mark.parametrize("seed", range(16))
def test_optimal_eps_cegis_against_the_lp_optimum(seed):
    base = small_game(seed)
    terms, text = random_objective(seed, base)
    p = base.replace(objective=text)
    r = solve(p, seed=seed, timeout_s=120)
    check_optimal(p, terms, r)
    assert r.to_json()["objective"] == (None if r.objective is None else str(r.objective))
    if r.objective is not None:
        assert Fr(json.loads(json.dumps(r.to_json()))["objective"]) == r.objective


@pytest.mark.parametrize("seed", [1, 4, 5, 8, 10])
def test_optimal_with_nominal_latest_mode_and_hints(seed):
    base = small_game(seed)
    terms, text = random_objective(seed, base)
    p = base.replace(objective=parse_objective(text, {"w": Fr(1, 8)}))
    zeros = np.zeros((p.horizon, p.n_u))
    for opts in (EpsCegisOptions(candidate="latest"),
                 EpsCegisOptions(hints=[zeros, np.full_like(zeros, 2.0)])):
        r = solve(p, seed=seed, timeout_s=120, options=opts)
        check_optimal(p, terms, r, w_nom=0.125)


def test_a_winning_hint_is_only_an_incumbent():
    """Without an objective a winning hint is returned; with one the search goes on and
    finds the cheaper controller."""
    p = Problem.from_toml(f"{GAMES}/car_following.toml")
    hint = np.full((10, 1), -1.0)  # braking: it wins, and it is slow
    plain = solve(p, options=EpsCegisOptions(hints=[hint]))
    assert plain.verdict == "dominant" and plain.controls_exact[0][0] == -1
    q = p.replace(objective="abs(v - 25) + 0.1*abs(a)")
    best = solve(q, timeout_s=120)
    hinted = solve(q, options=EpsCegisOptions(hints=[hint]), timeout_s=120)
    assert hinted.objective == best.objective < q.objective.evaluate(q, hint)
    assert synth.exact.verify(q, hinted.controls_exact)
    assert hinted.oracle_calls <= hinted.oracle_call_bound


def finite_game(seed: int) -> tuple[Problem, float]:
    """x' = x + u + w, u in [-1, 1], w in {-1/4, 0, 1/4}, a disjunctive spec."""
    rng = np.random.default_rng(seed)
    H = int(rng.integers(1, 3))
    far = Fr(int(rng.integers(2, 6)), 4)
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    return Problem(system=sysm, x0=[Fr(int(rng.integers(-2, 3)), 4)],
                   bounds={"u": [-1, 1], "w": {"choices": [Fr(-1, 4), 0, Fr(1, 4)]}},
                   formula=f"F[1,{H}](x >= {far} | x <= -{far}) & G[1,{H}](x <= 2 & x >= -2)",
                   horizon=H, eps=Fr(1, 10),
                   objective=f"abs(u) + {Fr(int(rng.integers(0, 4)), 4)}*abs(x - 1/2)"), far


@pytest.mark.parametrize("seed", range(6))
def test_optimal_against_a_grid_on_finite_disturbances(seed):
    """The returned cost is at most that of every grid controller whose worst-case
    robustness over the 3**H disturbance sequences is >= eps."""
    p, _ = finite_game(seed)
    H = p.horizon
    grid = np.linspace(-1, 1, 81 if H == 1 else 41)
    ws = [np.array(w, float).reshape(H, 1)
          for w in itertools.product([-0.25, 0.0, 0.25], repeat=H)]
    k = float(p.objective.abs_terms[-1][0]) if len(p.objective.abs_terms) > 1 else 0.0
    best = None
    for us in itertools.product(grid, repeat=H):
        u = np.array(us).reshape(H, 1)
        if min(p.rho(u, w) for w in ws) < float(p.eps) + 1e-9:
            continue
        x = p.simulate(u, np.zeros((H, 1)))["x"]  # nominal w: the midpoint 0
        J = float(np.abs(u).sum() + k * np.abs(x[1:] - 0.5).sum())
        best = J if best is None else min(best, J)
    r = solve(p, seed=seed, timeout_s=120)
    if best is not None:
        assert r.verdict == "dominant"
        assert float(r.objective) <= best + 1e-9
    if r.verdict == "dominant":
        assert synth.exact.verify(p, r.controls_exact)
        assert r.objective == p.objective.evaluate(p, r.controls_exact)


def test_none_stays_none_with_an_objective():
    for name in ("rps_continuous", "rps_discrete", "pursuit"):
        p = Problem.from_toml(f"{GAMES}/{name}.toml")
        q = p.replace(objective=f"abs({p.system.inputs[0]})")
        assert solve(p).verdict == "none" and solve(q).verdict == "none"


def test_env_dominant_ignores_the_objective():
    p = Problem.from_toml(f"{GAMES}/rps_continuous.toml").replace(objective="abs(u)")
    r = solve(p, game="env-dominant")
    assert r.objective is None


# --------------------------------------------------------------------------- rhsim solve


def test_rhsim_solve_prints_the_exact_objective(capsys):
    from scripts.cli import main

    path = str(GAMES / "car_following_objective.toml")
    assert main(["solve", path, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    p = Problem.from_toml(path)
    assert out["verdict"] == "dominant"
    rows = [[Fr(c) for c in row] for row in out["controls_exact"]]
    assert Fr(out["objective"]) == p.objective.evaluate(p, rows)
    assert synth.exact.verify(p, rows)


@pytest.mark.parametrize("text, words", [
    ("-abs(v)", "not convex"), ("abs(speed)", "unknown name 'speed'"),
    ("nan*abs(v)", "not a finite number"), ("abs(v)*abs(a)", "not convex"),
])
def test_rhsim_solve_bad_objective_is_one_line_exit_2(tmp_path, capsys, text, words):
    from scripts.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text((GAMES / "car_following.toml").read_text()
                   + f'\n[objective]\nminimize = "{text}"\n')
    assert main(["solve", str(bad)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and words in err
    assert "[objective.minimize]" in err and str(bad) in err


# --------------------------------------------------------------------------- the benchmark's oracle
# scripts/bench/optimal.py computes the exact optimum by Z3's quantifier elimination and
# Optimize, proved afterwards; here it is checked against the float LP above (an independent
# method) and against optimal eps-CEGIS on tiny games of the random-games benchmark.


@pytest.mark.parametrize("seed", [1, 4, 5, 8])
def test_bench_oracle_agrees_with_the_lp_optimum(seed):
    from scripts.bench.optimal import exact_optimum

    base = small_game(seed)
    terms, text = random_objective(seed, base)
    p = base.replace(objective=text)
    for eps, threshold in ((Fr(p.eps), float(p.eps)), (None, 0.0)):
        got, want = exact_optimum(p, terms, eps), lp_optimum(p, terms, threshold)
        if want is None:
            assert got.status == "infeasible"
            continue
        assert got.status == "optimal" and got.proved is True
        assert float(got.value) == pytest.approx(want, abs=1e-7)
        assert p.objective.evaluate(p, got.controls) == got.value


@pytest.mark.parametrize("seed", [10, 32, 36, 39])
def test_optimal_eps_cegis_against_the_bench_oracle(seed):
    """OPT_0 <= J <= OPT_eps exactly (tolerance 0), "none" iff no eps-robust controller,
    on random games with disjunctive specs (the LP oracle above needs conjunctions)."""
    from scripts.bench.optimal import compare

    fresh_context()
    row = compare(seed, timeout_s=60)
    e, z = row["opt_eps"], row["opt_0"]
    assert e.status in ("optimal", "infeasible") and z.status in ("optimal", "infeasible")
    assert e.proved in (True, None) and z.proved in (True, None)
    if e.status == "optimal":
        assert row["verdict"] == "dominant" and row["z3_verdict"] == "dominant"
        assert z.value <= row["J"] <= e.value
    elif z.status == "infeasible":
        assert row["verdict"] == "none" and row["z3_verdict"] == "none"
    assert row["agree"], row["problems"]


@settings(max_examples=40)
@given(raw_objective, st.integers(0, 2**31), st.integers(1, 4))
def test_float_form_of_the_plan_search_matches_the_exact_lp_form(raw, seed, H):
    """``synth.linear``'s float objective (cached parts, numpy) equals the exact LP form's
    numbers to float rounding, at random start states and nominal disturbances."""
    from synth.linear import _objective_float

    rng = np.random.default_rng(seed)
    sysm = LinearSystem([[1, Fr(1, 2)], [0, 1]], [[0], [1]], [[1], [0]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    x0 = (rng.integers(-40, 40, size=2) / 8).tolist()
    lo = float(rng.integers(-8, 0) / 4)
    p = Problem(system=sysm, x0=x0, bounds={"u": [-3, 3], "w": [lo, 2]},
                formula=f"G[1,{H}](x >= -100)", horizon=H, objective=build(raw))
    cost, rows = _objective_float(p)
    lp = p.objective.lp_form(p)
    assert cost == pytest.approx([float(c) for c in lp.cost], abs=1e-9)
    assert len(rows) == len(lp.rows)
    for (w, a, b), (we, ae, be) in zip(rows, lp.rows, strict=True):
        assert w == float(we)
        assert a == pytest.approx([float(v) for v in ae], abs=1e-9)
        assert b == pytest.approx(float(be), rel=1e-9, abs=1e-9)
