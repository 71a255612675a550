"""The STL formula AST (paper Sec. 2.2, grammar of Eq. robust_STL, extended with Until).

Formulas are frozen, slotted dataclasses. The core is small:

* :class:`Pred` -- a linear predicate ``sum_i c_i * s_i  OP  k`` over named signals,
  ``OP`` one of ``>= > <= <``; coefficients and constant are exact :class:`~fractions.Fraction`.
* :data:`TRUE`, :data:`FALSE`, :class:`Not`, :class:`And`, :class:`Or`, :class:`Implies`.
* :class:`Always` ``G[a,b]``, :class:`Eventually` ``F[a,b]``, :class:`Until` ``U[a,b]`` with
  integer step bounds ``0 <= a <= b``. Temporal nodes are never unrolled in the AST, so the
  robustness, SMT and Lipschitz code all see the structure.

Build formulas with the operators ``&``, ``|``, ``~`` and ``>>`` (implication), or with the smart
constructors :func:`conj`, :func:`disj`, :func:`neg`, which flatten nested ``And``/``Or`` and absorb
``true``/``false``. The dataclass constructors themselves never simplify.

The AST is syntax only: it imports no semantics. Every walker (robustness, the reference and
exact semantics, the SMT encodings, the printer, and the structural walks below: horizon,
read times, NNF) is a :class:`synth.visitor.FormulaVisitor` with one case per node type;
:data:`NODE_TYPES` lists the node types.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from numbers import Rational, Real

from .errors import InputError, InputTypeError
from .visitor import FormulaVisitor, register_nodes

Number = int | float | Fraction | str

OPS = (">=", ">", "<=", "<")
_FLIP = {">=": "<", ">": "<=", "<=": ">", "<": ">="}
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")

# ``str(phi)``: the text printer, :func:`synth.printer.to_text`, which ``synth.printer``
# registers when it is imported (``import synth`` does): the AST does not depend on its
# syntax. Until then (only while ``synth`` itself is being imported) ``repr`` stands in.
_text_printer: list[Callable[[Formula], str]] = [repr]


def register_printer(printer: Callable[[Formula], str]) -> None:
    """Make ``str(phi)`` return ``printer(phi)`` (:mod:`synth.printer` registers
    :func:`~synth.printer.to_text`)."""
    _text_printer[0] = printer


def to_fraction(x: Number) -> Fraction:
    """An exact rational for ``x``.

    Floats go through their shortest ``repr`` so that ``0.1`` becomes ``1/10`` (the number the
    user wrote), not the binary float 3602879701896397/2**55. NaN and infinities are rejected.
    """
    if isinstance(x, Fraction):
        return x
    if isinstance(x, bool):
        raise InputTypeError(f"expected a number, got the bool {x!r}")
    if isinstance(x, Rational):
        return Fraction(int(x.numerator), int(x.denominator))
    if isinstance(x, Real):
        xf = float(x)
        if xf != xf or xf in (float("inf"), float("-inf")):
            raise InputError(f"expected a finite number, got {x!r}")
        return Fraction(repr(xf))
    if isinstance(x, str):
        _check_number_text(x)
        try:
            return Fraction(x)
        except (ValueError, ZeroDivisionError) as exc:
            raise InputError(f"expected a number, got {_short(x)}") from exc
    # numpy scalars and the like
    try:
        return to_fraction(float(x))
    except (TypeError, ValueError) as exc:
        raise InputTypeError(f"expected a number, got {type(x).__name__} {x!r}") from exc


#: The longest number text :func:`to_fraction` reads, and the largest decimal exponent: far
#: beyond every accepted magnitude (1e9) and resolution, and small enough that the exact
#: rational is cheap (``Fraction("1e999999999")`` would build a billion-digit integer).
MAX_NUMBER_TEXT = 1000
MAX_EXPONENT = 400
_EXPONENT = re.compile(r"[eE]\s*([+-]?\d+)\s*$")


def _check_number_text(x: str) -> None:
    """Refuse number text whose exact value would be too costly to build (a hang, not an
    answer): longer than :data:`MAX_NUMBER_TEXT`, or a decimal exponent beyond
    :data:`MAX_EXPONENT` in size."""
    if len(x) > MAX_NUMBER_TEXT:
        raise InputError(f"expected a number of at most {MAX_NUMBER_TEXT} characters, got "
                         f"{len(x)} characters ({_short(x)})")
    m = _EXPONENT.search(x)
    if m and abs(int(m.group(1)[:12])) > MAX_EXPONENT:
        big = not m.group(1).startswith("-")
        raise InputError(f"expected a number, got {_short(x)}: its exponent is out of range "
                         f"(|e| <= {MAX_EXPONENT}){'; too large' if big else ''}")


def _short(x: str) -> str:
    text = repr(x)
    return text if len(text) <= 60 else text[:57] + "..."


class Formula:
    """Base class of every STL node. Supports ``&``, ``|``, ``~`` and ``>>`` (implies)."""

    __slots__ = ()

    def __and__(self, other: Formula) -> Formula:
        return conj(self, other)

    def __or__(self, other: Formula) -> Formula:
        return disj(self, other)

    def __invert__(self) -> Formula:
        return neg(self)

    def __rshift__(self, other: Formula) -> Formula:
        return Implies(self, other)

    def __str__(self) -> str:
        return _text_printer[0](self)

    def children(self) -> tuple[Formula, ...]:
        return ()


@dataclass(frozen=True, slots=True)
class BoolConst(Formula):
    value: bool

    def __repr__(self) -> str:
        return "TRUE" if self.value else "FALSE"


TRUE = BoolConst(True)
FALSE = BoolConst(False)


@dataclass(frozen=True, slots=True)
class Pred(Formula):
    """``sum(c * s for s, c in terms)  op  const``; robustness ``lhs - const`` for ``>=``/``>``
    and ``const - lhs`` for ``<=``/``<`` (Eq. robust_STL, with mu linear)."""

    terms: tuple[tuple[str, Fraction], ...]
    op: str
    const: Fraction = Fraction(0)

    def __post_init__(self) -> None:
        if self.op not in OPS:
            raise InputError(f"unknown comparison {self.op!r}; expected one of {', '.join(OPS)}")
        for name, c in self.terms:
            if not isinstance(name, str) or not _NAME.match(name):
                raise InputError(f"bad signal name {name!r}; expected [A-Za-z_][A-Za-z0-9_]*")
            if not isinstance(c, Fraction):
                raise InputTypeError(f"coefficient of {name!r} must be a Fraction; use pred()")
        if not isinstance(self.const, Fraction):
            raise InputTypeError("constant must be a Fraction; use pred()")

    @property
    def signals(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.terms)

    @property
    def sign(self) -> int:
        """+1 when robustness is ``lhs - const`` (``>=``, ``>``), -1 otherwise."""
        return 1 if self.op in (">=", ">") else -1

    @property
    def strict(self) -> bool:
        return self.op in (">", "<")

    def negated(self) -> Pred:
        """The complementary predicate (``!(x >= 3)`` is ``x < 3``), same robustness up to sign."""
        return Pred(self.terms, _FLIP[self.op], self.const)


@dataclass(frozen=True, slots=True)
class Not(Formula):
    arg: Formula

    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)


@dataclass(frozen=True, slots=True)
class And(Formula):
    args: tuple[Formula, ...]

    def __post_init__(self) -> None:
        if len(self.args) < 2:
            raise InputError("And needs at least two operands; use conj()")

    def children(self) -> tuple[Formula, ...]:
        return self.args


@dataclass(frozen=True, slots=True)
class Or(Formula):
    args: tuple[Formula, ...]

    def __post_init__(self) -> None:
        if len(self.args) < 2:
            raise InputError("Or needs at least two operands; use disj()")

    def children(self) -> tuple[Formula, ...]:
        return self.args


@dataclass(frozen=True, slots=True)
class Implies(Formula):
    lhs: Formula
    rhs: Formula

    def children(self) -> tuple[Formula, ...]:
        return (self.lhs, self.rhs)


def _check_interval(a: int, b: int) -> None:
    ints = all(isinstance(x, int) and not isinstance(x, bool) for x in (a, b))
    if not ints:
        raise InputTypeError(f"temporal bounds must be integers, got [{a!r},{b!r}]")
    if not 0 <= a <= b:
        raise InputError(f"temporal bounds must satisfy 0 <= a <= b, got [{a},{b}]")


@dataclass(frozen=True, slots=True)
class Always(Formula):
    """``G[a,b] arg``: min of arg's robustness over steps t+a..t+b."""

    a: int
    b: int
    arg: Formula

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b)

    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)


