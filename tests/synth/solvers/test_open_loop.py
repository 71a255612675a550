"""The open-loop synthesizers of synth.solvers against the paper's examples and its guarantees.

Every "dominant" answer is re-checked here *independently* of synth.solvers: the dynamics are
unrolled by this file's own code (exact Fractions), and either every opponent sequence of a
finite set is enumerated and the Boolean semantics evaluated exactly, or the negated formula is
built with ``synth.smt.holds`` over this file's own Z3 unrolling and shown unsatisfiable; and
many sampled opponent sequences (the set's corners included) are evaluated numerically.

Guarantees checked on random small linear games (scripts.bench.synth.random_game):
soundness (every method and option combination sampled), eps-completeness (z3-direct with the
same eps decides the eps-strengthened question), the oracle-call bound
(``oracle_calls <= oracle_call_bound``) and the box radii the bound rests on (Lemma 1).
"""

from __future__ import annotations

import itertools
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import z3

from scripts.bench.synth import car_following, random_game
from synth import EpsCegisOptions, MemorylessOptions, solve
from synth.errors import SynthError
from synth.oracles import verify_dominant
from synth.problem import Problem
from synth.reference import satisfied_naive
from synth.smt import holds
from synth.stl import (
    to_fraction,
)
from synth.systems import Choices, LinearSystem

GAMES = Path(__file__).resolve().parents[3] / "scenarios" / "games"

OPTION_COMBOS = [dict(options=EpsCegisOptions(candidate=c)) for c in ("latest", "all", "none")]


@pytest.fixture(scope="module")
def rps_discrete():
    return Problem.from_toml(GAMES / "rps_discrete.toml")


@pytest.fixture(scope="module")
def rps_continuous():
    return Problem.from_toml(GAMES / "rps_continuous.toml")


@pytest.fixture(scope="module")
def car():
    return Problem.from_toml(GAMES / "car_following.toml")


# =========================================================================== independent checks


def _zq(x):
    if isinstance(x, z3.ExprRef):
        return x
    f = to_fraction(x)
    return z3.RealVal(f"{f.numerator}/{f.denominator}")


def _unroll(P: Problem, u, w, num):
    """x_{t+1} = A x_t + B u_t + C w_t + c from the exact matrices, in the arithmetic ``num``
    gives (Fractions, or Z3 terms)."""
    S = P.system
    A, B, C, c = S.A_exact, S.B_exact, S.C_exact, S.c_exact
    nx, nu, nw = len(S.states), len(S.inputs), len(S.disturbances)
    xs = [[num(v) for v in P.x0]]
    for t in range(P.horizon):
        x = xs[-1]
        nxt = []
        for i in range(nx):
            e = num(c[i])
            for k in range(nx):
                if A[i][k]:
                    e = e + num(A[i][k]) * x[k]
            for k in range(nu):
                if B[i][k]:
                    e = e + num(B[i][k]) * num(u[t][k])
            for k in range(nw):
                if C[i][k]:
                    e = e + num(C[i][k]) * num(w[t][k])
            nxt.append(e)
        xs.append(nxt)
    tr = {n: [xs[t][i] for t in range(P.horizon + 1)] for i, n in enumerate(S.states)}
    tr.update({n: [num(u[t][i]) for t in range(P.horizon)] for i, n in enumerate(S.inputs)})
    tr.update({n: [num(w[t][i]) for t in range(P.horizon)]
               for i, n in enumerate(S.disturbances)})
    return tr


def _opponent_sets(P: Problem, who: str):
    names = P.system.disturbances if who == "u" else P.system.inputs
    return [[P.set_at(n, t) for n in names] for t in range(P.horizon)]


def _split(who, ctrl, opp):
    return (ctrl, opp) if who == "u" else (opp, ctrl)


