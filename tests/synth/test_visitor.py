"""The formula visitor (synth.visitor): every walker has a case for every node type of
synth.stl, a missing case is a clear WalkerError naming the walker and the node, the SMT
encodings' memo still shares temporal nodes, the AST imports no semantics; and the exact
semantics (synth.reference.robustness_exact, the box radii's) agrees with the float ones
(vectorized, per step) and with Z3's value of the robustness term, on random formulas."""

from __future__ import annotations

import ast
import importlib
import inspect
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import z3
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import synth.stl as stl_module
from synth.errors import SynthError
from synth.printer import to_text
from synth.reference import robustness_exact, robustness_naive, satisfied_naive
from synth.robustness import robustness_trace
from synth.smt import _Holds, at_least, holds, robustness_term
from synth.stl import (
    FALSE,
    NODE_TYPES,
    OPS,
    TRUE,
    Always,
    And,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Pred,
    Until,
    horizon,
    last_reads,
    nnf,
    predicates,
    read_times,
    signals,
)
from synth.visitor import FormulaVisitor, WalkerError

WALKER_MODULES = ("synth.stl", "synth.robustness", "synth.reference", "synth.smt",
                  "synth.printer")
# the walkers the brief names, so that a broken discovery cannot pass vacuously
EXPECTED = {"synth.robustness._Robustness", "synth.reference._Robustness",
            "synth.reference._Satisfied", "synth.smt._Holds", "synth.smt._AtLeast",
            "synth.smt._RobustnessTerm", "synth.printer._Printer", "synth.stl._Horizon",
            "synth.stl._Predicates", "synth.stl._Reads", "synth.stl._Nnf"}


def _walkers() -> list[type]:
    for m in WALKER_MODULES:
        importlib.import_module(m)
    out, todo = [], [FormulaVisitor]
    while todo:
        for sub in todo.pop().__subclasses__():
            todo.append(sub)
            if sub.__module__.startswith("synth."):
                out.append(sub)
    return out


def _nodes(phi: Formula):
    yield phi
    for c in phi.children():
        yield from _nodes(c)


x, y = Pred((("x", Fraction(1)),), ">=", Fraction(1)), Pred((("y", Fraction(2)),), "<", Fraction(3))
# one formula with every node type (the dataclasses directly: the smart constructors would
# absorb the constants)
EVERY = Implies(Not(x), Or((And((TRUE, Always(0, 2, y))), Eventually(1, 2, x),
                            Until(0, 2, x, And((y, FALSE))))))


# --------------------------------------------------------------------------- completeness


def test_the_registered_node_types_are_the_node_classes_of_stl():
    found = {c for c in vars(stl_module).values() if inspect.isclass(c)
             and issubclass(c, Formula) and c is not Formula}
    assert set(NODE_TYPES) == found
    assert {type(n) for n in _nodes(EVERY)} == found


def test_every_walker_has_a_case_for_every_node_type():
    walkers = _walkers()
    assert EXPECTED <= {f"{w.__module__}.{w.__qualname__}" for w in walkers}
    assert {f"{w.__module__}.{w.__qualname__}": w.missing() for w in walkers
            if w.missing()} == {}


def test_every_walker_walks_a_formula_with_every_node_type():
    sig = {"x": [Fraction(v) for v in (2, 0, 1, 3, -1, 1, 2)],
           "y": [Fraction(v) for v in (1, 1, 2, 0, 1, 2, 1)]}
    floats = {n: np.array([float(v) for v in vs]) for n, vs in sig.items()}
    rho = robustness_trace(EVERY, floats)
    for t, r in enumerate(rho):
        assert robustness_exact(EVERY, sig, t) == r == robustness_naive(EVERY, floats, t)
        assert satisfied_naive(EVERY, floats, t) == (r > 0)  # r is never 0 on this trace
        assert z3.is_true(z3.simplify(holds(EVERY, sig, t))) == (r > 0)
        assert z3.is_true(z3.simplify(at_least(EVERY, sig, r, t)))
        assert not z3.is_true(z3.simplify(at_least(EVERY, sig, r, t, strict=True)))
        assert z3.simplify(robustness_term(EVERY, sig, t)).as_fraction() == r
    assert np.array_equal(robustness_trace(nnf(EVERY), floats), rho)
    from synth.parser import parse

    assert parse(to_text(EVERY)) == parse(str(EVERY))
    assert horizon(EVERY) == 2
    assert signals(EVERY) == {"x", "y"}
    assert predicates(EVERY) == [x, y, x, x, y]
    assert {p: max(ts) for p, ts in read_times(EVERY).items()} == last_reads(EVERY)


