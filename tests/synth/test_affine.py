"""Affine causal strategies (synth.solvers.affine, issue 11): soundness through the exact check
synth.exact.verify_affine, eps-completeness relative to the affine class (against a brute-force
grid over theta and Z3's nested-quantifier query), the verdicts, the tree JSON, and the
checker's own rejections."""

from __future__ import annotations

import itertools
from fractions import Fraction as Fr

import numpy as np
import pytest
import z3

from synth.errors import InputError
from synth.exact import verify_affine
from synth.parser import parse
from synth.problem import Problem
from synth.robustness import robustness
from synth.smt import CACHED, at_least, symbolic_trace
from synth.solvers.affine import solve_affine
from synth.solvers.affine_guard import guard
from synth.solvers.affine_result import AffineStrategy, json_bound
from synth.solvers.nested import nested_query
from synth.systems import Box, Choices, LinearSystem

EPS = Fr(1, 40)


def pursuit(H, r, c, *, b=1, u_hi=1, eps=EPS, margin=0) -> Problem:
    """x' = x + b u, y' = y + w, |u| <= u_hi, |w| <= r, keep |x - y| <= c - margin at 2..H."""
    sysm = LinearSystem([[1, 0], [0, 1]], [[b], [0]], [[0], [1]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    c = Fr(c) - Fr(margin)
    return Problem(sysm, (0, 0), {"u": Box(-u_hi, u_hi), "w": Box(-r, r)},
                   f"G[2,{H}](x - y <= {c} & y - x <= {c})", H, eps=eps)


def _zeros(K):
    return all(g == 0 for Kk in K for row in Kk for g in row)


@pytest.mark.parametrize("H, r, c", [(2, Fr(1, 2), Fr(3, 4)), (3, Fr(1, 2), Fr(3, 4)),
                                     (3, Fr(1), Fr(3, 2)), (6, Fr(1, 2), Fr(3, 4))])
def test_pursuit_is_reactive_and_verified(H, r, c):
    p = pursuit(H, r, c)
    res = solve_affine(p, timeout_s=60)
    assert res.verdict == "reactive", res.reason
    assert res.verified and res.reactive and not _zeros(res.K)
    assert verify_affine(p, res.v, res.K)
    assert res.oracle_calls <= res.oracle_call_bound
    # strictly causal shapes
    assert [len(row) for Kk in res.K for row in Kk] == [k for k in range(H)]
    # no open-loop plan exists (c < 2r): Z3's nested query agrees that reaction is needed
    assert nested_query(p, EPS, timeout_s=60) is True


def test_lipschitz_bound_in_theta_and_oracle_bound():
    H, r = 4, Fr(1, 2)
    res = solve_affine(pursuit(H, r, Fr(3, 4)))
    # rho = c - |x_k - y_k|, x_k = sum_{s<k} u_s: L_u = H; M = sum_{j < H-1} max|w_j| = (H-1) r
    assert res.lipschitz_u == H
    assert res.lipschitz_theta == H * (1 + (H - 1) * r)
    assert res.packing_number > 1 and res.oracle_call_bound > 3 * res.packing_number
    assert res.oracle_calls <= res.oracle_call_bound


def test_dominant_game_gives_zero_gains():
    p = pursuit(3, Fr(1, 2), 3)  # |y_k| <= 3/2 < 3: u = 0 wins open loop
    res = solve_affine(p)
    assert res.verdict == "dominant" and res.verified
    assert _zeros(res.K) and not res.reactive
    assert verify_affine(p, res.v, res.K)


@pytest.mark.parametrize("H", [2, 3])
def test_no_causal_strategy_gives_none_and_nested_agrees(H):
    # c < r: x_k is fixed before w_{k-1} moves y_k by up to r either way: no causal strategy
    p = pursuit(H, Fr(1, 2), Fr(2, 5))
    res = solve_affine(p)
    assert res.verdict == "none" and res.v is None and res.K is None
    assert res.oracle_calls <= res.oracle_call_bound
    assert nested_query(p, EPS) is False
    assert nested_query(p, 0) is False  # not even the Boolean game is won


def _grid_winner(p_tight: Problem, H: int, vs, ks) -> tuple | None:
    """A theta on the grid whose strategy wins the margin-tightened game (so its worst-case
    robustness in the original game is >= eps), found by brute force with the exact checker;
    u in U is pre-checked in Python (|v_k| + sum_j |K_kj| r <= 1)."""
    r = p_tight.bounds["w"].hi
    n_k = H * (H - 1) // 2
    for v in itertools.product(vs, repeat=H):
        for kflat in itertools.product(ks, repeat=n_k):
            K, pos = [], 0
            for k in range(H):
                K.append([list(kflat[pos:pos + k])])
                pos += k
            if any(abs(v[k]) + sum(abs(g) for g in K[k][0]) * r > 1 for k in range(H)):
                continue
            if verify_affine(p_tight, [[x] for x in v], K):
                return v, K
    return None


def test_eps_completeness_against_a_grid_and_the_nested_query():
    """On seeded random small games: whenever the brute-force grid finds an affine strategy
    of worst-case robustness >= eps, solve_affine must not say "none" (eps-completeness
    relative to the affine class), and the nested query with the eps-strengthened formula
    says yes; whatever solve_affine returns wins (nested query with eps = 0 says yes)."""
    rng = np.random.default_rng(11)
    seen = {"none": 0, "found": 0, "grid": 0}
    grid_v = [Fr(k, 4) for k in range(-4, 5)]
    grid_k = [Fr(k, 2) for k in range(-2, 3)]
    for _ in range(10):
        H = 2
        r = Fr(int(rng.integers(1, 5)), 4)
        c = r * Fr(int(rng.integers(3, 13)), 6)  # c in [r/2, 2r]
        b = [Fr(1), Fr(1, 2)][int(rng.integers(2))]
        p = pursuit(H, r, c, b=b)
        res = solve_affine(p, seed=int(rng.integers(100)))
        # the margin-tightened game: rho >= eps iff |x - y| <= c - eps
        win = _grid_winner(pursuit(H, r, c, b=b, margin=EPS), H, grid_v, grid_k)
        if win is not None:
            seen["grid"] += 1
            assert res.verdict != "none", (r, c, b, win)
            assert nested_query(p, EPS) is True
        if res.verdict == "none":
            seen["none"] += 1
        else:
            seen["found"] += 1
            assert res.verdict in ("dominant", "reactive") and res.verified
            assert nested_query(p, 0) is True
    assert seen["none"] and seen["found"] and seen["grid"], seen  # both outcomes exercised


def test_eps_completeness_h3_grid_on_gains():
    p = pursuit(3, Fr(1, 2), Fr(3, 4))
    win = _grid_winner(pursuit(3, Fr(1, 2), Fr(3, 4), margin=EPS), 3, [Fr(0)],
                       [Fr(0), Fr(1)])
    assert win is not None  # u_k = w_{k-1}
    assert solve_affine(p, seed=3).verdict == "reactive"


def test_verify_affine_rejects_tampered_strategies():
    p = pursuit(3, Fr(1, 2), Fr(3, 4))
    res = solve_affine(p)
    assert verify_affine(p, res.v, res.K)
    # a gain so large that u leaves U for some w (3 * |w_0| = 3/2 > 1)
    K = [list(map(list, Kk)) for Kk in res.K]
    K[1][0][0] = Fr(3)
    assert not verify_affine(p, res.v, K)
    # the same gain in a game whose formula always holds: only the input set rejects it
    free = p.replace(formula=parse("x <= 1000 | x >= -1000"))
    assert verify_affine(free, res.v, res.K)
    assert not verify_affine(free, res.v, K)
    # an offset that keeps u in U but loses the game: u_1 = w_0 + 1/2 in [0, 1]
    v = [list(row) for row in res.v]
    v[1][0] += Fr(1, 2)
    K1 = [list(map(list, Kk)) for Kk in res.K]
    K1[1][0][0] = Fr(1)
    assert not verify_affine(p, v, K1)


def test_verify_affine_exact_extremes_and_shapes():
    # u_1 = v + K w_0 with w_0 in [-1/2, 1/2], U = [-1, 1]: the extremes decide exactly
    p = pursuit(2, Fr(1, 2), 100)
    assert verify_affine(p, [[0], [Fr(1, 2)]], [[[]], [[Fr(1)]]])
    assert not verify_affine(p, [[0], [Fr(1, 2) + Fr(1, 10**9)]], [[[]], [[Fr(1)]]])
    from synth.errors import ShapeError
    with pytest.raises(ShapeError):
        verify_affine(p, [[0], [0]], [[[]], [[1, 2]]])  # u_1 cannot read w_1
    # a finite disturbance set: the checker enumerates it through Z3
    q = p.replace(bounds={"u": Choices([-1, 0, 1]), "w": Choices([-1, 1])})
    assert verify_affine(q, [[0], [0]], [[[]], [[1]]])
    assert verify_affine(q, [[0], [Fr(1, 2)]], [[[]], [[Fr(1, 2)]]])  # u_1 in {0, 1}
    assert not verify_affine(q, [[0], [Fr(1, 2)]], [[[]], [[Fr(1)]]])  # u_1 = 3/2 at w_0 = 1


def test_json_tree_format_and_policy():
    H = 3
    res = solve_affine(pursuit(H, Fr(1, 2), Fr(3, 4)))
    node, k = res.to_json()["tree"], 0
    while True:
        assert set(node) == {"u", "gain", "branches"}
        assert len(node["u"]) == 1 and len(node["gain"]) == 1 and len(node["gain"][0]) == k
        if k == H - 1:
            assert node["branches"] == []
            break
        (br,) = node["branches"]
        assert set(br) == {"lo", "hi", "child"} and br["lo"] == [-0.5] and br["hi"] == [0.5]
        node, k = br["child"], k + 1
    assert res.policy([]) == res.v[0]
    w0, w1 = Fr(1, 4), Fr(-1, 2)
    assert res.policy([[w0], [w1]]) == (res.v[2][0] + res.K[2][0][0] * w0
                                        + res.K[2][0][1] * w1,)
    assert res.policy([w0]) == res.policy([[w0]])
    with pytest.raises(InputError):
        res.policy([0, 0, 0])
    with pytest.raises(InputError):
        AffineStrategy(verdict="none", eps_exact=EPS, horizon=H, n_u=1, n_w=1).policy([])


def test_budget_gives_unknown():
    res = solve_affine(pursuit(4, Fr(1, 2), Fr(3, 4)), max_calls=1)
    assert res.verdict == "unknown" and res.v is None and res.oracle_calls == 1
    with pytest.raises(InputError):
        solve_affine(pursuit(2, Fr(1, 2), Fr(3, 4)), eps=0)


def test_margin_encoding_matches_at_least():
    """The candidate query's guards (synth.solvers.affine_guard: at_least's builder form,
    terms=CACHED) agree with at_least's default form and with the numeric robustness on
    random traces, on folded traces (numbers) and on symbolic ones (the trace of the shared
    unrolling)."""
    rng = np.random.default_rng(5)
    phi = parse("F[0,2](x >= 1) & G[0,2](x <= 3 | !(y >= 0)) & (x >= 0 U[1,2] y >= 1)")
    m = z3.Real("m")
    for _ in range(20):
        tr = {n: [Fr(int(rng.integers(-8, 9)), 4) for _ in range(5)] for n in ("x", "y")}
        rho = Fr(robustness(phi, {n: np.array([float(x) for x in v]) for n, v in tr.items()},
                            0))
        for c in (rho, rho + Fr(1, 8), rho - Fr(1, 8)):
            want = c <= rho
            s = z3.Solver()
            s.add(guard(phi, tr, m, {}), m == z3.RealVal(str(c)))
            assert (s.check() == z3.sat) == want
            assert z3.is_true(z3.simplify(guard(phi, tr, c, {}))) == want  # constant c
            assert z3.is_true(z3.simplify(at_least(phi, tr, c))) == want


def test_guard_on_the_shared_trace_matches_at_least():
    """The guard over the shared unrolling's symbolic trace (inputs Z3 variables, the
    affine builder's terms) is satisfiable with the inputs fixed exactly when
    synth.smt.at_least is, at margins on both sides of the true robustness."""
    sysm = LinearSystem([[1, 0], [0, 1]], [[1], [0]], [[0], [-1]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    phi = parse("G[1,3](x - y <= 1) & F[0,3](!(y >= 1) -> x >= -1/2)")
    rng = np.random.default_rng(3)
    for _ in range(10):
        us = [Fr(int(rng.integers(-4, 5)), 4) for _ in range(3)]
        ws = [[Fr(int(rng.integers(-4, 5)), 4)] for _ in range(3)]
        uv = [[z3.Real(f"gu{t}")] for t in range(3)]
        tr = symbolic_trace(sysm, (0, 0), uv, ws, numbers=True, terms=CACHED)
        exact = symbolic_trace(sysm, (0, 0), [[u] for u in us], ws, numbers=True)
        rho = Fr(robustness(phi, {n: np.array([float(x) for x in v])
                                  for n, v in exact.items()}, 0))
        fix = [x[0] == z3.RealVal(str(u)) for x, u in zip(uv, us, strict=True)]
        for c in (rho, rho + Fr(1, 8), rho - Fr(1, 8)):
            m = z3.Real("gm")
            s = z3.Solver()
            s.add(guard(phi, tr, m, {}), m == z3.RealVal(str(c)), *fix)
            t = z3.Solver()
            t.add(at_least(phi, tr, c), *fix)
            assert (s.check() == z3.sat) == (t.check() == z3.sat) == (c <= rho)


@pytest.mark.parametrize("candidate, batch", [("margin", 1), ("any", 2), ("probe", 3)])
def test_heuristics_keep_the_verdicts(candidate, batch):
    p = pursuit(4, Fr(1, 2), Fr(3, 4))
    res = solve_affine(p, candidate=candidate, batch=batch)
    assert res.verdict == "reactive" and res.verified and res.open_loop_excluded is True
    assert verify_affine(p, res.v, res.K)
    assert res.oracle_calls <= res.oracle_call_bound
    none = solve_affine(pursuit(3, Fr(1, 2), Fr(2, 5)), candidate=candidate, batch=batch)
    assert none.verdict == "none"


def test_finite_input_set_has_no_gains():
    # u in {-1, 0, 1}: the class is open loop for that input; the game is still won open loop
    sysm = LinearSystem([[1, 0], [0, 1]], [[1], [0]], [[0], [1]], states=["x", "y"],
                        inputs=["u"], disturbances=["w"])
    p = Problem(sysm, (0, 0), {"u": Choices([-1, 0, 1]), "w": Box(-Fr(1, 2), Fr(1, 2))},
                "G[1,3](y - x <= 2 & x - y <= 2) & F[1,3](x >= 1/2)", 3, eps=EPS)
    res = solve_affine(p)
    assert res.verdict == "dominant" and _zeros(res.K)
    assert all(u[0] in (-1, 0, 1) for u in res.v)
    assert verify_affine(p, res.v, res.K)


def test_lipschitz_theta_is_sound_on_samples():
    """|rho(theta, w) - rho(theta', w)| <= L_theta ||theta - theta'||_inf on random samples
    (w in W, theta anywhere: the bound does not need u in U)."""
    H, r = 4, Fr(3, 5)
    p = pursuit(H, r, Fr(1))
    res = solve_affine(p)
    L = float(res.lipschitz_theta)
    rng = np.random.default_rng(2)
    n_k = H * (H - 1) // 2

    def u_of(theta, w):
        v, k = theta[:H], theta[H:]
        out, pos = [], 0
        for t in range(H):
            out.append(v[t] + sum(k[pos + j] * w[j] for j in range(t)))
            pos += t
        return np.array(out).reshape(H, 1)

    worst = 0.0
    for _ in range(300):
        w = rng.choice([-1.0, 1.0], size=H) * float(r) * rng.uniform(0.5, 1, size=H)
        th = rng.uniform(-1, 1, size=H + n_k)
        d = rng.uniform(-1, 1, size=H + n_k) * 10.0 ** rng.integers(-3, 0)
        lhs = abs(p.rho(u_of(th, w), w.reshape(H, 1)) - p.rho(u_of(th + d, w), w.reshape(H, 1)))
        ratio = lhs / (np.max(np.abs(d)) * L)
        assert ratio <= 1 + 1e-9
        worst = max(worst, ratio)
    assert worst > 0.3  # the samples come close to the bound (it is not vacuous)


def test_json_bound_and_no_disturbance_policy():
    assert json_bound(10) == 10 and json_bound(10**20) == 1e20
    assert json_bound(10**400) == "1e+400"
    sysm = LinearSystem([[1]], [[1]], states=["x"], inputs=["u"])
    p = Problem(sysm, (0,), {"u": Box(-1, 1)}, "F[1,2](x >= 1)", 2, eps=EPS)
    res = solve_affine(p)
    assert res.verdict == "dominant" and res.K == (((),), ((),))  # one empty row per step
    assert res.policy([], step=1) == res.v[1]


def test_step_bounds_fix_the_past():
    """A receding-horizon window: u_0 and w_0 executed (point sets). Gains on the fixed w_0
    are 0 by normalization; the nested query and the exact check agree."""
    p = pursuit(4, Fr(1, 2), Fr(3, 4)).replace(
        step_bounds={("u", 0): Box(0, 0), ("w", 0): Box(Fr(1, 2), Fr(1, 2))})
    res = solve_affine(p)
    assert res.verdict == "reactive" and res.verified
    assert res.v[0] == (0,) and all(Kk[0][0] == 0 for Kk in res.K[1:])  # no gain on w_0
    assert verify_affine(p, res.v, res.K)
    assert nested_query(p, EPS) is True
    # a past that loses: u_0 = u_1 = -1 gives x_2 = -2 while y_2 >= -1: |x_2 - y_2| >= 1
    lost = pursuit(3, Fr(1, 2), Fr(3, 4)).replace(
        step_bounds={("u", 0): Box(-1, -1), ("u", 1): Box(-1, -1)})
    assert solve_affine(lost).verdict == "none"
    assert nested_query(lost, 0) is False


def test_time_budget_gives_unknown():
    res = solve_affine(pursuit(6, Fr(1, 2), Fr(3, 4)), timeout_s=1e-6)
    assert res.verdict == "unknown" and res.v is None and "budget" in res.reason


def test_none_is_relative_to_the_affine_class():
    """The paper's continuous RPS with dynamics is won with margin only by a step law (u_1 =
    0 for small w_0, 1 for large): Z3's nested query finds a causal strategy of robustness
    >= eps, the affine class has none -- "none" is eps-complete for affine strategies, not for
    all causal ones. An affine law does win with margin 0 (u_0 = 1, u_1 = w_0), which the
    search may meet first (which one depends on Z3's search path): then it must be verified
    and its margin below eps, shown by a concrete disturbance."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "scenarios/games/rps_continuous_dynamics.toml"
    p = Problem.from_toml(path)
    res = solve_affine(p)
    assert res.verdict in ("none", "reactive")
    if res.verdict == "reactive":
        assert verify_affine(p, res.v, res.K)
        grid = np.linspace(0, 1, 21)
        margin = min(p.rho(np.array([[float(res.policy([], 0)[0])],
                                     [float(res.policy([w0], 1)[0])]]),
                           np.array([[w0], [w1]])) for w0 in grid for w1 in grid)
        assert margin < float(res.eps)
    assert nested_query(p) is True


def test_the_open_loop_stage_can_be_skipped():
    # the same winner, "reactive" without asking whether a plan exists; with the stage the
    # pursuit game's open loop is excluded (no plan: c < 2r)
    p = pursuit(3, Fr(1, 2), Fr(3, 4))
    full = solve_affine(p)
    quick = solve_affine(p, open_loop_stage=False)
    assert full.verdict == quick.verdict == "reactive"
    assert full.open_loop_excluded is True and quick.open_loop_excluded is None
    assert "not asked" in quick.reason
    assert verify_affine(p, quick.v, quick.K)
    assert quick.oracle_calls < full.oracle_calls