@dataclass(frozen=True, slots=True)
class Eventually(Formula):
    """``F[a,b] arg``: max of arg's robustness over steps t+a..t+b."""

    a: int
    b: int
    arg: Formula

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b)

    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)


@dataclass(frozen=True, slots=True)
class Until(Formula):
    """``lhs U[a,b] rhs``: max over t' in t+a..t+b of
    min(rho(rhs, t'), min over t'' in t..t'-1 of rho(lhs, t''))."""

    a: int
    b: int
    lhs: Formula
    rhs: Formula

    def __post_init__(self) -> None:
        _check_interval(self.a, self.b)

    def children(self) -> tuple[Formula, ...]:
        return (self.lhs, self.rhs)


# --------------------------------------------------------------------------- constructors


def pred(coeffs: Mapping[str, Number] | Iterable[tuple[str, Number]], op: str,
         const: Number = 0) -> Pred:
    """A linear predicate from ``{name: coeff}``; like names are summed, zero terms dropped.

    >>> str(pred({"gap": 2, "v": -1}, ">=", 3))
    '2*gap - v >= 3'
    """
    items = coeffs.items() if isinstance(coeffs, Mapping) else coeffs
    acc: dict[str, Fraction] = {}
    for name, c in items:
        acc[name] = acc.get(name, Fraction(0)) + to_fraction(c)
    terms = tuple((n, c) for n, c in acc.items() if c != 0)
    return Pred(terms, op, to_fraction(const))


