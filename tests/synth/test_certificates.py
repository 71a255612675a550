"""Certificates that mean what they say: the oracle-call bound bounds the calls made (hints
included), every removed box is sound when computed exactly (Lemma 2, at any scale), and the
numbers returned are the numbers verified (``controls_exact``, ``float_certified``, JSON)."""

from __future__ import annotations

import json
import math
from fractions import Fraction

import numpy as np
import pytest
import z3

from scripts.cli import main
from synth import EpsCegisOptions, solve
from synth.arena import Arena
from synth.oracles import verify_dominant
from synth.problem import Problem
from synth.smt import at_least, in_set, q
from synth.stl import Always, And, Eventually, Pred
from synth.systems import LinearSystem

CANDIDATES = ("latest", "all", "none")


def _pred(name: str, op: str, k: Fraction) -> Pred:
    return Pred(((name, Fraction(1)),), op, Fraction(k))


def _rat(rng, lo, hi, den=8) -> Fraction:
    return Fraction(int(rng.integers(lo * den, hi * den + 1)), den)


def small_game(seed: int) -> Problem:
    """1 state, 1-2 inputs, one disturbance, H in 2..4, box sets, x reaching a band."""
    rng = np.random.default_rng(seed)
    n_u, H = int(rng.integers(1, 3)), int(rng.integers(2, 5))
    inputs = ["u", "v"][:n_u]
    a = (Fraction(1), Fraction(1, 2), Fraction(-1, 2))[int(rng.integers(3))]
    B = [[Fraction(1), Fraction(-1, 2)][:n_u]]
    sysm = LinearSystem([[a]], B, [[1]], states=["x"], inputs=inputs, disturbances=["w"])
    lo = _rat(rng, -1, 1)
    phi = And((Always(1, H, _pred("x", ">=", lo)),
               Eventually(1, H, _pred("x", "<=", lo + _rat(rng, 1, 3)))))
    bounds = {n: [-1, 1] for n in inputs}
    wlo = _rat(rng, -1, 0)
    bounds["w"] = [wlo, wlo + _rat(rng, 0, 1)]
    P = Problem(system=sysm, x0=[_rat(rng, -1, 1)], bounds=bounds, formula=phi, horizon=H)
    # eps = L_u * R_min with R_min a quarter to a half of the input range (few packing points:
    # the exhaustive variants stay fast)
    r_min = (Fraction(1, 2), Fraction(1, 3), Fraction(1, 4))[int(rng.integers(3))]
    return P.replace(eps=P.lipschitz.L_u_exact * r_min)


def random_hints(P: Problem, seed: int) -> list:
    """Losing, winning (when z3-direct finds one) and repeated hints -- a repeated hint lies
    inside the box its first copy got."""
    rng = np.random.default_rng(500 + seed)
    shape = (P.horizon, P.n_u)
    hints = [np.array([[_rat(rng, -1, 1) for _ in range(P.n_u)] for _ in range(P.horizon)],
                      dtype=object) for _ in range(int(rng.integers(1, 6)))]
    hints += [hints[0]] * int(rng.integers(0, 3))
    win = solve(P, method="z3-direct", timeout_s=5)
    if win.verdict == "dominant" and rng.random() < 0.5:
        hints.insert(int(rng.integers(len(hints) + 1)),
                     np.array(win.controls_exact, dtype=object).reshape(shape))
    return hints


@pytest.mark.parametrize("candidate", CANDIDATES)
def test_calls_within_the_bound_with_hints(candidate):
    verdicts: dict[str, int] = {}
    for seed in (0, 1, 2, 3, 4, 6):
        P = small_game(seed)
        hints = random_hints(P, seed)
        res = solve(P, timeout_s=10,
                    options=EpsCegisOptions(hints=hints, candidate=candidate))
        verdicts[res.verdict] = verdicts.get(res.verdict, 0) + 1
        assert res.oracle_calls <= res.oracle_call_bound, (seed, candidate, res.oracle_calls,
                                                           res.oracle_call_bound)
        assert_boxes_sound(P, res)
    assert verdicts.get("unknown", 0) <= 1, verdicts  # (the bound holds for those too)


