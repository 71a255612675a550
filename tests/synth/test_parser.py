"""Parser and printer: the issue's examples, precedence, errors with carets, and round trips."""

from __future__ import annotations

from fractions import Fraction

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from synth import parse
from synth.errors import SpecSyntaxError
from synth.printer import format_number, to_text
from synth.stl import (
    FALSE,
    TRUE,
    Always,
    And,
    BoolConst,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Pred,
    Until,
    conj,
    disj,
    neg,
    pred,
)


def P(name: str, op: str = ">=", k: int = 0) -> Pred:
    return pred({name: 1}, op, k)


a, b, c, d = P("a"), P("b"), P("c"), P("d")


# --------------------------------------------------------------------------- the issue's examples


def test_issue_predicate():
    assert parse("2*gap - v >= 3") == pred({"gap": 2, "v": -1}, ">=", 3)
    assert str(parse("2*gap - v >= 3")) == "2*gap - v >= 3"


def test_issue_implication_of_always():
    phi = parse("G[1,10](vl >= 0) -> G[1,10](gap >= 5 & v >= 0 & v <= 40)")
    assert phi == Implies(
        Always(1, 10, P("vl")),
        Always(1, 10, And((P("gap", ">=", 5), P("v"), P("v", "<=", 40)))),
    )
    assert str(phi) == "G[1,10] vl >= 0 -> G[1,10] (gap >= 5 & v >= 0 & v <= 40)"


def test_issue_unary_minus_and_scientific():
    phi = parse("a + -2*b < 1e-3")
    assert phi == Pred((("a", Fraction(1)), ("b", Fraction(-2))), "<", Fraction(1, 1000))


def test_issue_until():
    # p and q are signals here, so the operands are predicates
    assert parse("p >= 0 U[0,3] q > 1") == Until(0, 3, P("p"), P("q", ">", 1))


# --------------------------------------------------------------------------- arithmetic


@pytest.mark.parametrize("text, expected", [
    ("gap >= v + 5", pred({"gap": 1, "v": -1}, ">=", 5)),
    ("gap*2 >= 1", pred({"gap": 2}, ">=", 1)),
    ("2*(a - b) >= 1", pred({"a": 2, "b": -2}, ">=", 1)),
    ("(a - b)*2 + 1 <= 3*a", pred({"a": -1, "b": -2}, "<=", -1)),
    ("-(a + 1) > 0", pred({"a": -1}, ">", 1)),
    ("--a >= 0", P("a")),
    ("a - a + b >= 0", P("b")),
    ("x >= 0.1", pred({"x": 1}, ">=", Fraction(1, 10))),
    ("x >= .5", pred({"x": 1}, ">=", Fraction(1, 2))),
    ("2.5E+2*x < 1.", pred({"x": 250}, "<", 1)),
    ("1/3*x >= -2/3", pred({"x": Fraction(1, 3)}, ">=", Fraction(-2, 3))),
    ("x/3 >= 1/3/2", pred({"x": Fraction(1, 3)}, ">=", Fraction(1, 6))),
    ("3 >= 0", Pred((), ">=", Fraction(-3))),
    ("0 >= 3", Pred((), ">=", Fraction(3))),
    ("x >= 1 + 2*3", P("x", ">=", 7)),
])
def test_linear_arithmetic_is_normalized(text, expected):
    assert parse(text) == expected


def test_decimal_is_exact_not_binary_float():
    assert parse("x >= 0.1").const == Fraction(1, 10)
    assert parse("x >= 1e-20").const == Fraction(1, 10**20)


def test_term_order_is_first_appearance():
    assert parse("b + a >= c + a + d").terms == (("b", 1), ("c", -1), ("d", -1))


# --------------------------------------------------------------------------- keywords


def test_signals_named_like_keywords():
    assert parse("G >= 1") == P("G", ">=", 1)
    assert parse("2*U - F < 0") == pred({"U": 2, "F": -1}, "<", 0)
    assert parse("G[0,2] G >= 1") == Always(0, 2, P("G", ">=", 1))
    assert parse("U >= 0 U[1,2] F >= 0") == Until(1, 2, P("U"), P("F"))
    assert parse("true >= 1") == P("true", ">=", 1)
    assert parse("x + false < 1") == pred({"x": 1, "false": 1}, "<", 1)
    assert parse("(true) >= 1") == P("true", ">=", 1)


