"""Formulas back to text, in the syntax :func:`synth.parser.parse` reads.

:func:`to_text` is what ``str(phi)`` returns (registered with
:func:`synth.stl.register_printer` when this module is imported; the AST does not import
it). Its output parses back to an equal formula,
``parse(to_text(phi)) == phi``, for every formula in normal form (built with the smart
constructors :func:`~synth.stl.conj`, :func:`~synth.stl.disj`, :func:`~synth.stl.neg` and
:func:`~synth.stl.pred`, or by :func:`~synth.parser.parse`). The parser normalizes as those
constructors do, so a formula built directly from the dataclasses with a non-normal shape
(``Not(Not(x))``, an ``And`` nested in an ``And``, ``true`` inside an ``And``, a predicate with a
zero or repeated coefficient) prints faithfully but parses back to its normal form.

Parentheses are minimal for the precedence, tightest first:

* atoms: a predicate ``2*gap - v >= 3``, ``true``, ``false``, ``( ... )``;
* prefix ``!``, ``G[a,b]``, ``F[a,b]``, applied to the next unary expression: ``!G[0,3] x >= 1``;
* binary ``U[a,b]``, left associative: ``p U[0,3] q U[1,2] r`` is ``(p U[0,3] q) U[1,2] r``;
* n-ary ``&``, then n-ary ``|``;
* binary ``->``, right associative: ``a -> b -> c`` is ``a -> (b -> c)``.

A predicate is an atom, so ``G[1,10] vl >= 0`` means ``G[1,10] (vl >= 0)``.

Numbers are exact: a :class:`~fractions.Fraction` whose denominator has no prime factors but 2
and 5 prints as a decimal (``0.1``, ``-2.5``, ``3``), any other as ``p/q`` (``1/3``), which the
parser reads back as an exact division.
"""

from __future__ import annotations

from fractions import Fraction

from .stl import (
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
    register_printer,
)
from .visitor import FormulaVisitor

__all__ = ["format_number", "to_text"]

# binding strength, loosest first
_IMPLIES, _OR, _AND, _UNTIL, _UNARY, _ATOM = range(1, 7)


def format_number(x: Fraction) -> str:
    """The exact text of a rational: ``0.1``, ``-2.5``, ``3`` or ``-1/3``.

    Parameters
    ----------
    x : Fraction
        Any rational.

    Returns
    -------
    str
        A decimal when ``x.denominator`` is ``2**i * 5**j``, else ``p/q``; either way
        ``Fraction(text) == x`` (for the decimal form) and the parser reads it back exactly.
    """
    x = Fraction(x)
    n, d = x.numerator, x.denominator
    if d == 1:
        return str(n)
    i = j = 0
    r = d
    while r % 2 == 0:
        r //= 2
        i += 1
    while r % 5 == 0:
        r //= 5
        j += 1
    if r != 1:
        return f"{n}/{d}"
    k = max(i, j)
    digits = str(abs(n) * 10**k // d).rjust(k + 1, "0")
    whole, frac = digits[:-k], digits[-k:].rstrip("0")
    return ("-" if n < 0 else "") + whole + ("." + frac if frac else "")


def to_text(phi: Formula) -> str:
    """The formula as text that :func:`synth.parser.parse` reads back to an equal formula.

    >>> from synth.stl import pred, G
    >>> to_text(G(0, 5, pred({"gap": 2, "v": -1}, ">=", 3)))
    'G[0,5] 2*gap - v >= 3'
    """
    return _PRINTER.visit(phi)[0]


class _Printer(FormulaVisitor):
    """``visit(phi)``: ``(text, precedence)`` of a node."""

    __slots__ = ()

    def wrap(self, phi: Formula, need: int) -> str:
        text, prec = self.visit(phi)
        return f"({text})" if prec < need else text

    def visit_bool_const(self, phi: BoolConst) -> tuple[str, int]:
        return ("true" if phi.value else "false"), _ATOM

    def visit_pred(self, phi: Pred) -> tuple[str, int]:
        parts: list[str] = []
        for name, c in phi.terms:
            mag = abs(c)
            body = name if mag == 1 else f"{format_number(mag)}*{name}"
            if not parts:
                parts.append(f"-{body}" if c < 0 else body)
            else:
                parts.append(f"{'-' if c < 0 else '+'} {body}")
        lhs = " ".join(parts) if parts else "0"
        return f"{lhs} {phi.op} {format_number(phi.const)}", _ATOM

    def visit_not(self, phi: Not) -> tuple[str, int]:
        return "!" + self.wrap(phi.arg, _UNARY), _UNARY

    def visit_always(self, phi: Always) -> tuple[str, int]:
        return f"G[{phi.a},{phi.b}] {self.wrap(phi.arg, _UNARY)}", _UNARY

    def visit_eventually(self, phi: Eventually) -> tuple[str, int]:
        return f"F[{phi.a},{phi.b}] {self.wrap(phi.arg, _UNARY)}", _UNARY

    def visit_until(self, phi: Until) -> tuple[str, int]:
        # left associative: a U b U c is (a U b) U c, so only the right operand of an Until
        # that is itself an Until needs parentheses
        lhs = self.wrap(phi.lhs, _UNTIL)
        rhs = self.wrap(phi.rhs, _UNARY)
        return f"{lhs} U[{phi.a},{phi.b}] {rhs}", _UNTIL

    def visit_and(self, phi: And) -> tuple[str, int]:
        return " & ".join(self.wrap(a, _UNTIL) for a in phi.args), _AND

    def visit_or(self, phi: Or) -> tuple[str, int]:
        return " | ".join(self.wrap(a, _AND) for a in phi.args), _OR

    def visit_implies(self, phi: Implies) -> tuple[str, int]:
        # right associative: a -> b -> c is a -> (b -> c)
        return f"{self.wrap(phi.lhs, _OR)} -> {self.wrap(phi.rhs, _IMPLIES)}", _IMPLIES


_PRINTER = _Printer()

register_printer(to_text)