def _coarse_game() -> Problem:
    """u in [0, 2], eps = 1, L_u = 1: three packing points, so a bound that ignores the
    hints (the old ``per_candidate * N_U + 1`` = 25 with grow) is soon exceeded."""
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    return Problem(system=sysm, x0=[0], bounds={"u": [0, 2], "w": [0, 1]},
                   formula="G[1,1](x >= 1)", horizon=1, eps=1)


def test_many_losing_hints_regression():
    # before the fix: the bound ignored the hints and was exceeded
    P = _coarse_game()
    hints = [[Fraction(k, 20)] for k in range(1, 11)]  # all lose against w = 0
    res = solve(P, options=EpsCegisOptions(hints=hints, warm=[[0]]))
    assert res.verdict == "dominant"
    assert res.oracle_calls <= res.oracle_call_bound, (res.oracle_calls, res.oracle_call_bound)
    assert_boxes_sound(P, res)


# =========================================================================== exact radii


def assert_boxes_sound(P: Problem, res, controller: str = "u") -> None:
    """Lemma 2, checked exactly: no input of the open box (within U) reaches robustness
    ``>= eps`` against the box's counterexample."""
    arena = Arena(P, controller)
    eps = P.eps  # these tests solve with the problem's own eps
    assert float(eps) == res.eps
    assert len(res.boxes_exact) == len(res.boxes)
    for center, radius, w in res.boxes_exact:
        s = z3.Solver()
        s.add(*in_set(arena.ctrl_flat, arena.ctrl_sets))
        for v, c in zip(arena.ctrl_flat, center, strict=True):
            s.add(v > q(c - radius), v < q(c + radius))
        s.add(at_least(arena.phi, arena.sym_trace(arena.ctrl_flat, list(w)), eps))
        assert s.check() == z3.unsat, (center, radius, w)


X0 = Fraction(10**8) + Fraction(1, 3)


def _big_game() -> Problem:
    """x' = x + u + w from x0 ~ 1e8, phi = G[1,1](x >= x0 + 1/2): float robustness is off by
    ~1e-8, far above the old relative margin 1e-9 (1 + |rho| + eps)."""
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    return Problem(system=sysm, x0=[X0], bounds={"u": [0, 1], "w": [Fraction(-1, 10), 0]},
                   formula=Always(1, 1, _pred("x", ">=", X0 + Fraction(1, 2))), horizon=1,
                   eps=Fraction(1, 10))


def test_float_radius_would_cover_a_robust_input_at_1e8():
    P = _big_game()
    arena = Arena(P)
    u, w = [Fraction(328, 797)], [Fraction(-1, 10)]
    rho_f, rho_x = arena.rho(u, w), arena.rho_exact(u, w)
    assert rho_x == u[0] + w[0] - Fraction(1, 2)
    e = float(P.eps)
    old = (e - rho_f - 1e-9 * (1 + abs(rho_f) + e)) / arena.L  # the old float radius
    assert Fraction(old) > (P.eps - rho_x) / arena.L_exact  # it covered u' with rho >= eps
    assert arena.radius(rho_x, P.eps) <= (P.eps - rho_x) / arena.L_exact


@pytest.mark.parametrize("candidate", CANDIDATES)
def test_boxes_sound_at_1e8(candidate):
    P = _big_game()
    hints = [[Fraction(k, 797)] for k in (279, 328, 371, 100, 5)]
    res = solve(P, options=EpsCegisOptions(hints=hints, warm=[[Fraction(-1, 10)]],
                                           candidate=candidate))
    assert res.boxes_exact
    assert_boxes_sound(P, res)
    assert res.oracle_calls <= res.oracle_call_bound