def var(name: str) -> Term:
    """A linear term for building predicates with Python operators: ``var("gap") >= 5``."""
    return Term({name: Fraction(1)}, Fraction(0))


@dataclass(frozen=True)
class Term:
    """A linear expression ``sum c_i s_i + k`` used only to build :class:`Pred` by operators."""

    coeffs: dict = field(default_factory=dict)
    offset: Fraction = Fraction(0)

    def _lift(self, other) -> Term:
        if isinstance(other, Term):
            return other
        return Term({}, to_fraction(other))

    def __add__(self, other) -> Term:
        o = self._lift(other)
        c = dict(self.coeffs)
        for n, v in o.coeffs.items():
            c[n] = c.get(n, Fraction(0)) + v
        return Term(c, self.offset + o.offset)

    __radd__ = __add__

    def __neg__(self) -> Term:
        return Term({n: -v for n, v in self.coeffs.items()}, -self.offset)

    def __sub__(self, other) -> Term:
        return self + (-self._lift(other))

    def __rsub__(self, other) -> Term:
        return self._lift(other) + (-self)

    def __mul__(self, k) -> Term:
        f = to_fraction(k)
        return Term({n: v * f for n, v in self.coeffs.items()}, self.offset * f)

    __rmul__ = __mul__

    def _cmp(self, other, op: str) -> Pred:
        d = self - self._lift(other)
        return pred(d.coeffs, op, -d.offset)

    def __ge__(self, other) -> Pred:  # type: ignore[override]
        return self._cmp(other, ">=")

    def __gt__(self, other) -> Pred:  # type: ignore[override]
        return self._cmp(other, ">")

    def __le__(self, other) -> Pred:  # type: ignore[override]
        return self._cmp(other, "<=")

    def __lt__(self, other) -> Pred:  # type: ignore[override]
        return self._cmp(other, "<")