def test_boolean_constants():
    assert parse("true") == TRUE
    assert parse("(false)") == FALSE
    assert parse("true -> false") == Implies(TRUE, FALSE)
    assert parse("a >= 0 & true") == a  # conj absorbs
    assert parse("a >= 0 | true") == TRUE
    assert parse("!true") == FALSE


def test_whitespace_is_free():
    assert parse("  G [ 0 , 3 ]( a>=0 )&b>=0 ") == And((Always(0, 3, a), b))


# --------------------------------------------------------------------------- precedence


@pytest.mark.parametrize("text, expected", [
    ("!a >= 0 & b >= 0", And((Not(a), b))),
    ("!(a >= 0 & b >= 0)", Not(And((a, b)))),
    ("a >= 0 & b >= 0 | c >= 0", Or((And((a, b)), c))),
    ("a >= 0 | b >= 0 & c >= 0", Or((a, And((b, c))))),
    ("a >= 0 -> b >= 0 | c >= 0", Implies(a, Or((b, c)))),
    ("a >= 0 | b >= 0 -> c >= 0", Implies(Or((a, b)), c)),
    ("a >= 0 & b >= 0 -> c >= 0 & d >= 0", Implies(And((a, b)), And((c, d)))),
    ("G[0,2] a >= 0 & b >= 0", And((Always(0, 2, a), b))),
    ("G[0,2] (a >= 0 & b >= 0)", Always(0, 2, And((a, b)))),
    ("F[1,2] G[0,3] !a >= 0", Eventually(1, 2, Always(0, 3, Not(a)))),
    ("a >= 0 U[0,3] b >= 0 & c >= 0", And((Until(0, 3, a, b), c))),
    ("a >= 0 & b >= 0 U[0,3] c >= 0", And((a, Until(0, 3, b, c)))),
    ("!a >= 0 U[0,3] b >= 0", Until(0, 3, Not(a), b)),
    ("G[0,1] a >= 0 U[0,3] F[0,2] b >= 0", Until(0, 3, Always(0, 1, a), Eventually(0, 2, b))),
    ("a >= 0 U[0,1] b >= 0 U[2,3] c >= 0", Until(2, 3, Until(0, 1, a, b), c)),
    ("a >= 0 U[0,1] (b >= 0 U[2,3] c >= 0)", Until(0, 1, a, Until(2, 3, b, c))),
    ("a >= 0 & (b >= 0 & c >= 0)", And((a, b, c))),
    ("(a >= 0 | b >= 0) | c >= 0", Or((a, b, c))),
    ("!!a >= 0", a),
    ("!(!(a >= 0))", a),
])
def test_precedence(text, expected):
    assert parse(text) == expected


def test_implication_is_right_associative():
    assert parse("a >= 0 -> b >= 0 -> c >= 0") == Implies(a, Implies(b, c))
    assert parse("(a >= 0 -> b >= 0) -> c >= 0") == Implies(Implies(a, b), c)
    assert str(Implies(a, Implies(b, c))) == "a >= 0 -> b >= 0 -> c >= 0"
    assert str(Implies(Implies(a, b), c)) == "(a >= 0 -> b >= 0) -> c >= 0"


@pytest.mark.parametrize("text", [
    "(a + b) >= 3",
    "((a + b)) >= 3",
    "((a + b) >= 3)",
    "(a >= 3) & b >= 1",
    "((a >= 3)) & (b + 1) >= 1",
    "((a + 1) * 2 >= 3 | (b) < 0)",
])
def test_parenthesis_can_open_arithmetic_or_formula(text):
    phi = parse(text)
    assert parse(str(phi)) == phi


def test_parenthesis_disambiguation_results():
    assert parse("(a + b) >= 3") == pred({"a": 1, "b": 1}, ">=", 3)
    assert parse("(a >= 3) & b >= 1") == And((P("a", ">=", 3), P("b", ">=", 1)))
    assert parse("((a + b) >= 3)") == pred({"a": 1, "b": 1}, ">=", 3)