def test_whole_set_radius_when_L_is_zero():
    # u does not move x: L_u = 0, so one refutation refutes every input (the box is the set)
    sysm = LinearSystem([[1]], [[0]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    P = Problem(system=sysm, x0=["1/2"], bounds={"u": [0, 3], "w": [-1, 1]},
                formula="G[1,1](x >= 1/2)", horizon=1, eps=Fraction(1, 10))
    arena = Arena(P)
    assert arena.L_exact == 0 and arena.radius(Fraction(-1), P.eps) > 3
    res = solve(P, options=EpsCegisOptions(candidate="none", warm=[[1]]))
    assert res.verdict == "none" and len(res.boxes) == 1
    assert_boxes_sound(P, res)
    assert res.oracle_calls <= res.oracle_call_bound


# =========================================================================== numbers returned


def tight_game() -> Problem:
    """x' = x + u + w, w in [0, 1/10]: G[1,1](x >= 5/6 & x <= 14/15) needs u >= 5/6 (w = 0)
    and u <= 5/6 (w = 1/10), so u = 5/6 is the only winner, worst-case robustness 0; its
    float 0.8333333333333334 is above 5/6 and loses at w = 1/10."""
    sysm = LinearSystem([[1]], [[1]], [[1]], states=["x"], inputs=["u"], disturbances=["w"])
    phi = Always(1, 1, And((_pred("x", ">=", Fraction(5, 6)),
                            _pred("x", "<=", Fraction(14, 15)))))
    return Problem(system=sysm, x0=[0], bounds={"u": [0, 1], "w": [0, Fraction(1, 10)]},
                   formula=phi, horizon=1, eps=Fraction(1, 10))


@pytest.mark.parametrize("kw", [dict(method="z3-direct"),
                                dict(method="eps-cegis",
                                     options=EpsCegisOptions(hints=[[Fraction(5, 6)]]))])
def test_tight_game_floats_not_certified(kw):
    P = tight_game()
    res = solve(P, **kw)
    assert res.verdict == "dominant"
    assert res.controls_exact == ((Fraction(5, 6),),)
    assert res.float_certified is False
    assert not verify_dominant(P, [[Fraction(float(res.controls[0, 0]))]])
    out = res.to_json()
    assert out["controls_exact"] == [["5/6"]] and out["float_certified"] is False
    assert out["robustness"] == 0.0 and out["robustness_unbounded"] is None


def test_normal_game_floats_certified():
    P = _coarse_game()
    res = solve(P)
    assert res.verdict == "dominant" and res.float_certified is True
    # a verified value that is not a binary float but whose float still wins
    res = solve(P, options=EpsCegisOptions(hints=[[Fraction(5, 3)]]))
    assert res.controls_exact == ((Fraction(5, 3),),) and res.float_certified is True


def _strict_loads(text: str):
    def bad(c):
        raise ValueError(f"not JSON: {c}")
    return json.loads(text, parse_constant=bad)


def _scalar_game(path, w_hi: str, formula: str):
    """A problem file: x' = x + u + w from 0, u in [0, 1], w in [0, w_hi], one step."""
    path.write_text(f"""
[system]
states = ["x"]
inputs = ["u"]
disturbances = ["w"]
A = [[1]]
B = [[1]]
C = [[1]]
x0 = [0]

[bounds]
u = [0, 1]
w = [0, {w_hi}]

[spec]
horizon = 1
formula = "{formula}"
""")
    return path


def test_cli_json_round_trip(tmp_path, capsys):
    path = _scalar_game(tmp_path / "tight.toml", "0.1", "G[1,1](x >= 5/6 & x <= 14/15)")
    assert main(["solve", str(path), "--method", "z3-direct", "--json"]) == 0
    obj = _strict_loads(capsys.readouterr().out)
    assert obj["verdict"] == "dominant" and obj["float_certified"] is False
    exact = [[Fraction(s) for s in row] for row in obj["controls_exact"]]
    assert exact == [[Fraction(5, 6)]]
    P = Problem.from_toml(path)
    assert verify_dominant(P, exact)
    assert obj["controls"] == [[float(Fraction(5, 6))]]
    assert main(["solve", str(path), "--method", "z3-direct"]) == 0
    out = capsys.readouterr().out
    assert "u=5/6" in out and "NOT certified" in out


def test_cli_json_infinite_robustness_is_valid(tmp_path, capsys):
    path = _scalar_game(tmp_path / "true.toml", "1", "G[1,1](x >= -10) | true")
    assert main(["solve", str(path), "--json"]) == 0
    obj = _strict_loads(capsys.readouterr().out)
    assert obj["verdict"] == "dominant"
    assert obj["robustness"] is None and obj["robustness_unbounded"] == "inf"
    assert math.isinf(float(obj["robustness_unbounded"]))
