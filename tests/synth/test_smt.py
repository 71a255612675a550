"""The Z3 encodings of synth.smt against the numeric semantics, on concrete traces.

For random formulas (every node type) and random traces with dyadic values (exact in floats):

* ``robustness_term`` over Z3 variables, with the trace's values substituted and simplified,
  is the rational ``synth.robustness.robustness`` computes (and is +-inf exactly when the term
  cannot be built);
* ``at_least(phi, tr, c)`` is ``rho >= c`` (``> c`` when strict), including at ``rho == c``,
  in both of its forms (the default and the builder form ``terms=CACHED``), for a number and
  for a threshold variable ``c``, on symbolic traces and on traces mixing numbers and terms;
* ``holds`` is the Boolean semantics ``synth.reference.satisfied_naive``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import pytest
import z3
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from synth.errors import SynthError, TraceError
from synth.reference import satisfied_naive
from synth.robustness import robustness
from synth.smt import CACHED, Threshold, VarStore, at_least, holds, q, robustness_term
from synth.stl import (
    FALSE,
    OPS,
    TRUE,
    Always,
    And,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Until,
    horizon,
    pred,
)

SIGNALS = ("x", "y")
T_LEN = 7  # steps in every random trace

# dyadic rationals: exact as floats, so numpy and Z3 must agree exactly
dyadic = st.integers(-16, 16).map(lambda k: Fraction(k, 4))
coef = st.sampled_from([Fraction(-2), Fraction(-1), Fraction(-1, 2), Fraction(1, 2),
                        Fraction(1), Fraction(2)])


@st.composite
def predicates_(draw):
    names = draw(st.lists(st.sampled_from(SIGNALS), min_size=1, max_size=2, unique=True))
    return pred({n: draw(coef) for n in names}, draw(st.sampled_from(OPS)), draw(dyadic))


def _extend(sub):
    win = st.tuples(st.integers(0, 2), st.integers(0, 2)).map(lambda ab: (ab[0], ab[0] + ab[1]))
    return st.one_of(
        sub.map(Not),
        st.lists(sub, min_size=2, max_size=3).map(lambda xs: And(tuple(xs))),
        st.lists(sub, min_size=2, max_size=3).map(lambda xs: Or(tuple(xs))),
        st.tuples(sub, sub).map(lambda lr: Implies(*lr)),
        st.tuples(win, sub).map(lambda ws: Always(ws[0][0], ws[0][1], ws[1])),
        st.tuples(win, sub).map(lambda ws: Eventually(ws[0][0], ws[0][1], ws[1])),
        st.tuples(win, sub, sub).map(lambda w: Until(w[0][0], w[0][1], w[1], w[2])),
    )


formulas = st.recursive(
    st.one_of(predicates_(), predicates_(), predicates_(), st.sampled_from([TRUE, FALSE])),
    _extend, max_leaves=6,
).filter(lambda f: horizon(f) < T_LEN)

traces = st.fixed_dictionaries(
    {n: st.lists(dyadic, min_size=T_LEN, max_size=T_LEN) for n in SIGNALS})


def _symbolic():
    store = VarStore("s_")
    return store, {n: [store(n, t) for t in range(T_LEN)] for n in SIGNALS}


def _substitute(expr, store, trace):
    pairs = [(v, q(trace[n][t])) for (n, t), v in store.items()]
    return z3.simplify(z3.substitute(expr, *pairs)) if pairs else z3.simplify(expr)


def _t_values(phi):
    return range(0, T_LEN - horizon(phi))


SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@SETTINGS
@given(formulas, traces, st.data())
def test_robustness_term_equals_numpy_robustness(phi, trace, data):
    t = data.draw(st.sampled_from(list(_t_values(phi))))
    expected = robustness(phi, {n: [float(v) for v in vs] for n, vs in trace.items()}, t)
    store, sym = _symbolic()
    if math.isinf(expected):
        with pytest.raises(SynthError, match="inf"):
            robustness_term(phi, sym, t)
        return
    term = robustness_term(phi, sym, t)
    got = _substitute(term, store, trace)
    assert z3.is_rational_value(got), got
    assert got.as_fraction() == Fraction(expected)
    # the same term built directly on numbers (Fractions in the trace) has the same value
    direct = z3.simplify(robustness_term(phi, trace, t))
    assert z3.is_rational_value(direct) and direct.as_fraction() == Fraction(expected)


@SETTINGS
@given(formulas, traces, st.data())
def test_at_least_is_the_robustness_threshold(phi, trace, data):
    t = data.draw(st.sampled_from(list(_t_values(phi))))
    rho = robustness(phi, {n: [float(v) for v in vs] for n, vs in trace.items()}, t)
    # thresholds at, just below and just above rho (boundary cases), and random ones
    if math.isinf(rho):
        cands = [data.draw(dyadic)]
    else:
        r = Fraction(rho)
        cands = [r, r - Fraction(1, 8), r + Fraction(1, 8), data.draw(dyadic)]
    store, sym = _symbolic()
    for c in cands:
        for strict in (False, True):
            enc = _substitute(at_least(phi, sym, c, t, strict=strict), store, trace)
            assert z3.is_true(enc) or z3.is_false(enc), enc
            want = rho > c if strict else rho >= c
            assert z3.is_true(enc) == want, (str(phi), t, c, strict, rho)


@settings(SETTINGS, max_examples=40)
@given(formulas, traces, st.data())
def test_the_builder_form_is_the_robustness_threshold(phi, trace, data):
    """``at_least(..., terms=CACHED)`` (negation pushed into the predicates, one comparison
    per predicate) decides the same threshold: for a number, for a threshold variable bound
    to the number, and on a trace whose entries are partly numbers (folded) and partly Z3
    variables."""
    t = data.draw(st.sampled_from(list(_t_values(phi))))
    rho = robustness(phi, {n: [float(v) for v in vs] for n, vs in trace.items()}, t)
    r = Fraction(0) if math.isinf(rho) else Fraction(rho)
    store, sym = _symbolic()
    fixed = data.draw(st.lists(st.booleans(), min_size=T_LEN, max_size=T_LEN))
    mixed = {n: [Fraction(trace[n][k]) if fixed[k] else v for k, v in enumerate(vs)]
             for n, vs in sym.items()}
    m = z3.Real("m")
    for c in (r, r - Fraction(1, 8), r + Fraction(1, 8)):
        for strict in (False, True):
            want = rho > c if strict else rho >= c
            for tr in (sym, mixed):
                enc = _substitute(at_least(phi, tr, c, t, strict=strict, terms=CACHED),
                                  store, trace)
                assert z3.is_true(enc) == want, (str(phi), t, c, strict, rho)
                var = at_least(phi, tr, Threshold(m), t, strict=strict, terms=CACHED)
                enc = _substitute(z3.substitute(var, (m, q(c))), store, trace)
                assert z3.is_true(enc) == want, (str(phi), t, c, strict, rho, "variable")


@SETTINGS
@given(formulas, traces, st.data())
def test_holds_is_the_boolean_semantics(phi, trace, data):
    t = data.draw(st.sampled_from(list(_t_values(phi))))
    want = satisfied_naive(phi, {n: [float(v) for v in vs] for n, vs in trace.items()}, t)
    store, sym = _symbolic()
    enc = _substitute(holds(phi, sym, t), store, trace)
    assert z3.is_true(enc) or z3.is_false(enc), enc
    assert z3.is_true(enc) == want
    # and directly on numbers
    direct = z3.simplify(holds(phi, trace, t))
    assert z3.is_true(direct) == want


def test_the_builder_form_makes_one_comparison_per_predicate():
    """The terms of at_least's builder form, derived by hand (Z3's models depend on them):
    numbers fold into one constant on the right, a threshold variable joins the symbolic side,
    negation reaches the predicate as the opposite comparison, connectives stay unfolded."""
    x, m = z3.Real("x"), z3.Real("m")
    tr = {"x": [x], "y": [Fraction(1, 2)]}
    p = pred({"x": 1, "y": -1}, "<=", Fraction(3, 4))  # rho = 3/4 - x + 1/2
    cases = [
        (p, Threshold(m), "(<= (+ x m) (/ 5.0 4.0))"),  # 5/4 - x >= m
        (p, Fraction(1, 40), "(<= x (/ 49.0 40.0))"),
        (Not(p), Threshold(m), "(>= (+ x (- m)) (/ 5.0 4.0))"),  # x - 5/4 >= m
        (Not(p), Fraction(1, 40), "(>= x (/ 51.0 40.0))"),
        (Implies(pred({"y": 1}, ">=", 0), p), Fraction(0),  # rho(y >= 0) = 1/2: lhs false
         "(or false (<= x (/ 5.0 4.0)))"),
        (Always(0, 0, Not(p)), Fraction(0), "(>= x (/ 5.0 4.0))"),
    ]
    for phi, c, want in cases:
        assert at_least(phi, tr, c, terms=CACHED).sexpr() == want, (phi, c)
        assert at_least(phi, tr, c, strict=True, terms=CACHED).sexpr() == want.replace(
            "(<=", "(<").replace("(>=", "(>"), (phi, c)


def test_strictness_matters_only_to_holds():
    # x > 1 at x = 1: robustness 0, Boolean false; at_least(., 0) is rho >= 0: true
    tr = {"x": [Fraction(1)]}
    phi = pred({"x": 1}, ">", 1)
    assert z3.is_false(z3.simplify(holds(phi, tr)))
    assert z3.is_true(z3.simplify(at_least(phi, tr, 0)))
    assert z3.is_false(z3.simplify(at_least(phi, tr, 0, strict=True)))


def test_exact_rationals_reach_z3():
    # 1/3 must stay 1/3 (docs/design.md: never RealVal(float))
    assert q(Fraction(1, 3)).as_fraction() == Fraction(1, 3)
    assert q(0.1).as_fraction() == Fraction(1, 10)
    tr = {"x": [Fraction(1, 3)]}
    assert z3.simplify(robustness_term(pred({"x": 3}, ">=", 1), tr)).as_fraction() == 0


def test_short_trace_and_negative_t_are_rejected():
    phi = Always(0, 3, pred({"x": 1}, ">=", 0))
    with pytest.raises(TraceError, match="step"):
        holds(phi, {"x": [0, 1]})
    with pytest.raises(TraceError, match="t must be >= 0"):
        at_least(phi, {"x": [0] * 5}, 0, t=-1)


def test_constant_formulas_have_no_robustness_term():
    with pytest.raises(SynthError, match=r"\+inf"):
        robustness_term(Or((TRUE, pred({"x": 1}, ">=", 0))), {"x": [0]})
    with pytest.raises(SynthError, match="-inf"):
        robustness_term(Not(TRUE), {"x": [0]})
    assert isinstance(FALSE, Formula)