def conj(*args: Formula) -> Formula:
    """Smart ``&``: flattens nested And, drops ``true``, absorbs into ``false``."""
    flat: list[Formula] = []
    for f in args:
        if not isinstance(f, Formula):
            raise InputTypeError(f"expected a Formula, got {type(f).__name__}")
        if f == FALSE:
            return FALSE
        if f == TRUE:
            continue
        flat.extend(f.args if isinstance(f, And) else (f,))
    if not flat:
        return TRUE
    return flat[0] if len(flat) == 1 else And(tuple(flat))


def disj(*args: Formula) -> Formula:
    """Smart ``|``: flattens nested Or, drops ``false``, absorbs into ``true``."""
    flat: list[Formula] = []
    for f in args:
        if not isinstance(f, Formula):
            raise InputTypeError(f"expected a Formula, got {type(f).__name__}")
        if f == TRUE:
            return TRUE
        if f == FALSE:
            continue
        flat.extend(f.args if isinstance(f, Or) else (f,))
    if not flat:
        return FALSE
    return flat[0] if len(flat) == 1 else Or(tuple(flat))


def neg(f: Formula) -> Formula:
    """Smart ``!``: ``!!f`` is ``f``, ``!true`` is ``false``."""
    if isinstance(f, Not):
        return f.arg
    if isinstance(f, BoolConst):
        return FALSE if f.value else TRUE
    return Not(f)


def G(a: int, b: int, f: Formula) -> Always:
    return Always(a, b, f)


def F(a: int, b: int, f: Formula) -> Eventually:
    return Eventually(a, b, f)


def U(a: int, b: int, lhs: Formula, rhs: Formula) -> Until:
    return Until(a, b, lhs, rhs)


# --------------------------------------------------------------------------- structure

NODE_TYPES = register_nodes(BoolConst, Pred, Not, And, Or, Implies, Always, Eventually, Until)


class _Horizon(FormulaVisitor):
    """``visit(phi)``: the steps past ``t`` that ``rho(phi, t)`` reads."""

    __slots__ = ()

    def visit_pred(self, phi: Pred) -> int:
        return 0

    visit_bool_const = visit_pred

    def visit_always(self, phi: Always | Eventually) -> int:
        return phi.b + self.visit(phi.arg)

    visit_eventually = visit_always

    def visit_until(self, phi: Until) -> int:
        # the left side is read at t .. t+b-1 only (not at all when b = 0), as _Reads says
        rhs = phi.b + self.visit(phi.rhs)
        return max(rhs, phi.b - 1 + self.visit(phi.lhs)) if phi.b > 0 else rhs

    def visit_formula(self, phi: Formula) -> int:
        return max((self.visit(c) for c in phi.children()), default=0)


_HORIZON = _Horizon()


def horizon(phi: Formula) -> int:
    """Steps past ``t`` that ``rho(phi, t)`` reads: 0 for predicates, ``b + h(arg)`` for
    ``G[a,b]``/``F[a,b]``, ``max(b + h(rhs), b - 1 + h(lhs))`` for ``U[a,b]`` (the left side
    is read before the right one holds: at ``t .. t+b-1``; only ``b + h(rhs)`` when ``b =
    0``). The largest of :func:`last_reads`, so a formula fits a run exactly when its reads
    do (``tests/synth/test_reads.py`` checks this against the semantics' own reads)."""
    return _HORIZON.visit(phi)


class _Predicates(FormulaVisitor):
    """``visit(phi, out)``: append every predicate occurrence to ``out``, left to right."""

    __slots__ = ()

    def visit_pred(self, phi: Pred, out: list[Pred]) -> None:
        out.append(phi)

    def visit_formula(self, phi: Formula, out: list[Pred]) -> None:
        for c in phi.children():
            self.visit(c, out)


def signals(phi: Formula) -> set[str]:
    """The names of all signals the formula reads."""
    return {name for p in predicates(phi) for name in p.signals}


def predicates(phi: Formula) -> list[Pred]:
    """Every predicate occurrence (with repeats), left to right."""
    out: list[Pred] = []
    _Predicates().visit(phi, out)
    return out