# --------------------------------------------------------------------------- printing


@pytest.mark.parametrize("phi, text", [
    (pred({"gap": 2, "v": -1}, ">=", 3), "2*gap - v >= 3"),
    (pred({"v": -1, "w": Fraction(-5, 2)}, "<", Fraction(-1, 10)), "-v - 2.5*w < -0.1"),
    (pred({"x": Fraction(1, 3)}, "<=", Fraction(-2, 7)), "1/3*x <= -2/7"),
    (Pred((), ">=", Fraction(3)), "0 >= 3"),
    (TRUE, "true"),
    (FALSE, "false"),
    (Not(a), "!a >= 0"),
    (Not(And((a, b))), "!(a >= 0 & b >= 0)"),
    (And((Or((a, b)), c)), "(a >= 0 | b >= 0) & c >= 0"),
    (Or((And((a, b)), c)), "a >= 0 & b >= 0 | c >= 0"),
    (Always(0, 3, Until(1, 2, a, b)), "G[0,3] (a >= 0 U[1,2] b >= 0)"),
    (Until(1, 2, And((a, b)), Not(c)), "(a >= 0 & b >= 0) U[1,2] !c >= 0"),
    (Until(1, 2, Until(0, 1, a, b), c), "a >= 0 U[0,1] b >= 0 U[1,2] c >= 0"),
    (Until(1, 2, a, Until(0, 1, b, c)), "a >= 0 U[1,2] (b >= 0 U[0,1] c >= 0)"),
    (Eventually(2, 5, Always(0, 1, a)), "F[2,5] G[0,1] a >= 0"),
])
def test_printer_minimal_parentheses(phi, text):
    assert to_text(phi) == text
    assert str(phi) == text
    assert parse(text) == phi


@pytest.mark.parametrize("x, text", [
    (Fraction(0), "0"), (Fraction(3), "3"), (Fraction(-3), "-3"), (Fraction(1, 10), "0.1"),
    (Fraction(-5, 2), "-2.5"), (Fraction(1, 8), "0.125"), (Fraction(1, 1000), "0.001"),
    (Fraction(101, 20), "5.05"), (Fraction(1, 3), "1/3"), (Fraction(-7, 6), "-7/6"),
    (Fraction(10**20 + 1, 10**20), "1.00000000000000000001"),
])
def test_format_number(x, text):
    assert format_number(x) == text


@given(st.fractions())
def test_format_number_reads_back_exactly(x):
    assert parse(f"v >= {format_number(x)}").const == x


