"""Vectorized robustness (synth.robustness) against hand computations, the naive reference
(synth.reference), the Boolean semantics and algebraic laws; and its input validation."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.lib.stride_tricks import sliding_window_view

from synth.errors import TraceError
from synth.reference import robustness_naive, satisfied_naive
from synth.robustness import (
    SHORT_WINDOW,
    _sliding_offsets,
    _van_herk,
    robustness,
    robustness_trace,
    sliding_max,
    sliding_min,
)
from synth.stl import (
    FALSE,
    OPS,
    TRUE,
    Always,
    And,
    Eventually,
    F,
    Formula,
    G,
    Implies,
    Not,
    Or,
    U,
    Until,
    horizon,
    nnf,
    pred,
)

INF = np.inf


def naive_trace(phi: Formula, trace) -> np.ndarray:
    T = len(next(iter(trace.values())))
    return np.array([robustness_naive(phi, trace, t) for t in range(T - horizon(phi))])


# --------------------------------------------------------------------------- hand-computed


TR = {"x": np.array([1.0, -2, 3, 0, 5]), "y": np.array([0.0, 1, 1, 2, -1])}


@pytest.mark.parametrize(
    "phi, expected",
    [
        (pred({"x": 1}, ">=", 1), [0, -3, 2, -1, 4]),
        (pred({"x": 1}, ">", 1), [0, -3, 2, -1, 4]),
        (pred({"x": 1}, "<=", 1), [0, 3, -2, 1, -4]),
        (pred({"x": 1}, "<", 1), [0, 3, -2, 1, -4]),
        (pred({"x": 2, "y": -1}, ">=", 1), [1, -6, 4, -3, 10]),
        (pred({"x": Fraction(1, 2)}, "<=", Fraction(1, 4)), [-0.25, 1.25, -1.25, 0.25, -2.25]),
        (Not(pred({"x": 1}, ">=", 1)), [0, 3, -2, 1, -4]),
        (And((pred({"x": 1}, ">=", 1), pred({"y": 1}, ">=", 0))), [0, -3, 1, -1, -1]),
        (Or((pred({"x": 1}, ">=", 1), pred({"y": 1}, ">=", 0))), [0, 1, 2, 2, 4]),
        # x >= 1 -> y >= 0  is  max(-(x - 1), y)
        (Implies(pred({"x": 1}, ">=", 1), pred({"y": 1}, ">=", 0)), [0, 3, 1, 2, -1]),
        (G(1, 2, pred({"x": 1}, ">=", 1)), [-3, -1, -1]),
        (F(0, 2, pred({"x": 1}, ">=", 1)), [2, 2, 4]),
        (G(0, 0, pred({"x": 1}, ">=", 1)), [0, -3, 2, -1, 4]),
        (F(4, 4, pred({"x": 1}, ">=", 1)), [4]),
        (G(0, 3, TRUE), [INF, INF]),
        (F(0, 3, FALSE), [-INF, -INF]),
        (TRUE, [INF] * 5),
        (Not(FALSE), [INF] * 5),
        (And((TRUE, pred({"x": 1}, ">=", 1))), [0, -3, 2, -1, 4]),
        (Or((FALSE, pred({"x": 1}, ">=", 1))), [0, -3, 2, -1, 4]),
        # G[0,1](F[0,1] x >= 1): F -> [0, 2, 2, 4], G -> [0, 2, 2]
        (G(0, 1, F(0, 1, pred({"x": 1}, ">=", 1))), [0, 2, 2]),
    ],
)
def test_hand_computed(phi, expected):
    got = robustness_trace(phi, TR)
    assert got.dtype == np.float64
    assert got.tolist() == expected
    assert naive_trace(phi, TR).tolist() == expected


def test_until_with_positive_lower_bound():
    # (p >= 0) U[1,3] (q >= 0), worked by hand:
    # t=0: t'=1: min(9, 5)=5;  t'=2: min(2, min(5,1))=1;  t'=3: min(6, min(5,1,4))=1  -> 5
    # t=1: t'=2: min(2, 1)=1;  t'=3: min(6, min(1,4))=1;  t'=4: min(1, min(1,4,2))=1  -> 1
    # t=2: t'=3: min(6, 4)=4;  t'=4: min(1, min(4,2))=1;  t'=5: min(7, min(4,2,3))=2  -> 4
    tr = {"p": [5, 1, 4, 2, 3, 0], "q": [9, 9, 2, 6, 1, 7]}
    phi = U(1, 3, pred({"p": 1}, ">=", 0), pred({"q": 1}, ">=", 0))
    assert horizon(phi) == 3
    assert robustness_trace(phi, tr).tolist() == [5, 1, 4]
    assert naive_trace(phi, tr).tolist() == [5, 1, 4]


def test_until_empty_inner_min_is_plus_inf():
    # At t' = t the inner min over t..t-1 is empty (+inf), so a very negative lhs does not
    # matter there: rho = max(q_0, min(q_1, p_0), min(q_2, p_0, p_1)) = max(3, -10, -10) = 3.
    tr = {"p": [-10, -10, -10], "q": [3, 9, 9]}
    phi = U(0, 2, pred({"p": 1}, ">=", 0), pred({"q": 1}, ">=", 0))
    assert robustness(phi, tr) == 3.0
    assert robustness_naive(phi, tr, 0) == 3.0
    # U[0,0] is just the rhs
    phi0 = U(0, 0, FALSE, pred({"q": 1}, ">=", 0))
    assert robustness_trace(phi0, tr).tolist() == [3, 9, 9]
    # true U psi == F psi; with a > 0 the lhs must hold from t on
    assert robustness_trace(U(0, 2, TRUE, pred({"q": 1}, ">=", 0)), tr).tolist() == [9]
    assert robustness_trace(U(1, 2, pred({"p": 1}, ">=", 0), TRUE), tr).tolist() == [-10]


def test_until_horizon_alignment_reads_the_lhs_before_b_only():
    # horizon = max(b + h(rhs), b - 1 + h(lhs)) = max(2 + 0, 1 + 3) = 4 (the lhs is read at
    # offsets 0 .. b-1 only): the output has T - 4 entries, each the naive semantics' value.
    x = np.arange(10.0) - 4
    tr = {"x": x}
    phi = U(1, 2, G(0, 3, pred({"x": 1}, ">=", -3)), pred({"x": 1}, ">=", 0))
    assert horizon(phi) == 4
    assert horizon(U(0, 0, G(0, 3, pred({"x": 1}, ">=", -3)), pred({"x": 1}, ">=", 0))) == 0
    got = robustness_trace(phi, tr)
    assert got.shape == (6,)
    assert np.array_equal(got, naive_trace(phi, tr))


def test_robustness_at_t_matches_trace():
    phi = G(0, 2, F(1, 2, pred({"x": 1, "y": 1}, "<", 2)))
    full = robustness_trace(phi, TR)
    assert [robustness(phi, TR, t) for t in range(len(full))] == full.tolist()
    assert isinstance(robustness(phi, TR, np.int64(0)), float)


def test_infinite_signal_values_are_allowed():
    tr = {"x": [INF, -INF, 0.0], "y": [1.0, 1.0, 1.0]}
    assert robustness_trace(pred({"x": 1}, "<=", 1), tr).tolist() == [-INF, INF, 1]
    assert robustness_trace(G(0, 2, pred({"x": 2, "y": 1}, ">=", 0)), tr).tolist() == [-INF]


def test_int_and_bool_signals_are_converted_to_float():
    tr = {"x": np.array([1, 2, 3], dtype=np.int32), "b": np.array([True, False, True])}
    assert robustness_trace(pred({"x": 1, "b": 1}, ">=", 2), tr).tolist() == [0, 0, 2]


# --------------------------------------------------------------------------- sliding windows


@pytest.mark.parametrize("w", [1, 2, 3, 7, SHORT_WINDOW, SHORT_WINDOW + 1, 50, 99, 100])
def test_sliding_windows_match_sliding_window_view(w):
    rng = np.random.default_rng(w)
    x = rng.integers(-3, 4, size=100).astype(float)  # many ties
    x[[5, 40]] = INF
    x[[6, 77]] = -INF
    ref_min = sliding_window_view(x, w).min(axis=1)
    ref_max = sliding_window_view(x, w).max(axis=1)
    assert np.array_equal(sliding_min(x, w), ref_min)
    assert np.array_equal(sliding_max(x, w), ref_max)
    # both algorithms, whatever the dispatch threshold says
    assert np.array_equal(_van_herk(x, w, np.minimum, INF), ref_min)
    assert np.array_equal(_van_herk(x, w, np.maximum, -INF), ref_max)
    assert np.array_equal(_sliding_offsets(x, w, np.minimum), ref_min)
    assert np.array_equal(_sliding_offsets(x, w, np.maximum), ref_max)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=120), st.data())
def test_van_herk_random(xs, data):
    x = np.array(xs)
    w = data.draw(st.integers(1, len(xs)))
    assert np.array_equal(_van_herk(x, w, np.minimum, INF),
                          sliding_window_view(x, w).min(axis=1))
    assert np.array_equal(_van_herk(x, w, np.maximum, -INF),
                          sliding_window_view(x, w).max(axis=1))


def test_sliding_window_rejects_bad_width():
    with pytest.raises(ValueError, match="window"):
        sliding_min(np.zeros(3), 4)
    with pytest.raises(ValueError, match="window"):
        sliding_max(np.zeros(3), 0)


# --------------------------------------------------------------------------- random formulas

NAMES = ("x", "y", "z")
coeff = st.sampled_from([1, -1, 2, -3, Fraction(1, 2), Fraction(-5, 3)])
preds = st.builds(
    pred,
    st.dictionaries(st.sampled_from(NAMES), coeff, min_size=0, max_size=2),
    st.sampled_from(OPS),
    st.sampled_from([0, 1, -2, Fraction(1, 3)]),
)
leaves = preds | st.sampled_from([TRUE, FALSE])
bounds = st.integers(0, 2).flatmap(lambda a: st.tuples(st.just(a), st.integers(a, a + 3)))


def _extend(sub):
    return st.one_of(
        st.builds(Not, sub),
        st.builds(lambda xs: And(tuple(xs)), st.lists(sub, min_size=2, max_size=3)),
        st.builds(lambda xs: Or(tuple(xs)), st.lists(sub, min_size=2, max_size=3)),
        st.builds(Implies, sub, sub),
        st.builds(lambda ab, f: Always(*ab, f), bounds, sub),
        st.builds(lambda ab, f: Eventually(*ab, f), bounds, sub),
        st.builds(lambda ab, f, g: Until(*ab, f, g), bounds, sub, sub),
    )


formulas = st.recursive(leaves, _extend, max_leaves=5)
value = st.one_of(st.integers(-3, 3).map(float), st.floats(-10, 10, allow_nan=False))


@st.composite
def formula_and_trace(draw):
    phi = draw(formulas)
    T = horizon(phi) + 1 + draw(st.integers(0, 40 - 1 - horizon(phi)) if horizon(phi) < 40
                                else st.just(0))
    trace = {n: np.array(draw(st.lists(value, min_size=T, max_size=T))) for n in NAMES}
    return phi, trace


fast = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@fast
@given(formula_and_trace())
def test_matches_naive_reference_at_every_t(ft):
    phi, tr = ft
    got = robustness_trace(phi, tr)
    T = len(tr["x"])
    assert got.shape == (T - horizon(phi),)
    # same operations in the same order: exact equality, not just allclose
    assert np.array_equal(got, naive_trace(phi, tr))


@fast
@given(formula_and_trace())
def test_sign_agrees_with_boolean_semantics(ft):
    phi, tr = ft
    for t, r in enumerate(robustness_trace(phi, tr)):
        if r > 0:
            assert satisfied_naive(phi, tr, t), (t, r)
        elif r < 0:
            assert not satisfied_naive(phi, tr, t), (t, r)


@fast
@given(formula_and_trace())
def test_single_step_matches_trace(ft):
    phi, tr = ft
    full = robustness_trace(phi, tr)
    for t in {0, len(full) // 2, len(full) - 1}:
        assert robustness(phi, tr, t) == full[t]


@fast
@given(formula_and_trace(), formulas, bounds)
def test_algebraic_laws(ft, other, ab):
    phi, tr = ft
    rho = robustness_trace(phi, tr)
    assert np.array_equal(robustness_trace(Not(Not(phi)), tr), rho)
    assert np.array_equal(robustness_trace(nnf(phi), tr)[: len(rho)], rho)
    a, b = ab
    T = len(tr["x"])
    if horizon(phi) + b < T:
        assert np.array_equal(robustness_trace(Always(a, b, phi), tr),
                              robustness_trace(Not(Eventually(a, b, Not(phi))), tr))
        assert np.array_equal(robustness_trace(Eventually(a, b, phi), tr),
                              robustness_trace(Not(Always(a, b, Not(phi))), tr))
    if horizon(other) < T:
        assert np.array_equal(robustness_trace(Implies(phi, other), tr),
                              robustness_trace(Or((Not(phi), other)), tr))


# --------------------------------------------------------------------------- bad input

P = pred({"x": 1, "y": -1}, ">=", 0)


def test_missing_signal_names_it_and_lists_available():
    with pytest.raises(TraceError, match=r"'y'.*not in the trace.*available signals: 'a', 'x'"):
        robustness_trace(P, {"x": [1.0], "a": [2.0]})


def test_ragged_lengths():
    with pytest.raises(TraceError, match=r"different lengths.*'x': 3.*'y': 2"):
        robustness_trace(P, {"x": [1, 2, 3], "y": [1, 2]})


def test_not_one_dimensional():
    with pytest.raises(TraceError, match=r"'x' must be a 1-D array, got shape \(2, 2\)"):
        robustness_trace(P, {"x": [[1, 2], [3, 4]], "y": [1, 2]})
    with pytest.raises(TraceError, match=r"'y' must be a 1-D array, got shape \(\)"):
        robustness_trace(P, {"x": [1], "y": 3.0})


def test_non_numeric():
    with pytest.raises(TraceError, match=r"'x' must be numeric"):
        robustness_trace(P, {"x": ["a", "b"], "y": [1, 2]})


def test_nan_names_signal_and_first_index():
    with pytest.raises(TraceError, match=r"'y' contains NaN \(first at index 2 of 4, 2 in all\)"):
        robustness_trace(P, {"x": [0, 0, 0, 0], "y": [0, 1, np.nan, np.nan]})


def test_inf_minus_inf_in_a_predicate():
    with pytest.raises(TraceError, match=r"NaN at step 1"):
        robustness_trace(P, {"x": [0, INF], "y": [0, INF]})


def test_trace_too_short_for_horizon():
    phi = G(0, 5, P)
    with pytest.raises(TraceError, match=r"T=4 steps is too short.*horizon 5.*at least 6"):
        robustness_trace(phi, {"x": [0] * 4, "y": [0] * 4})
    with pytest.raises(TraceError, match=r"t=0.*horizon 5.*T=4.*valid t: none"):
        robustness(phi, {"x": [0] * 4, "y": [0] * 4})


@pytest.mark.parametrize("t", [-1, 5, 100])
def test_t_out_of_range_says_horizon_T_and_t(t):
    tr = {"x": [0] * 8, "y": [0] * 8}
    with pytest.raises(TraceError, match=rf"t={t}: the formula has horizon 3.*T=8.*valid t: 0..4"):
        robustness(F(1, 3, P), tr, t)


@pytest.mark.parametrize("t", [1.0, "0", True, None])
def test_t_must_be_an_integer(t):
    with pytest.raises(TraceError, match="t must be an integer"):
        robustness(P, {"x": [0], "y": [0]}, t)


def test_trace_must_be_a_mapping():
    with pytest.raises(TraceError, match="mapping from signal names"):
        robustness_trace(P, [[1, 2], [3, 4]])


def test_only_signals_the_formula_reads_are_validated():
    tr = {"x": [1.0, 2.0], "y": [0.0, 0.0], "junk": [np.nan], "bad": [[1]]}
    assert robustness_trace(P, tr).tolist() == [1, 2]


def test_constant_formula_takes_length_from_trace():
    assert robustness_trace(G(0, 1, TRUE), {"x": [1, 2, 3]}).tolist() == [INF, INF]
    with pytest.raises(TraceError, match="cannot infer the trace length"):
        robustness_trace(TRUE, {})


def test_trace_errors_are_value_errors():
    with pytest.raises(ValueError):
        robustness_trace(P, {})


def test_reference_rejects_out_of_range_t_instead_of_wrapping():
    with pytest.raises(TraceError):
        robustness_naive(P, {"x": [1, 2], "y": [0, 0]}, -1)
    with pytest.raises(TraceError):
        satisfied_naive(F(0, 1, P), {"x": [1, 2], "y": [0, 0]}, 1)


def test_reference_is_exact_on_a_trace_of_fractions():
    # 1/10 + 2/10 <= 3/10 holds exactly; in floats 0.1 + 0.2 exceeds 0.3 by 5.6e-17
    from synth import parse

    phi = parse("x + y <= 3/10")
    assert satisfied_naive(phi, {"x": [Fraction(1, 10)], "y": [Fraction(2, 10)]}, 0)
    assert not satisfied_naive(phi, {"x": [0.1], "y": [0.2]}, 0)
    assert robustness_naive(phi, {"x": [Fraction(1, 10)], "y": [Fraction(1, 5)]}, 0) == 0
    # a signal read only early (an input) may be shorter than the states
    psi = parse("G[0,1](x >= 0) & u >= 0")
    assert satisfied_naive(psi, {"x": [Fraction(1), Fraction(2)], "u": [Fraction(0)]}, 0)