# --------------------------------------------------------------------------- missing cases


class _Partial(FormulaVisitor):
    def visit_pred(self, phi):
        return 1

    def visit_not(self, phi):
        return self.visit(phi.arg)


def test_a_missing_case_names_the_walker_and_the_node():
    assert _Partial.missing() == [n.__name__ for n in NODE_TYPES
                                  if n not in (Pred, Not)]
    assert _Partial().visit(Not(x)) == 1
    with pytest.raises(WalkerError, match=r"_Partial has no case for the formula node Until "
                                          r"\(it defines neither visit_until nor visit_formula\)"):
        _Partial().visit(Not(Until(0, 1, x, y)))
    with pytest.raises(WalkerError, match="BoolConst.*visit_bool_const"):
        _Partial().visit(TRUE)


def test_a_walker_error_is_typed_not_an_attribute_error():
    with pytest.raises(WalkerError) as info:
        _Partial().visit(Always(0, 1, x))
    assert isinstance(info.value, SynthError) and isinstance(info.value, TypeError)
    assert not isinstance(info.value, AttributeError)


@pytest.mark.parametrize("walk", [horizon, to_text, nnf, signals,
                                  lambda v: robustness_term(v, {}),
                                  lambda v: holds(v, {})])
def test_a_value_that_is_not_a_formula_is_named(walk):
    with pytest.raises(WalkerError, match="no case for str"):
        walk("x >= 1")


class _Next(Formula):
    """A node type that synth.stl does not have (never registered)."""

    __slots__ = ("arg",)

    def __init__(self, arg):
        self.arg = arg

    def children(self):
        return (self.arg,)


def test_an_unknown_node_uses_visit_formula_or_is_named():
    assert horizon(_Next(Always(0, 3, x))) == 3  # the structural walks recurse over children
    with pytest.raises(WalkerError, match=r"_Robustness has no case for _Next"):
        robustness_trace(_Next(x), {"x": np.zeros(3)})


def test_a_subclass_of_a_node_dispatches_to_the_node_case():
    class Tagged(Pred):
        pass

    p = Tagged((("x", Fraction(1)),), ">=", Fraction(1))
    assert to_text(p) == "x >= 1"
    assert list(robustness_trace(Always(0, 1, p), {"x": np.array([3.0, 2, 5])})) == [1.0, 1.0]


# --------------------------------------------------------------------------- memo


class _CountingHolds(_Holds):
    calls = 0

    def visit_pred(self, phi, t):
        type(self).calls += 1
        return super().visit_pred(phi, t)


def _count(phi, steps):
    _CountingHolds.calls = 0
    trace = {"x": [z3.Real(f"x@{t}") for t in range(steps)]}
    _CountingHolds(trace).visit(phi, 0)
    return _CountingHolds.calls


def test_smt_memo_shares_each_temporal_node_at_each_step():
    # F[0,5] G[0,5] F[0,5] x: the inner F is needed at steps 0..10, each once (memoized),
    # and reads x at 6 steps: 66 predicate encodings (216 without the memo)
    phi = Eventually(0, 5, Always(0, 5, Eventually(0, 5, x)))
    assert _count(phi, 16) == 11 * 6


def test_smt_memo_keys_are_structural():
    g1, g2 = Always(0, 2, x), Always(0, 2, Pred(x.terms, x.op, x.const))
    assert g1 == g2 and g1 is not g2
    assert _count(And((g1, g2)), 3) == 3


# --------------------------------------------------------------------------- layering


def _imports(module: str) -> set[str]:
    path = Path(importlib.import_module(module).__file__)
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            out.add("." * node.level + (node.module or ""))
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_the_ast_imports_no_semantics_and_the_visitor_no_ast():
    local = {m for m in _imports("synth.stl") if m.startswith(".") or m.startswith("synth")}
    assert local == {".errors", ".visitor"}
    local = {m for m in _imports("synth.visitor") if m.startswith(".") or m.startswith("synth")}
    assert local == {".errors"}