def test_non_normal_dataclass_formulas_print_but_parse_to_normal_form():
    # documented: the parser normalizes with conj/disj/neg/pred
    assert str(Not(Not(a))) == "!!a >= 0"
    assert parse(str(Not(Not(a)))) == a
    assert parse(str(And((And((a, b)), c)))) == And((a, b, c))
    assert parse(str(And((a, TRUE)))) == a
    assert parse(str(Pred((("x", Fraction(1)), ("x", Fraction(2))), ">=", Fraction(0))))\
        == pred({"x": 3}, ">=", 0)
    assert parse(str(Pred((("x", Fraction(0)),), ">=", Fraction(1)))) \
        == Pred((), ">=", Fraction(1))


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize("text, pos, words", [
    ("", 0, "empty formula"),
    ("   ", 3, "empty formula"),
    ("a >= 1 $", 7, "unexpected character '$'"),
    ("x ~ 1", 2, "negation is '!'"),
    ("(a >= 1", 7, "unbalanced parentheses"),
    ("((a >= 1) & b >= 0", 18, "expected ')'"),
    ("a >= 1)", 6, "no matching '('"),
    ("(a + b >= 1", 11, "expected ')'"),
    ("a >= 1 &", 8, "missing operand"),
    ("a >= 1 & | b >= 1", 9, "missing operand"),
    ("!", 1, "missing operand"),
    ("G[0,1]", 6, "after 'G[0,1]'"),
    ("x >= 1 +", 8, "missing operand"),
    ("U[0,1] a >= 1", 0, "missing left operand"),
    ("-> a >= 1", 0, "expected a formula"),
    ("G[3,1] a >= 1", 2, "a <= b"),
    ("F[1.5,2] a >= 1", 2, "non-negative integers"),
    ("G[1,2.0] a >= 1", 4, "non-negative integers"),
    ("G[-1,2] a >= 1", 2, "non-negative integers"),
    ("G[0 1] a >= 1", 4, "expected ','"),
    ("G[0,1 a >= 1", 6, "expected ']'"),
    ("G[0,x] a >= 1", 4, "upper bound"),
    ("a*b >= 1", 1, "nonlinear term"),
    ("2*(a + 1)*(b - 1) >= 1", 9, "nonlinear term"),
    ("a/b >= 1", 1, "nonlinear term"),
    ("a/(2 - 2) >= 1", 1, "division by zero"),
    ("a >= 1 b >= 1", 7, "expected an operator"),
    ("a >= 1 U b >= 1", 7, "only when followed by '[a,b]'"),
    ("a + b", 5, "expected a comparison"),
    ("a + b & c >= 1", 6, "expected a comparison"),
    ("2 gap >= 1", 2, "write '*'"),
    ("a == 1", 2, "x >= k & x <= k"),
    ("a = 1", 2, "x >= k & x <= k"),
    ("a != 1", 2, "x < k | x > k"),
    ("0 <= x <= 5", 7, "chained comparison"),
    ("2gap >= 1", 1, "write '2*gap'"),
    ("1e >= 2", 0, "exponent needs digits"),
    ("1.2.3 >= 1", 0, "malformed number"),
    ("a >= 1e100000", 5, "exponent"),
    ("a >= 1 && b >= 1", 7, "single '&'"),
    ("a >= 1 || b >= 1", 7, "single '|'"),
    ("x >= G[0,1] y >= 1", 5, "temporal operator"),
    ("(a + ) >= 1", 5, "missing operand"),
    ("()", 1, "expected a formula after '('"),
    ("a >= 1 -> ", 10, "missing operand"),
])
def test_syntax_errors_point_at_the_fault(text, pos, words):
    with pytest.raises(SpecSyntaxError) as info:
        parse(text)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.pos == pos, str(err)
    assert words in err.reason, str(err)
    caret_line = str(err).splitlines()[-1]
    assert caret_line.index("^") - 2 == pos  # the message indents the text by two spaces
    assert err.text == text


def test_deep_nesting_is_a_syntax_error_not_a_crash():
    with pytest.raises(SpecSyntaxError, match="nested too deeply"):
        parse("!" * 5000 + "a >= 0")


def test_moderate_nesting_parses():
    phi = parse("(" * 40 + "a >= 0" + ")" * 40)
    assert phi == a


def test_non_string_is_a_type_error():
    with pytest.raises(TypeError):
        parse(3)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- round trips

_NAMES = st.one_of(
    st.sampled_from(["x", "gap", "v", "vl", "G", "F", "U", "true", "false", "_a1"]),
    st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,5}", fullmatch=True),
)
_FRACTIONS = st.one_of(
    st.integers(-10**6, 10**6).map(Fraction),
    st.fractions(max_denominator=64),
    st.decimals(allow_nan=False, allow_infinity=False, places=4,
                min_value=-10**4, max_value=10**4).map(Fraction),
    st.sampled_from([Fraction(1, 3), Fraction(-2, 3), Fraction(1, 1024), Fraction(-7, 2**40),
                     Fraction(10**30 + 1, 3), Fraction(1, 10**12), Fraction(0)]),
)
_OPS = st.sampled_from([">=", ">", "<=", "<"])
_BOUNDS = st.tuples(st.integers(0, 30), st.integers(0, 30)).map(sorted)