def independently_wins(P: Problem, ctrl, who: str = "u") -> bool:
    """``ctrl`` (H rows) wins against every opponent sequence: for the system phi holds, for
    the environment phi fails. Finite opponent sets are enumerated (exact Fractions);
    otherwise the negated goal, via ``holds`` over this file's own unrolling, must be unsat."""
    ctrl = [[to_fraction(v) for v in row] for row in ctrl]
    sets = _opponent_sets(P, who)
    flat = [s for row in sets for s in row]
    n = len(sets[0])
    if all(isinstance(s, Choices) for s in flat):
        for combo in itertools.product(*(s.values for s in flat)):
            opp = [list(combo[t * n:(t + 1) * n]) for t in range(P.horizon)]
            tr = _unroll(P, *_split(who, ctrl, opp), Fraction)
            if satisfied_naive(P.formula, tr, 0) != (who == "u"):
                return False
        return True
    opp = [[z3.Real(f"indep_{t}_{i}") for i in range(n)] for t in range(P.horizon)]
    s = z3.Solver()
    for row, vrow in zip(sets, opp, strict=True):
        for st, v in zip(row, vrow, strict=True):
            if isinstance(st, Choices):
                s.add(z3.Or([v == _zq(c) for c in st.values]))
            else:
                s.add(v >= _zq(st.lo), v <= _zq(st.hi))
    goal = holds(P.formula, _unroll(P, *_split(who, ctrl, opp), _zq))
    s.add(z3.Not(goal) if who == "u" else goal)
    return s.check() == z3.unsat


def sampled_worst(P: Problem, ctrl, who: str = "u", n: int = 64, seed: int = 0) -> float:
    """The least robustness (of phi for "u", of not phi for "w") over sampled opponent
    sequences, the two constant corner sequences included."""
    rng = np.random.default_rng(seed)
    sets = _opponent_sets(P, who)
    c = np.array([[float(v) for v in row] for row in ctrl])
    worst = np.inf
    for k in range(n):
        opp = np.array([[float(s.lo) if k == 0 else float(s.hi) if k == 1 else s.sample(rng)
                         for s in row] for row in sets])
        r = P.rho(*_split(who, c, opp))
        worst = min(worst, r if who == "u" else -r)
    return worst


def check_dominant(P: Problem, res, who: str = "u") -> None:
    assert res.verdict == "dominant"
    n = P.n_u if who == "u" else P.n_w
    assert res.controls.shape == (P.horizon, n)
    assert np.array_equal(res.controls, np.array(res.controls_exact, dtype=float))
    assert independently_wins(P, res.controls_exact, who), (res.method, res.game)
    assert sampled_worst(P, res.controls_exact, who) >= -1e-9


def check_bound(res) -> None:
    """Termination within the paper's bound, and the box radii its packing argument uses."""
    if res.oracle_call_bound is not None:
        assert res.oracle_calls <= res.oracle_call_bound, (res.method, res.oracle_calls,
                                                           res.oracle_call_bound)
    if res.method == "eps-cegis" and res.lipschitz:
        r_min = res.eps / res.lipschitz
        assert all(r >= r_min * (1 - 1e-6) for _, r in res.boxes), "box below R_min (Lemma 1)"
    check_packing(res)


def check_packing(res) -> None:
    """What Lemma 1's count rests on, checked on the run itself (the bound is often 1e17 or
    more, which no run approaches): every removed box is centred outside the open boxes
    removed before it (the candidate was chosen there), so the centres are a packing whose
    size the volume argument bounds. A solver that re-proposed a removed candidate fails."""
    boxes = res.boxes_exact
    for j, (cj, _, _) in enumerate(boxes):
        for i, (ci, ri, _) in enumerate(boxes[:j]):
            assert max(abs(a - b) for a, b in zip(cj, ci, strict=True)) >= ri, (
                f"box {j} is centred inside box {i} (radius {ri})")


# =========================================================================== paper examples


def test_rps_discrete_naive_says_none_after_three_candidates(rps_discrete):
    res = solve(rps_discrete, method="naive")
    assert res.verdict == "none"
    assert res.iterations == 3  # the paper: "no dominant strategy in 3 iterations"
    assert len(res.counterexamples) == 3
    check_bound(res)


@pytest.mark.parametrize("rounds", [5, 20])
def test_rps_discrete_memoryless_oscillates(rps_discrete, rounds):
    res = solve(rps_discrete, method="memoryless", options=MemorylessOptions(max_rounds=rounds))
    assert res.verdict == "unknown" and "round limit" in res.reason
    assert res.oracle_calls == 2 * rounds == res.oracle_call_bound
    moves = [tuple(c) for c in res.counterexamples]
    assert len(moves) == rounds and len(set(moves)) < rounds  # it cycles: moves repeat


@pytest.mark.parametrize("method", ["eps-cegis", "z3-direct"])
def test_rps_discrete_none(rps_discrete, method):
    res = solve(rps_discrete, method=method)
    assert res.verdict == "none" and res.controls is None
    check_bound(res)