# --------------------------------------------------------------------------- exact vs float

NAMES = ("x", "y")
dyadic = st.sampled_from([1, -1, 2, -3, Fraction(1, 2), Fraction(-1, 4)])
rational = dyadic | st.sampled_from([Fraction(1, 3), Fraction(-5, 3), Fraction(7, 10)])


def _formulas(coeff):
    preds = st.builds(
        stl_module.pred,
        st.dictionaries(st.sampled_from(NAMES), coeff, min_size=0, max_size=2),
        st.sampled_from(OPS),
        st.sampled_from([0, 1, -2, Fraction(1, 2)]) | coeff,
    )
    bounds = st.integers(0, 2).flatmap(lambda a: st.tuples(st.just(a), st.integers(a, a + 3)))

    def extend(sub):
        return st.one_of(
            st.builds(Not, sub),
            st.builds(lambda xs: And(tuple(xs)), st.lists(sub, min_size=2, max_size=3)),
            st.builds(lambda xs: Or(tuple(xs)), st.lists(sub, min_size=2, max_size=3)),
            st.builds(Implies, sub, sub),
            st.builds(lambda ab, f: Always(*ab, f), bounds, sub),
            st.builds(lambda ab, f: Eventually(*ab, f), bounds, sub),
            st.builds(lambda ab, f, g: Until(*ab, f, g), bounds, sub, sub),
        )

    return st.recursive(preds | st.sampled_from([TRUE, FALSE]), extend, max_leaves=6)


@st.composite
def _case(draw, coeff, value):
    phi = draw(_formulas(coeff))
    T = horizon(phi) + 1 + draw(st.integers(0, 4))
    trace = {n: [Fraction(draw(value)) for _ in range(T)] for n in NAMES}
    return phi, trace


def _floats(trace):
    return {n: np.array([float(v) for v in vs]) for n, vs in trace.items()}


fast = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _is_exact(r) -> bool:
    return isinstance(r, Fraction) or r in (math.inf, -math.inf)


@fast
@given(_case(dyadic, st.integers(-4, 4)))
def test_exact_and_float_semantics_agree_where_floats_are_exact(case):
    # small dyadic numbers: every float operation is exact, so the values are equal
    phi, tr = case
    floats = _floats(tr)
    rho = robustness_trace(phi, floats)
    for t, r in enumerate(rho):
        exact = robustness_exact(phi, tr, t)
        assert _is_exact(exact)
        assert exact == r == robustness_naive(phi, floats, t)


@fast
@given(_case(rational, st.sampled_from([0, 1, -2, "1/3", "-7/10", "5/2", "22/7"])))
def test_exact_and_float_semantics_agree_up_to_rounding(case):
    phi, tr = case
    floats = _floats(tr)
    rho = robustness_trace(phi, floats)
    for t, r in enumerate(rho):
        exact = robustness_exact(phi, tr, t)
        assert _is_exact(exact)
        if math.isinf(exact):
            assert r == exact
        else:
            assert abs(float(exact) - r) <= 1e-12 * (1 + abs(r)), (t, exact, r)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_case(rational, st.sampled_from([0, 1, -2, "1/3", "-7/10", "5/2"])))
def test_exact_semantics_is_z3s_value_of_the_robustness_term(case):
    phi, tr = case
    exact = robustness_exact(phi, tr, 0)
    if math.isinf(exact):
        with pytest.raises(SynthError, match="inf"):
            robustness_term(phi, tr, 0)
    else:
        assert z3.simplify(robustness_term(phi, tr, 0)).as_fraction() == exact


def test_exact_semantics_rejects_a_trace_too_short():
    with pytest.raises(SynthError, match="reads signal 'x' at step 3"):
        robustness_exact(Always(0, 3, x), {"x": [Fraction(0)] * 3})


def test_constant_predicate_is_exact_in_the_exact_semantics():
    p = stl_module.pred({}, ">=", Fraction(1, 3))
    assert robustness_exact(p, {}, 0) == Fraction(-1, 3)
    assert isinstance(robustness_exact(p, {}, 0), Fraction)