def _smart_formulas() -> st.SearchStrategy[Formula]:
    """Formulas in normal form: built with pred/conj/disj/neg and the temporal dataclasses."""
    preds = st.builds(pred, st.lists(st.tuples(_NAMES, _FRACTIONS), max_size=4), _OPS,
                      _FRACTIONS)
    leaves = st.one_of(preds, st.just(TRUE), st.just(FALSE))

    def extend(sub):
        return st.one_of(
            sub.map(neg),
            st.lists(sub, min_size=2, max_size=4).map(lambda xs: conj(*xs)),
            st.lists(sub, min_size=2, max_size=4).map(lambda xs: disj(*xs)),
            st.builds(Implies, sub, sub),
            st.builds(lambda ab, f: Always(ab[0], ab[1], f), _BOUNDS, sub),
            st.builds(lambda ab, f: Eventually(ab[0], ab[1], f), _BOUNDS, sub),
            st.builds(lambda ab, f, g: Until(ab[0], ab[1], f, g), _BOUNDS, sub, sub),
        )

    return st.recursive(leaves, extend, max_leaves=12)


def _raw_formulas() -> st.SearchStrategy[Formula]:
    """Any dataclass shape: Not(Not(x)), And inside And, true inside Or, zero coefficients."""
    preds = st.builds(
        lambda terms, op, k: Pred(tuple(terms), op, k),
        st.lists(st.tuples(_NAMES, _FRACTIONS), max_size=4), _OPS, _FRACTIONS)
    leaves = st.one_of(preds, st.just(TRUE), st.just(FALSE))

    def extend(sub):
        return st.one_of(
            st.builds(Not, sub),
            st.lists(sub, min_size=2, max_size=4).map(lambda xs: And(tuple(xs))),
            st.lists(sub, min_size=2, max_size=4).map(lambda xs: Or(tuple(xs))),
            st.builds(Implies, sub, sub),
            st.builds(lambda ab, f: Always(ab[0], ab[1], f), _BOUNDS, sub),
            st.builds(lambda ab, f: Eventually(ab[0], ab[1], f), _BOUNDS, sub),
            st.builds(lambda ab, f, g: Until(ab[0], ab[1], f, g), _BOUNDS, sub, sub),
        )

    return st.recursive(leaves, extend, max_leaves=12)


def normalize(phi: Formula) -> Formula:
    """What the parser makes of a formula: rebuilt bottom-up with the smart constructors."""
    if isinstance(phi, BoolConst):
        return phi
    if isinstance(phi, Pred):
        return pred(phi.terms, phi.op, phi.const)
    if isinstance(phi, Not):
        return neg(normalize(phi.arg))
    if isinstance(phi, And):
        return conj(*map(normalize, phi.args))
    if isinstance(phi, Or):
        return disj(*map(normalize, phi.args))
    if isinstance(phi, Implies):
        return Implies(normalize(phi.lhs), normalize(phi.rhs))
    if isinstance(phi, Always):
        return Always(phi.a, phi.b, normalize(phi.arg))
    if isinstance(phi, Eventually):
        return Eventually(phi.a, phi.b, normalize(phi.arg))
    assert isinstance(phi, Until)
    return Until(phi.a, phi.b, normalize(phi.lhs), normalize(phi.rhs))


_FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@_FAST
@given(_smart_formulas())
def test_round_trip_is_exact_for_normal_formulas(phi):
    assert parse(str(phi)) == phi


@_FAST
@given(_raw_formulas())
def test_round_trip_of_any_dataclass_formula_is_its_normal_form(phi):
    text = str(phi)
    parsed = parse(text)
    assert parsed == normalize(phi)
    assert parse(str(parsed)) == parsed  # parse(str(parse(s))) == parse(s)
    assert str(parse(str(parsed))) == str(parsed)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(
    ["x", "2", "(", ")", "+", "-", "*", "/", ">=", "<", "&", "|", "->", "!", "G[0,1]",
     "U[1,2]", "true", "1/3", "0.5", "==", ",", "[", "]", "$"]), max_size=12))
def test_garbage_never_crashes(tokens):
    text = " ".join(tokens)
    try:
        phi = parse(text)
    except SpecSyntaxError as err:
        assert 0 <= err.pos <= len(text)
    else:
        assert parse(str(phi)) == phi
