"""Tests of synth.systems: signal sets, LinearSystem validation, numeric, affine and symbolic
unrolling."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
import z3
from hypothesis import given, settings
from hypothesis import strategies as st

from synth.errors import BoundsError, ProblemError, ShapeError
from synth.smt import symbolic_trace
from synth.stl import G, var
from synth.systems import Box, Choices, LinearSystem, check_formula, make_set

CAR_A = [[1, -0.2, 0.2], [0, 1, 0], [0, 0, 1]]
CAR_B = [[-0.0133], [0.2], [0]]
CAR_C = [[0.0133], [0], [0.2]]


def car() -> LinearSystem:
    return LinearSystem(CAR_A, CAR_B, CAR_C, states=("gap", "v", "vl"), inputs=("a",),
                        disturbances=("al",))


def hand_loop(A, B, C, c, x0, U, W):
    xs = [np.asarray(x0, float)]
    for t in range(len(U)):
        xs.append(A @ xs[-1] + B @ U[t] + C @ W[t] + c)
    return np.array(xs)


def exact_sim(sysm: LinearSystem, x0, U, W):
    """x_{t+1} = A x_t + B u_t + C w_t + c in Fractions."""
    A, B, C, c = sysm.A_exact, sysm.B_exact, sysm.C_exact, sysm.c_exact
    xs = [list(map(Fraction, x0))]
    for u, w in zip(U, W, strict=True):
        x = xs[-1]
        xs.append([sum((A[i][j] * x[j] for j in range(sysm.n_x)), Fraction(0))
                   + sum((B[i][j] * u[j] for j in range(sysm.n_u)), Fraction(0))
                   + sum((C[i][j] * w[j] for j in range(sysm.n_w)), Fraction(0))
                   + c[i] for i in range(sysm.n_x)])
    return xs


# --------------------------------------------------------------------------- sets


def test_box_basics():
    b = Box(0, "1/3")
    assert b.lo == 0 and b.hi == Fraction(1, 3) and b.width == Fraction(1, 3)
    assert b.contains(Fraction(1, 3)) and b.contains(0) and not b.contains(0.34)
    s = b.sample(np.random.default_rng(0), (100,))
    assert s.shape == (100,) and np.all((s >= 0) & (s <= 1 / 3))
    assert Box(0.1, 0.2).lo == Fraction(1, 10)  # floats via their repr
    assert Box(2, 2).width == 0
    assert make_set([0, 1]) == Box(0, 1) == make_set((0, 1))


def test_choices_basics():
    ch = make_set({"choices": [2, 0, 1, 1]})
    assert isinstance(ch, Choices) and ch.values == (0, 1, 2)
    assert (ch.lo, ch.hi, ch.width) == (0, 2, 2)
    assert ch.contains(1) and not ch.contains(0.5)
    s = ch.sample(np.random.default_rng(1), 50)
    assert set(s.tolist()) <= {0.0, 1.0, 2.0}
    assert make_set(ch) is ch


@pytest.mark.parametrize("spec, fragment", [
    ([3, 1], "3"),
    ([0, math.inf], "finite"),
    ([math.nan, 1], "finite"),
    ({"choices": []}, "empty"),
    ({"choices": [0, math.inf]}, "finite"),
    ({"values": [1]}, "choices"),
    ([1, 2, 3], "two numbers"),
    (5, "expected"),
    (None, "expected"),
    (["a", 1], "finite"),
])
def test_bad_sets(spec, fragment):
    with pytest.raises(BoundsError, match=fragment):
        make_set(spec)


def test_box_lo_gt_hi_message_has_numbers():
    with pytest.raises(BoundsError, match=r"\[3, 1\]"):
        Box(3, 1)


def test_sample_needs_an_rng():
    with pytest.raises(BoundsError, match="Generator"):
        Box(0, 1).sample(None, 3)


# --------------------------------------------------------------------------- construction


def test_car_exact_and_float():
    s = car()
    assert (s.n_x, s.n_u, s.n_w) == (3, 1, 1)
    assert s.B_exact[0][0] == Fraction(-133, 10000)
    assert s.A_exact[0][1] == Fraction(-1, 5)
    assert s.B.dtype == float and s.B[0, 0] == -0.0133
    assert s.names == ("gap", "v", "vl", "a", "al")
    assert s == car() and hash(s) == hash(car())
    with pytest.raises(AttributeError):
        s.A = np.eye(3)
    with pytest.raises(ValueError):
        s.A[0, 0] = 2.0  # read-only arrays


def test_accepts_numpy_strings_and_empty():
    s = LinearSystem(np.eye(2), np.array([[1.0], [0.5]]), None, c=["1/3", 0])
    assert s.n_w == 0 and s.C.shape == (2, 0) and s.c_exact[0] == Fraction(1, 3)
    assert s.states == ("x0", "x1") and s.inputs == ("u0",)
    s2 = LinearSystem([[1, 0], [0, 1]], [[], []], [[1], [2]], inputs=(), disturbances="w")
    assert s2.n_u == 0 and s2.B.shape == (2, 0)
    s3 = LinearSystem([[1]], [1], [], states="x", inputs="u")  # 1-D B is a column
    assert s3.B_exact == ((Fraction(1),),) and s3.n_w == 0


@pytest.mark.parametrize("kwargs, fragment", [
    (dict(B=[[1, 2], [3, 4], [5, 6]]),
     r"B has shape \(3, 2\) but expected \(3, 1\): 3 states x 1 input"),
    (dict(C=[[1], [2]]), r"C has shape \(2, 1\) but expected \(3, 1\)"),
    (dict(A=[[1, 0], [0, 1]]), r"A has shape \(2, 2\) but expected \(3, 3\): 3 states"),
    (dict(A=[[1, 0, 0], [0, 1]]), "ragged"),
    (dict(states=("gap", "v")), r"expected \(2, 2\): 2 states \(gap, v\)"),
    (dict(inputs=("a", "b")), r"B has shape \(3, 1\) but expected \(3, 2\)"),
    (dict(inputs=("gap",)), "duplicate name 'gap'"),
    (dict(disturbances=("a",)), "duplicate name 'a'"),
    (dict(states=("gap", "v", "v")), "duplicate name 'v'"),
    (dict(states=("gap", "v", "2x")), "bad state name"),
    (dict(A=[[1, 0, "x"], [0, 1, 0], [0, 0, 1]]), r"A\[0, 2\]"),
    (dict(A=[[1, 0, math.nan], [0, 1, 0], [0, 0, 1]]), "finite"),
    (dict(c=[1, 2]), "c has length 2 but expected 3"),
])
def test_shape_and_name_errors(kwargs, fragment):
    args = dict(A=CAR_A, B=CAR_B, C=CAR_C, states=("gap", "v", "vl"), inputs=("a",),
                disturbances=("al",))
    args.update(kwargs)
    with pytest.raises(ShapeError, match=fragment):
        LinearSystem(**args)


# --------------------------------------------------------------------------- simulation


def test_simulate_matches_hand_loop():
    s = car()
    rng = np.random.default_rng(3)
    U, W = rng.uniform(-3, 3, (7, 1)), rng.uniform(-3, 3, (7, 1))
    X = s.simulate([30, 20, 22], U, W)
    assert X.shape == (8, 3)
    np.testing.assert_allclose(X, hand_loop(s.A, s.B, s.C, s.c, [30, 20, 22], U, W), rtol=0,
                               atol=1e-12)


def test_simulate_drift_and_no_inputs():
    s = LinearSystem([[0.5]], None, [[1]], c=[2], states="x", disturbances="w")
    X = s.simulate([0], None, [[0], [0], [0]])
    np.testing.assert_allclose(X[:, 0], [0, 2, 3, 3.5])


def test_simulate_shape_errors():
    s = car()
    with pytest.raises(ShapeError, match=r"U has shape \(4, 2\) but expected \(H, 1\)"):
        s.simulate([0, 0, 0], np.zeros((4, 2)), np.zeros((4, 1)))
    with pytest.raises(ShapeError, match=r"W has shape \(3, 1\) but expected \(4, 1\)"):
        s.simulate([0, 0, 0], np.zeros((4, 1)), np.zeros((3, 1)))
    with pytest.raises(ShapeError, match="x0"):
        s.simulate([0, 0], np.zeros((4, 1)), np.zeros((4, 1)))
    with pytest.raises(ShapeError, match="W is missing"):
        s.simulate([0, 0, 0], np.zeros((4, 1)))


@settings(max_examples=25, deadline=None)
@given(N=st.integers(1, 5), H=st.integers(0, 6), seed=st.integers(0, 2**32 - 1))
def test_batch_equals_per_sequence(N, H, seed):
    s = car()
    rng = np.random.default_rng(seed)
    U, W = rng.uniform(-3, 3, (N, H, 1)), rng.uniform(-3, 3, (N, H, 1))
    x0 = [30.0, 20.0, 22.0]
    Xb = s.simulate(x0, U, W)
    assert Xb.shape == (N, H + 1, 3)
    for n in range(N):
        # equal up to float rounding (BLAS may sum a batch in another order)
        np.testing.assert_allclose(Xb[n], s.simulate(x0, U[n], W[n]), rtol=1e-14, atol=1e-12)
    trb = s.trace(x0, U, W)
    assert trb["a"].shape == (N, H + 1)


def test_trace_pads_inputs():
    s = car()
    U = np.array([[1.0], [2.0], [3.0]])
    W = np.array([[-1.0], [0.0], [0.5]])
    tr = s.trace([30, 20, 22], U, W)
    assert set(tr) == {"gap", "v", "vl", "a", "al"}
    assert all(len(v) == 4 for v in tr.values())
    np.testing.assert_array_equal(tr["a"], [1, 2, 3, 3])
    np.testing.assert_array_equal(tr["al"], [-1, 0, 0.5, 0.5])
    np.testing.assert_array_equal(tr["v"], s.simulate([30, 20, 22], U, W)[:, 1])


# --------------------------------------------------------------------------- affine form


def test_affine_matches_simulate_float():
    s = car()
    H = 6
    aff = s.affine(H)
    assert aff.Phi.shape == (H + 1, 3, 3) and aff.Gu.shape == (H + 1, 3, H)
    assert aff.Gw.shape == (H + 1, 3, H) and aff.d.shape == (H + 1, 3)
    rng = np.random.default_rng(5)
    x0 = rng.uniform(-5, 5, 3)
    U, W = rng.uniform(-3, 3, (H, 1)), rng.uniform(-3, 3, (H, 1))
    X = s.simulate(x0, U, W)
    for t in range(H + 1):
        xt = aff.Phi[t] @ x0 + aff.Gu[t] @ U.ravel() + aff.Gw[t] @ W.ravel() + aff.d[t]
        np.testing.assert_allclose(xt, X[t], atol=1e-10)
    assert s.affine(H) is aff  # cached
    # Gu_t has blocks A^(t-1-i) B for i < t, zero after
    np.testing.assert_allclose(aff.Gu[4][:, 1], np.linalg.matrix_power(s.A, 2) @ s.B[:, 0])
    assert np.all(aff.Gu[4][:, 4:] == 0)


def test_affine_exact_on_rational_system():
    s = LinearSystem([["1/2", 1], [0, "2/3"]], [[1, 0], ["1/7", 1]], [["1/3"], [0]],
                     c=["1/11", 0], states=("p", "q"), inputs=("u", "v"), disturbances="w")
    H = 5
    aff = s.affine(H, exact=True)
    assert aff.exact and s.affine(H, exact=True) is aff
    rng = np.random.default_rng(7)
    x0 = [Fraction(int(k), 5) for k in rng.integers(-10, 10, 2)]
    U = [[Fraction(int(k), 3) for k in rng.integers(-9, 9, 2)] for _ in range(H)]
    W = [[Fraction(int(k), 4) for k in rng.integers(-9, 9, 1)] for _ in range(H)]
    u_flat = [v for row in U for v in row]
    w_flat = [v for row in W for v in row]
    X = exact_sim(s, x0, U, W)
    for t in range(H + 1):
        for r in range(2):
            xt = (sum(aff.Phi[t, r, j] * x0[j] for j in range(2))
                  + sum(aff.Gu[t, r, k] * u_flat[k] for k in range(H * 2))
                  + sum(aff.Gw[t, r, k] * w_flat[k] for k in range(H))
                  + aff.d[t, r])
            assert isinstance(xt, Fraction) and xt == X[t][r]


def test_affine_bad_horizon():
    with pytest.raises(ShapeError):
        car().affine(-1)


# --------------------------------------------------------------------------- symbolic


def test_symbolic_trace_equals_exact_simulation():
    s = car()
    H = 5
    u = [[z3.Real(f"a_{t}")] for t in range(H)]
    w = [[z3.Real(f"al_{t}")] for t in range(H)]
    g0 = z3.Real("gap0")
    sym = symbolic_trace(s, [g0, 20, "22.5"], u, w)
    assert len(sym["gap"]) == H + 1 and len(sym["a"]) == H and len(sym["al"]) == H
    rng = np.random.default_rng(11)
    vals_u = [Fraction(int(k), 7) for k in rng.integers(-20, 20, H)]
    vals_w = [Fraction(int(k), 9) for k in rng.integers(-20, 20, H)]
    gap0 = Fraction(301, 10)
    X = exact_sim(s, [gap0, 20, Fraction(45, 2)], [[v] for v in vals_u], [[v] for v in vals_w])
    subs = [(g0, z3.RealVal(str(gap0)))]
    subs += [(u[t][0], z3.RealVal(str(vals_u[t]))) for t in range(H)]
    subs += [(w[t][0], z3.RealVal(str(vals_w[t]))) for t in range(H)]
    for r, nm in enumerate(s.states):
        for t in range(H + 1):
            val = z3.simplify(z3.substitute(sym[nm][t], *subs))
            assert val.as_fraction() == X[t][r], (nm, t)
    assert z3.eq(sym["a"][2], u[2][0])


def test_symbolic_trace_no_float_coefficients_and_fixed_values():
    s = car()
    sym = symbolic_trace(s, [10, 20, 20], [[1], [Fraction(1, 3)]], [[0], [0]])
    # all numbers folded: a constant, exactly the exact simulation
    X = exact_sim(s, [10, 20, 20], [[1], [Fraction(1, 3)]], [[0], [0]])
    assert z3.simplify(sym["gap"][2]).as_fraction() == X[2][0]
    u = [[z3.Real("u0")], [z3.Real("u1")]]
    text = str(symbolic_trace(s, [10, 20, 20], u, [[0], [0]])["gap"][2])
    assert "133/10000" in text and "e-" not in text and "0.0133" not in text
    # zero coefficients skipped: vl never depends on u
    assert z3.is_rational_value(symbolic_trace(s, [10, 20, 20], u, [[0], [0]])["vl"][2])


def test_symbolic_trace_errors():
    s = car()
    with pytest.raises(ShapeError, match="x0"):
        symbolic_trace(s, [1, 2], [[0]], [[0]])
    with pytest.raises(ShapeError, match="u_vars"):
        symbolic_trace(s, [1, 2, 3], [[0, 1]], [[0]])
    with pytest.raises(ShapeError, match="w_vars has 2 steps"):
        symbolic_trace(s, [1, 2, 3], [[0]], [[0], [1]])


# --------------------------------------------------------------------------- check_formula


def test_check_formula():
    s = car()
    check_formula(G(0, 3, var("gap") >= 2) & G(0, 2, var("a") <= 1), s, 3)
    with pytest.raises(ProblemError, match="unknown signal.*zz.*states \\(gap, v, vl\\)"):
        check_formula(var("zz") >= 0, s, 3)
    with pytest.raises(ProblemError, match="input 'a' at step 3"):
        check_formula(G(0, 3, var("a") <= 1), s, 3)
    with pytest.raises(ProblemError, match="state 'gap' at step 4"):
        check_formula(G(0, 4, var("gap") >= 0), s, 3)