class _Reads(FormulaVisitor):
    """``visit(f, lo, hi)``, ``f`` evaluated at every step in ``lo..hi``: calls
    ``record(pred, lo, hi)`` for each predicate with the steps at which it is read."""

    __slots__ = ("record",)

    def __init__(self, record: Callable[[Pred, int, int], None]):
        self.record = record

    def visit_pred(self, f: Pred, lo: int, hi: int) -> None:
        self.record(f, lo, hi)

    def visit_always(self, f: Always | Eventually, lo: int, hi: int) -> None:
        self.visit(f.arg, lo + f.a, hi + f.b)

    visit_eventually = visit_always

    def visit_until(self, f: Until, lo: int, hi: int) -> None:
        self.visit(f.rhs, lo + f.a, hi + f.b)
        if f.b > 0:
            self.visit(f.lhs, lo, hi + f.b - 1)

    def visit_formula(self, f: Formula, lo: int, hi: int) -> None:
        for c in f.children():
            self.visit(c, lo, hi)


def read_times(phi: Formula, t: int = 0) -> dict[Pred, set[int]]:
    """For each predicate, the absolute steps at which ``rho(phi, t)`` may evaluate it.

    Used for per-signal horizon checks and the Lipschitz bound (only predicates at the times
    they are actually read contribute)."""
    out: dict[Pred, set[int]] = {}

    def record(p: Pred, lo: int, hi: int) -> None:
        out.setdefault(p, set()).update(range(lo, hi + 1))

    _Reads(record).visit(phi, t, t)
    return out


def last_reads(phi: Formula, t: int = 0) -> dict[Pred, int]:
    """For each predicate, the last absolute step at which ``rho(phi, t)`` reads it (the
    maximum of :func:`read_times`, computed without walking the steps)."""
    out: dict[Pred, int] = {}

    def record(p: Pred, lo: int, hi: int) -> None:
        out[p] = max(out.get(p, hi), hi)

    _Reads(record).visit(phi, t, t)
    return out


def nnf(phi: Formula) -> Formula:
    """Negation normal form: no ``Implies``, and ``Not`` only directly above an ``Until`` (the
    core has no Until dual); negated predicates become their complement (``!(x >= 3)`` is
    ``x < 3``). Robustness is preserved exactly: ``rho(nnf(phi)) == rho(phi)`` (negation is -1
    times, and min/max are dual)."""
    return _NNF.visit(phi, False)


class _Nnf(FormulaVisitor):
    """``visit(f, negate)``: the NNF of ``f``, or of ``!f`` when ``negate``."""

    __slots__ = ()

    def visit_bool_const(self, f: BoolConst, negate: bool) -> Formula:
        return neg(f) if negate else f

    def visit_pred(self, f: Pred, negate: bool) -> Formula:
        return f.negated() if negate else f

    def visit_not(self, f: Not, negate: bool) -> Formula:
        return self.visit(f.arg, not negate)

    def visit_implies(self, f: Implies, negate: bool) -> Formula:
        return self.visit(Or((Not(f.lhs), f.rhs)), negate)

    def visit_and(self, f: And, negate: bool) -> Formula:
        parts = [self.visit(c, negate) for c in f.args]
        return disj(*parts) if negate else conj(*parts)

    def visit_or(self, f: Or, negate: bool) -> Formula:
        parts = [self.visit(c, negate) for c in f.args]
        return conj(*parts) if negate else disj(*parts)

    def visit_always(self, f: Always, negate: bool) -> Formula:
        inner = self.visit(f.arg, negate)
        return Eventually(f.a, f.b, inner) if negate else Always(f.a, f.b, inner)

    def visit_eventually(self, f: Eventually, negate: bool) -> Formula:
        inner = self.visit(f.arg, negate)
        return Always(f.a, f.b, inner) if negate else Eventually(f.a, f.b, inner)

    def visit_until(self, f: Until, negate: bool) -> Formula:
        # rho(!(p U q)) = -max_k min(q_k, min_{j<k} p_j) = min_k max(-q_k, max_{j<k} -p_j):
        # no Until dual in the core, so keep the negation on top of the Until in NNF form.
        body = Until(f.a, f.b, self.visit(f.lhs, False), self.visit(f.rhs, False))
        return Not(body) if negate else body


_NNF = _Nnf()
