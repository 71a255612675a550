"""Tests of synth.lipschitz: soundness by sampling, exactness and tightness on hand cases."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from synth.errors import ProblemError
from synth.lipschitz import ceil_float, lipschitz_bounds, predicate_gradient
from synth.robustness import robustness
from synth.stl import TRUE, Eventually, F, G, U, horizon, neg, pred, var
from synth.systems import LinearSystem


def car() -> LinearSystem:
    return LinearSystem([[1, -0.2, 0.2], [0, 1, 0], [0, 0, 1]], [[-0.0133], [0.2], [0]],
                        [[0.0133], [0], [0.2]], states=("gap", "v", "vl"), inputs=("a",),
                        disturbances=("al",))


def integrator() -> LinearSystem:
    return LinearSystem([[1]], [[1]], None, states="x", inputs="u")


def rho(phi, sysm, x0, U, W, t=0):
    return robustness(phi, sysm.trace(x0, U, W), t)


# --------------------------------------------------------------------------- random systems


@st.composite
def systems(draw):
    n_x = draw(st.integers(1, 3))
    n_u = draw(st.integers(1, 2))
    n_w = draw(st.integers(0, 2))
    num = st.integers(-12, 12).map(lambda k: k / 10)  # one decimal: exact == float repr
    A = [[draw(num) for _ in range(n_x)] for _ in range(n_x)]
    B = [[draw(num) for _ in range(n_u)] for _ in range(n_x)]
    C = [[draw(num) for _ in range(n_w)] for _ in range(n_x)]
    return LinearSystem(A, B, C, states=[f"x{i}" for i in range(n_x)],
                        inputs=[f"u{i}" for i in range(n_u)],
                        disturbances=[f"w{i}" for i in range(n_w)])


def formulas(sysm: LinearSystem):
    names = sysm.names
    coef = st.integers(-3, 3).filter(bool)
    preds = st.builds(
        lambda terms, op, k: pred(terms, op, k),
        st.lists(st.tuples(st.sampled_from(names), coef), min_size=1, max_size=3),
        st.sampled_from([">=", ">", "<=", "<"]),
        st.integers(-3, 3),
    ).filter(lambda p: p.terms)
    ab = st.tuples(st.integers(0, 2), st.integers(0, 2)).map(sorted)

    def extend(inner):
        return st.one_of(
            st.builds(lambda f, iv: G(iv[0], iv[1], f), inner, ab),
            st.builds(lambda f, iv: F(iv[0], iv[1], f), inner, ab),
            st.builds(lambda f, g, iv: U(iv[0], iv[1], f, g), inner, inner, ab),
            st.builds(lambda f, g: f & g, inner, inner),
            st.builds(lambda f, g: f | g, inner, inner),
            st.builds(neg, inner),
        )

    return st.recursive(preds, extend, max_leaves=5)


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_bound_is_sound_by_sampling(data):
    sysm = data.draw(systems())
    phi = data.draw(formulas(sysm))
    H = horizon(phi) + 1 + data.draw(st.integers(0, 1))
    seed = data.draw(st.integers(0, 2**32 - 1))
    b = lipschitz_bounds(phi, sysm, H)
    assert b.L_u >= 0 and b.L_w >= 0
    assert Fraction(b.L_u) >= b.L_u_exact and Fraction(b.L_w) >= b.L_w_exact
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-2, 2, sysm.n_x)
    for _ in range(8):
        u, w = rng.uniform(-2, 2, (H, sysm.n_u)), rng.uniform(-2, 2, (H, sysm.n_w))
        scale = rng.choice([1.0, 1e-2])  # far and near pairs
        u2 = u + scale * rng.uniform(-1, 1, u.shape)
        w2 = w + scale * rng.uniform(-1, 1, w.shape)
        r = rho(phi, sysm, x0, u, w)
        du = abs(rho(phi, sysm, x0, u2, w) - r)
        assert du <= b.L_u * np.max(np.abs(u2 - u)) + 1e-9
        if sysm.n_w:
            dw = abs(rho(phi, sysm, x0, u, w2) - r)
            assert dw <= b.L_w * np.max(np.abs(w2 - w)) + 1e-9


@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_bound_is_sound_at_later_t(data):
    sysm = data.draw(systems())
    phi = data.draw(formulas(sysm))
    t = data.draw(st.integers(0, 2))
    H = t + horizon(phi) + 1
    b = lipschitz_bounds(phi, sysm, H, t=t)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    x0 = rng.uniform(-2, 2, sysm.n_x)
    for _ in range(5):
        u, u2 = rng.uniform(-2, 2, (2, H, sysm.n_u))
        w = rng.uniform(-2, 2, (H, sysm.n_w))
        d = abs(rho(phi, sysm, x0, u2, w, t) - rho(phi, sysm, x0, u, w, t))
        assert d <= b.L_u * np.max(np.abs(u2 - u)) + 1e-9


# --------------------------------------------------------------------------- hand cases


@pytest.mark.parametrize("H", [1, 2, 5, 13])
def test_integrator_always_is_exactly_H_and_tight(H):
    # x' = x + u: x_H = x_0 + u_0 + ... + u_{H-1}, so the predicate x >= 0 read at step H has
    # gradient (1, ..., 1) in u and 1-norm H; earlier steps give less.
    sysm = integrator()
    phi = G(0, H, var("x") >= 0)
    b = lipschitz_bounds(phi, sysm, H)
    assert b.L_u_exact == H and b.L_u == float(H) and b.L_w == 0.0
    assert b.argmax_u.step == H
    # attained: from x0 = 10 with u = 0 the min is 10; u' = -delta everywhere lowers x_H by H delta
    delta = 0.25
    u = np.zeros((H, 1))
    r0 = rho(phi, sysm, [10.0], u, None)
    r1 = rho(phi, sysm, [10.0], u - delta, None)
    assert r0 - r1 == pytest.approx(b.L_u * delta, rel=1e-12)


def test_regression_paper_singular_value_bound_is_unsound():
    """Guards the docs/design.md reading: the paper's largest singular value of
    diag(B, AB, ..., A^{H-1}B) is 1 for the integrator, but rho moves by H * delta for an
    infinity-norm step delta, so only the 1-norm bound (H) is sound."""
    H = 4
    sysm = integrator()
    phi = G(0, H, var("x") >= 0)
    paper = max(np.linalg.svd(np.diag([1.0] * H), compute_uv=False))
    d = rho(phi, sysm, [10.0], np.zeros((H, 1)), None) - rho(phi, sysm, [10.0],
                                                           -np.ones((H, 1)), None)
    assert d == H > paper * 1.0
    assert lipschitz_bounds(phi, sysm, H).L_u == H


def test_car_by_hand():
    # A^j = [[1, -jT, jT], [0, 1, 0], [0, 0, 1]] with T = 0.2, so the gap row of A^j B is
    # -0.0133 - 0.2 * 0.2 j = -(0.0133 + 0.04 j) and of A^j C is +(0.0133 + 0.04 j).
    # G[0,3](gap >= 2), H = 3: the worst read is gap at step 3, blocks j = 2, 1, 0:
    # 0.0933 + 0.0533 + 0.0133 = 0.1599 for both u and w.
    sysm = car()
    b = lipschitz_bounds(G(0, 3, var("gap") >= 2), sysm, 3)
    assert b.L_u_exact == Fraction(1599, 10000) == b.L_w_exact
    assert [r.L_u for r in b.reads] == [0, Fraction(133, 10000), Fraction(666, 10000),
                                         Fraction(1599, 10000)]
    assert b.L_u == ceil_float(Fraction(1599, 10000)) >= 0.1599
    # v row of A^j B is 0.2: F[0,2](v <= 25) reads v at step 2 -> 0.4; al does not move v.
    b = lipschitz_bounds(F(0, 2, var("v") <= 25), sysm, 2)
    assert b.L_u_exact == Fraction(2, 5) and b.L_w_exact == 0 and b.L_w == 0.0
    # an input term adds its own coefficient: gap - 2a at step 1 -> 0.0133 + 2
    b = lipschitz_bounds(var("gap") - 2 * var("a") >= 0, sysm, 2, t=1)
    assert b.L_u_exact == Fraction(20133, 10000)


def test_single_predicate_bound_is_attained_on_car():
    # rho(F[4,4](gap - v >= 0)) is affine in u: u' = u + delta * sign(grad) attains L_u * delta.
    sysm = car()
    H = 4
    phi = Eventually(4, 4, pred({"gap": 1, "v": -1}, ">=", 0))
    b = lipschitz_bounds(phi, sysm, H)
    g = np.array([float(v) for v in predicate_gradient(phi.arg, sysm, H, 4).g_u])
    rng = np.random.default_rng(2)
    x0 = [30.0, 20.0, 22.0]
    u, w = rng.uniform(-3, 3, (H, 1)), rng.uniform(-3, 3, (H, 1))
    delta = 0.5
    u2 = u + delta * np.sign(g).reshape(H, 1)
    d = rho(phi, sysm, x0, u2, w) - rho(phi, sysm, x0, u, w)
    assert d == pytest.approx(b.L_u * delta, rel=1e-9)
    # gradient of gap - v at step 4 in a_i: -(0.0133 + 0.04 (3 - i)) - 0.2
    assert b.L_u_exact == sum(Fraction(133, 10000) + Fraction(4, 100) * j + Fraction(1, 5)
                              for j in range(4))


def test_zero_bounds():
    sysm = car()
    b = lipschitz_bounds(var("gap") >= 0, sysm, 3)  # reads only x_0
    assert (b.L_u, b.L_w) == (0.0, 0.0)
    b = lipschitz_bounds(TRUE, sysm, 3)
    assert (b.L_u, b.L_w, b.argmax_u) == (0.0, 0.0, None)
    # a system without disturbances
    b = lipschitz_bounds(G(0, 2, var("x") >= 0), integrator(), 2)
    assert b.L_w == 0.0 and b.L_u == 2.0


def test_ceil_float_rounds_up():
    for f in (Fraction(1, 3), Fraction(1599, 10000), Fraction(2, 3), Fraction(10**20 + 1, 7)):
        assert Fraction(ceil_float(f)) >= f
        assert Fraction(np.nextafter(ceil_float(f), -np.inf)) < f
    assert ceil_float(Fraction(3)) == 3.0


# --------------------------------------------------------------------------- errors


def test_unknown_signal():
    with pytest.raises(ProblemError, match=r"unknown signal\(s\) speed.*states \(gap, v, vl\)"):
        lipschitz_bounds(G(0, 2, var("speed") >= 0), car(), 3)


def test_reads_past_horizon():
    sysm = car()
    with pytest.raises(ProblemError, match="input 'a' at step 3.*H = 3"):
        lipschitz_bounds(F(0, 3, var("a") <= 1), sysm, 3)
    with pytest.raises(ProblemError, match="disturbance 'al' at step 2"):
        lipschitz_bounds(var("al") <= 1, sysm, 2, t=2)
    with pytest.raises(ProblemError, match="state 'gap' at step 4"):
        lipschitz_bounds(G(1, 4, var("gap") >= 0), sysm, 3)
    lipschitz_bounds(G(0, 3, var("gap") >= 0), sysm, 3)  # states at step H are fine


# --------------------------------------------------------------------------- exact slopes


def _exact_rho(phi, sysm, x0, u, w):
    from synth.arena import exact_trace
    from synth.reference import robustness_exact

    return robustness_exact(phi, exact_trace(sysm, x0, u, w), 0)


def _q(rng, shape, lo=-2, hi=2):
    """Random exact rationals (denominator 8) of ``shape``."""
    return [[Fraction(int(rng.integers(lo * 8, hi * 8 + 1)), 8) for _ in range(shape[1])]
            for _ in range(shape[0])]


def _plus(x, d):
    return [[a + b for a, b in zip(ra, rb, strict=True)] for ra, rb in zip(x, d, strict=True)]


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_finite_difference_slopes_never_exceed_the_bound_exactly(data):
    # sampled slopes |rho(u') - rho(u)| / |u' - u|_inf in exact arithmetic (no float
    # tolerance): every one is at most L_u_exact (resp. L_w_exact)
    sysm = data.draw(systems())
    phi = data.draw(formulas(sysm))
    H = horizon(phi) + 1
    b = lipschitz_bounds(phi, sysm, H)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    x0 = [Fraction(int(v), 4) for v in rng.integers(-8, 9, sysm.n_x)]
    for _ in range(6):
        u, w = _q(rng, (H, sysm.n_u)), _q(rng, (H, sysm.n_w))
        du, dw = _q(rng, (H, sysm.n_u), -1, 1), _q(rng, (H, sysm.n_w), -1, 1)
        r = _exact_rho(phi, sysm, x0, u, w)
        nu = max((abs(v) for row in du for v in row), default=0)
        if nu:
            u2 = _plus(u, du)
            assert abs(_exact_rho(phi, sysm, x0, u2, w) - r) <= b.L_u_exact * nu
        nw = max((abs(v) for row in dw for v in row), default=0)
        if nw:
            w2 = _plus(w, dw)
            assert abs(_exact_rho(phi, sysm, x0, u, w2) - r) <= b.L_w_exact * nw


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_the_bound_is_attained_by_a_single_read_so_half_of_it_fails(data):
    # one predicate read at one step: rho is affine there, and the step delta * sign(grad)
    # moves it by exactly L delta -- the sampled slope equals the bound, so a bound half as
    # large (a broken variant) is exceeded: the soundness tests above can fail
    sysm = data.draw(systems())
    k = data.draw(st.integers(1, 3))
    name = data.draw(st.sampled_from(sysm.states))
    p = pred({name: 1}, ">=", 0)
    phi = Eventually(k, k, p)
    H = k
    b = lipschitz_bounds(phi, sysm, H)
    g = predicate_gradient(p, sysm, H, k)
    x0 = [Fraction(1)] * sysm.n_x
    u = [[Fraction(0)] * sysm.n_u for _ in range(H)]
    w = [[Fraction(0)] * sysm.n_w for _ in range(H)]
    delta = Fraction(1, 4)
    u2 = [[delta * (1 if g.g_u[t * sysm.n_u + i] > 0 else -1 if g.g_u[t * sysm.n_u + i] < 0
                    else 0) for i in range(sysm.n_u)] for t in range(H)]
    slope = (_exact_rho(phi, sysm, x0, u2, w) - _exact_rho(phi, sysm, x0, u, w)) / delta
    assert slope == b.L_u_exact
    if b.L_u_exact:
        assert slope > b.L_u_exact / 2


def test_car_lead_speed_bound_by_hand():
    # vl_t = vl_0 + T (al_0 + ... + al_{t-1}), T = 0.2: G[1,3](vl >= 0) reads vl at 3 last,
    # gradient (0.2, 0.2, 0.2) in al: L_w = 0.6, L_u = 0 (the ego cannot move the lead);
    # attained by al' = al - delta on every step
    sysm = car()
    phi = G(1, 3, var("vl") >= 0)
    b = lipschitz_bounds(phi, sysm, 3)
    assert b.L_w_exact == Fraction(3, 5) and b.L_u_exact == 0
    x0 = [Fraction(30), Fraction(20), Fraction(20)]
    u = [[Fraction(0)]] * 3
    w = [[Fraction(0)]] * 3
    w2 = [[Fraction(-1, 2)]] * 3
    assert _exact_rho(phi, sysm, x0, u, w) - _exact_rho(phi, sysm, x0, u, w2) == \
        b.L_w_exact * Fraction(1, 2)