@pytest.mark.parametrize("opts", OPTION_COMBOS, ids=lambda o: o["options"].candidate)
def test_rps_discrete_eps_cegis_every_option(rps_discrete, opts):
    res = solve(rps_discrete, **opts)
    assert res.verdict == "none"
    assert res.eps == 0.25
    check_bound(res)


def test_rps_continuous_eps_cegis_none_with_lipschitz_one(rps_continuous):
    res = solve(rps_continuous)
    assert res.verdict == "none"
    assert res.lipschitz == 1  # the paper's Example "Continuous RPS": L_u = 1
    assert res.eps == 0.125
    check_bound(res)
    assert solve(rps_continuous, method="z3-direct").verdict == "none"


@pytest.mark.parametrize("method", ["eps-cegis", "z3-direct"])
def test_rps_continuous_no_dominant_for_p2_either(rps_continuous, method):
    res = solve(rps_continuous, method=method, game="env-dominant")
    assert res.verdict == "none"
    assert res.game == "env-dominant"


@pytest.mark.parametrize("kw", [dict(method="eps-cegis"), dict(method="z3-direct"),
                                dict(method="memoryless"),
                                dict(method="eps-cegis",
                                     options=EpsCegisOptions(candidate="all"))],
                         ids=lambda k: "-".join(map(str, k.values())))
def test_car_following_dominant(car, kw):
    res = solve(car, **kw)
    check_dominant(car, res)
    assert res.controls.shape == (10, 1)
    assert res.robustness is not None and res.robustness >= 0  # worst-case, exact (Optimize)
    assert verify_dominant(car, res.controls_exact)
    assert sampled_worst(car, res.controls_exact) >= res.robustness - 1e-9


def test_naive_on_boxes_raises_a_clear_error(car):
    with pytest.raises(SynthError, match=r"naive.*finite input sets.*eps-cegis"):
        solve(car, method="naive")


# =========================================================================== env-dominant


def _push_game(H: int = 2) -> Problem:
    """x' = x + u + w, u in [-1, 1], w in [-5, 5], phi = G[1,H](x <= 2): w = 5 always wins."""
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    return Problem(system=sysm, x0=[0], bounds={"u": [-1, 1], "w": [-5, 5]},
                   formula=f"G[1,{H}](x <= 2)", horizon=H, eps=Fraction(1, 4))


@pytest.mark.parametrize("method", ["eps-cegis", "z3-direct", "memoryless"])
def test_env_dominant_finds_the_environments_winning_sequence(method):
    P = _push_game()
    assert solve(P, method=method).verdict in ("none", "unknown")
    res = solve(P, method=method, game="env-dominant")
    check_dominant(P, res, who="w")
    # and, sampled: every u loses against it (phi's robustness <= 0)
    rng = np.random.default_rng(1)
    for _ in range(50):
        u = rng.uniform(-1, 1, (P.horizon, 1))
        assert P.rho(u, res.controls) <= 1e-9
    check_bound(res)


# =========================================================================== random games


def _runs_for(seed: int, P: Problem):
    """The method/option combinations sampled for one random game."""
    rng = np.random.default_rng(10_000 + seed)
    out = [dict(method="eps-cegis", **OPTION_COMBOS[int(rng.integers(len(OPTION_COMBOS)))])]
    baseline = ("z3-direct", "memoryless", "naive", "eps-cegis")[seed % 4]
    finite = all(isinstance(s, Choices) for s in P.flat_sets("u"))
    if baseline == "naive" and not finite:
        baseline = "z3-direct"
    out.append(dict(method=baseline))
    if seed % 3 == 0:
        out.append(dict(method="z3-direct", eps=P.eps))
    return out


@pytest.mark.slow
def test_soundness_and_bound_on_random_games():
    """Every "dominant" (any method, either game) survives the independent checks."""
    counts = {"dominant": 0, "none": 0, "unknown": 0}
    for seed in range(300):
        P = random_game(seed, eps=Fraction(1, 2))
        game = ("dominant", "env-dominant")[seed % 2]
        who = "u" if game == "dominant" else "w"
        for kw in _runs_for(seed, P):
            if kw["method"] == "naive" and game == "env-dominant":
                kw = dict(method="z3-direct")
            res = solve(P, game=game, timeout_s=2, **kw)
            counts[res.verdict] += 1
            check_bound(res)
            if res.verdict == "dominant":
                check_dominant(P, res, who)
    total = sum(counts.values())
    assert counts["dominant"] >= 100 and counts["none"] >= 100, counts  # both kinds exercised
    assert counts["unknown"] <= 0.1 * total, counts


def test_eps_completeness_on_random_games():
    """Where a controller with worst-case robustness >= eps exists (z3-direct, explicit eps,
    says "dominant"), eps-cegis never says "none" (Thm. eps-Completeness)."""
    decided = 0
    for seed in range(120):
        P = random_game(1000 + seed, eps=Fraction(1, 2))
        game = ("dominant", "env-dominant")[seed % 2]
        ref = solve(P, method="z3-direct", eps=P.eps, game=game, timeout_s=3)
        if ref.verdict != "dominant":
            continue
        decided += 1
        for opts in (OPTION_COMBOS[seed % len(OPTION_COMBOS)], {}):
            res = solve(P, game=game, timeout_s=3, **opts)
            assert res.verdict != "none", (seed, game, opts)
            check_bound(res)
    assert decided >= 30


def test_exact_answers_agree_on_finite_random_games():
    """naive (Alg. 1) and z3-direct decide the exact question; they agree, and eps-cegis
    never claims "dominant" where z3-direct proved there is none."""
    n = 0
    for seed in range(400):
        P = random_game(seed, eps=Fraction(1, 2))
        if not all(isinstance(s, Choices) for s in P.flat_sets("u")):
            continue
        n += 1
        a = solve(P, method="naive")
        b = solve(P, method="z3-direct")
        assert a.verdict == b.verdict, seed
        check_bound(a)
        if b.verdict == "none":
            assert solve(P).verdict != "dominant"
    assert n >= 20


# =========================================================================== regressions


def test_lazy_boxes_keep_the_minimum_radius():
    # candidate="none" proposes inputs with 0 < rho < eps against old counterexamples; boxes
    # for those were as small as 1e-12 R_min before the fix (no packing bound)
    for seed in (7, 49, 56, 70, 80):
        res = solve(random_game(seed, eps=Fraction(1, 2)),
                    options=EpsCegisOptions(candidate="none"), timeout_s=5)
        check_bound(res)


def test_integral_worst_case_is_reported(car):
    # Z3's Optimize reports an integral optimum as an Int numeral; it used to become None
    res = solve(car, method="z3-direct")
    assert res.robustness is not None


# =========================================================================== budgets, options


@pytest.mark.parametrize("method", ["eps-cegis", "z3-direct", "memoryless"])
def test_tiny_timeout_gives_unknown_with_statistics(method):
    P = car_following(30, 30)
    res = solve(P, method=method, timeout_s=1e-4)
    assert res.verdict == "unknown"
    assert res.controls is None and res.controls_exact is None
    assert "budget" in res.reason or "time" in res.reason
    # the budget stops the search at the first check: at most the call under way (unbudgeted,
    # eps-cegis makes 48 calls here and memoryless 40)
    assert res.seconds > 0 and res.oracle_calls <= 1 and res.iterations <= 1
    assert res.to_json()["verdict"] == "unknown"


def test_deterministic_call_budget(car):
    res = solve(car, options=EpsCegisOptions(max_calls=1))
    assert res.verdict == "unknown" and res.oracle_calls <= 1


@pytest.mark.parametrize("kw, phrase", [
    (dict(eps=0), "eps must be > 0"),
    (dict(eps=-0.5), "eps must be > 0"),
    (dict(timeout_s=0), "timeout must be > 0"),
    (dict(timeout_s=-1), "timeout must be > 0"),
    (dict(method="magic"), "unknown method 'magic'; expected one of eps-cegis"),
    (dict(game="coop"), "unknown game 'coop'; expected one of dominant, env-dominant"),
    (dict(options=MemorylessOptions()), "takes options of type EpsCegisOptions"),
    (dict(method="memoryless", options=EpsCegisOptions()), "of type MemorylessOptions"),
])
def test_bad_options_raise_clear_errors(rps_discrete, kw, phrase):
    with pytest.raises(SynthError) as info:
        solve(rps_discrete, **kw)
    assert phrase in str(info.value)


@pytest.mark.parametrize("make, phrase", [
    (lambda: EpsCegisOptions(candidate="best"), "candidate must be"),
    (lambda: EpsCegisOptions(max_calls=0), "max_calls"),
    (lambda: MemorylessOptions(max_rounds=0), "max_rounds"),
])
def test_bad_option_values_raise_clear_errors(make, phrase):
    with pytest.raises(SynthError, match=phrase):
        make()
