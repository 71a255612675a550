"""Text to STL formulas: a hand-written tokenizer and recursive-descent parser.

:func:`parse` reads the syntax that :func:`synth.printer.to_text` (and so ``str(phi)``) writes.
Every fault raises :class:`~synth.errors.SpecSyntaxError` (a ``ValueError``) whose message says
what was expected and shows the text with a caret under the offending token.

Grammar
-------
Tightest binding first::

    formula   ::= or ( "->" formula )?                 (* right associative *)
    or        ::= and ( "|" and )*
    and       ::= until ( "&" until )*
    until     ::= unary ( "U" interval unary )*        (* left associative *)
    unary     ::= "!" unary | "G" interval unary | "F" interval unary | primary
    primary   ::= "true" | "false" | "(" formula ")" | predicate
    interval  ::= "[" INT "," INT "]"                  (* 0 <= a <= b, plain integers *)
    predicate ::= expr CMP expr                        (* CMP: < <= > >= *)
    expr      ::= term ( ("+" | "-") term )*
    term      ::= factor ( ("*" | "/") factor )*       (* must stay linear *)
    factor    ::= "-" factor | NUMBER | NAME | "(" expr ")"

* ``NUMBER`` is an integer, a decimal or scientific literal (``3``, ``0.1``, ``.5``, ``1e-3``,
  ``2.5E+2``), read exactly as a :class:`~fractions.Fraction` (``0.1`` is ``1/10``).
  Exponents are limited to ``|e| <= 1000``.
* **Rational literals (an extension).** ``/`` divides by a constant, so ``1/3`` is the exact
  rational one third and ``-1/3*x`` is ``-x/3``; this is how the printer writes rationals
  whose denominators are not of the form ``2**i * 5**j``. Dividing by an expression that
  contains a signal, or by zero, is an error.
* ``*`` needs a constant on at least one side (``2*gap``, ``gap*2``, ``2*(a - b)``); a product
  of two signal expressions is a "nonlinear term" error.
* A predicate is normalized with :func:`synth.stl.pred`: everything moves to the left, the
  constant to the right (``gap >= v + 5`` is ``gap - v >= 5``), like signals are summed,
  zero terms dropped, terms kept in order of first appearance. ``==``, ``!=`` and chained
  comparisons (``0 <= x <= 5``) are errors that say what to write instead.
* ``&`` and ``|`` build with :func:`~synth.stl.conj` / :func:`~synth.stl.disj` (flattened,
  ``true``/``false`` absorbed) and ``!`` with :func:`~synth.stl.neg` (``!!a`` is ``a``).
  So ``parse`` returns formulas in normal form; ``parse(str(phi)) == phi`` for every
  normal-form ``phi``.
* A predicate is an atom: ``G[0,5] x >= 1`` is ``G[0,5] (x >= 1)`` and ``!x >= 1`` is
  ``!(x >= 1)``. Prefix operators apply to the next unary expression: ``G[0,5] a & b`` is
  ``(G[0,5] a) & b``, ``!a U[0,2] b`` is ``(!a) U[0,2] b``.
* A ``(`` where a formula may start is first tried as the start of an arithmetic predicate
  (``(a + b) >= 3``) and, if that fails, as a parenthesized formula (``(a >= 3) & b >= 1``).
  No text is valid both ways.

Names and keywords
------------------
Names are ``[A-Za-z_][A-Za-z0-9_]*``. Keywords are contextual, so any name can be a signal:

* ``G``, ``F`` and ``U`` are temporal operators exactly when the next token is ``[``; a signal
  may be called ``G`` or ``U`` (``G >= 1``, ``2*U``), it is just never followed by ``[``.
* ``true`` and ``false`` are the Boolean constants where a formula is expected, unless the next
  token is an arithmetic or comparison operator (``true >= 1`` compares a signal named
  ``true``); inside arithmetic they are always signal names.

Limits
------
* At most ``MAX_FORMULA_CHARS`` (10000) characters (:mod:`synth.validate`: parsing runs before
  any budget exists); longer text is a ``SpecSyntaxError`` naming its length, at once.
* Nesting is bounded by Python's recursion limit (about 100 nested parentheses, a few hundred
  prefix operators); deeper input raises ``SpecSyntaxError("formula nested too deeply")``.
* Positions are character offsets into ``text``; the caret rendering assumes one line.
* There are no unbounded operators (``G`` without an interval) and no past-time operators.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from fractions import Fraction

from .errors import InputTypeError, SpecSyntaxError
from .stl import (
    FALSE,
    MAX_NUMBER_TEXT,
    TRUE,
    Always,
    Eventually,
    Formula,
    Implies,
    Until,
    conj,
    disj,
    neg,
    pred,
)
from .validate import MAX_FORMULA_CHARS, MAX_WINDOW

__all__ = ["parse"]

_CMP = ("<", "<=", ">", ">=")
_ARITH_OR_CMP = frozenset({"+", "-", "*", "/", "<", "<=", ">", ">=", "==", "!=", "="})
# longest first, so that "->" wins over "-" and ">=" over ">"
_SYMBOLS = ("->", "<=", ">=", "==", "!=", "&&", "||", "<", ">", "=", "!", "&", "|", "+", "-",
            "*", "/", "(", ")", "[", "]", ",")
_NUMBER = re.compile(r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE]([+-]?\d+))?", re.ASCII)
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_INT = re.compile(r"\d+\Z", re.ASCII)
_SPACE = re.compile(r"\s+")
_SYM = re.compile("|".join(re.escape(sym) for sym in _SYMBOLS))  # in _SYMBOLS' order
_MAX_EXPONENT = 1000
_MAX_LITERAL = 1e300
_CHAR_HINTS = {
    "~": "; negation is '!'",
    "^": "; conjunction is '&'",
    "'": "; signal names are not quoted",
    '"': "; signal names are not quoted",
}


@dataclass(frozen=True, slots=True)
class _Token:
    kind: str  # "num", "name", "sym" or "eof"
    text: str
    pos: int
    value: Fraction | None = None

    def describe(self) -> str:
        if self.kind == "eof":
            return "the end of the formula"
        if self.kind == "num":
            return f"the number {self.text!r}"
        if self.kind == "name":
            return f"the name {self.text!r}"
        return repr(self.text)


def _tokenize(text: str) -> list[_Token]:
    toks: list[_Token] = []
    i, n = 0, len(text)
    while i < n:
        ch = text[i]
        if ch.isspace():
            i = _SPACE.match(text, i).end()
            continue
        m = _NUMBER.match(text, i) if ch.isdigit() or ch == "." else None
        if m:
            j = m.end()
            if j < n and (text[j].isalnum() or text[j] in "_."):
                k = j
                while k < n and (text[k].isalnum() or text[k] in "_."):
                    k += 1
                if text[j] in "eE" and k == j + 1:
                    raise SpecSyntaxError(
                        f"malformed number {text[i:k]!r}: an exponent needs digits, "
                        f"as in 1e-3", text, i)
                if text[j] == "." or text[j].isdigit():
                    raise SpecSyntaxError(f"malformed number {text[i:k]!r}", text, i)
                raise SpecSyntaxError(
                    f"a number cannot be followed directly by a name: write "
                    f"'{m.group()}*{text[j:k]}' for a product", text, j)
            if len(m.group()) > MAX_NUMBER_TEXT:
                raise SpecSyntaxError(
                    f"the number {m.group()[:20]}... has {len(m.group())} characters, more "
                    f"than {MAX_NUMBER_TEXT}", text, i)
            if m.group(1) is not None and abs(int(m.group(1)[:12])) > _MAX_EXPONENT:
                raise SpecSyntaxError(
                    f"exponent of {m.group()!r} is too large (at most {_MAX_EXPONENT} in size)",
                    text, i)
            g = m.group()
            value = Fraction(int(g)) if g.isdigit() else Fraction(g)
            if abs(value) > _MAX_LITERAL:
                raise SpecSyntaxError(
                    f"the number {m.group()!r} is too large: at most {_MAX_LITERAL:g} in size "
                    f"(float arithmetic overflows past 1.8e308)", text, i)
            toks.append(_Token("num", m.group(), i, value))
            i = j
            continue
        m = _NAME.match(text, i)
        if m:
            toks.append(_Token("name", m.group(), i))
            i = m.end()
            continue
        m = _SYM.match(text, i)
        if m:
            toks.append(_Token("sym", m.group(), i))
            i = m.end()
        else:
            hint = _CHAR_HINTS.get(ch, "")
            raise SpecSyntaxError(f"unexpected character {ch!r}{hint}", text, i)
    toks.append(_Token("eof", "", n))
    return toks


@dataclass(slots=True)
class _Lin:
    """A linear expression ``sum coeffs[s] * s + const`` (insertion order = first appearance)."""

    coeffs: dict[str, Fraction] = field(default_factory=dict)
    const: Fraction = Fraction(0)

    @property
    def is_const(self) -> bool:
        return all(c == 0 for c in self.coeffs.values())

    def scale(self, k: Fraction) -> _Lin:
        return _Lin({s: c * k for s, c in self.coeffs.items()}, self.const * k)

    def plus(self, other: _Lin, sign: int) -> _Lin:
        out = dict(self.coeffs)
        for s, c in other.coeffs.items():
            out[s] = out.get(s, Fraction(0)) + sign * c
        return _Lin(out, self.const + sign * other.const)


class _Parser:
    def __init__(self, text: str):
        self.text = text
        self.toks = _tokenize(text)
        self.i = 0

    # ------------------------------------------------------------------ helpers

    @property
    def cur(self) -> _Token:
        return self.toks[self.i]

    def peek(self, k: int = 1) -> _Token:
        return self.toks[min(self.i + k, len(self.toks) - 1)]

    def at(self, sym: str) -> bool:
        t = self.cur
        return t.kind == "sym" and t.text == sym

    def at_temporal(self, name: str | None = None) -> bool:
        t, nxt = self.cur, self.peek()
        return (t.kind == "name" and t.text in ("G", "F", "U")
                and (name is None or t.text == name)
                and nxt.kind == "sym" and nxt.text == "[")

    def error(self, message: str, tok: _Token | None = None) -> SpecSyntaxError:
        return SpecSyntaxError(message, self.text, (tok or self.cur).pos)

    def expect(self, sym: str, what: str) -> _Token:
        if not self.at(sym):
            raise self.error(f"expected {what}, found {self.cur.describe()}")
        t = self.cur
        self.i += 1
        return t

    def _after(self) -> str:
        """`` after 'tok'`` for the token before the current one ('G[0,1]' for an interval)."""
        if self.i == 0:
            return ""
        prev = self.toks[self.i - 1]
        if prev.text == "]" and self.i >= 6 and self.at_temporal_at(self.i - 6):
            return f" after '{self.toks[self.i - 6].text}[{self.toks[self.i - 4].text}," \
                   f"{self.toks[self.i - 2].text}]'"
        return f" after {prev.text!r}"

    def at_temporal_at(self, j: int) -> bool:
        t, nxt = self.toks[j], self.toks[j + 1]
        return t.kind == "name" and t.text in ("G", "F", "U") and nxt.text == "["

    # ------------------------------------------------------------------ formulas

    def parse(self) -> Formula:
        if self.cur.kind == "eof":
            raise self.error("empty formula: expected a formula such as 'x >= 0'")
        phi = self.formula()
        t = self.cur
        if t.kind != "eof":
            if t.kind == "sym" and t.text == ")":
                raise self.error("unbalanced parentheses: this ')' has no matching '('")
            hint = ""
            if t.kind == "name" and t.text in ("G", "F", "U"):
                hint = f" ('{t.text}' is an operator only when followed by '[a,b]')"
            raise self.error(f"expected an operator ('&', '|', '->', 'U[a,b]') or the end of "
                             f"the formula, found {t.describe()}{hint}")
        return phi

    def formula(self) -> Formula:
        lhs = self.disjunction()
        if self.at("->"):
            self.i += 1
            return Implies(lhs, self.formula())
        return lhs

    def disjunction(self) -> Formula:
        parts = [self.conjunction()]
        while self.at("|") or self.at("||"):
            self._no_doubled("|")
            parts.append(self.conjunction())
        return disj(*parts) if len(parts) > 1 else parts[0]

    def conjunction(self) -> Formula:
        parts = [self.until()]
        while self.at("&") or self.at("&&"):
            self._no_doubled("&")
            parts.append(self.until())
        return conj(*parts) if len(parts) > 1 else parts[0]

    def _no_doubled(self, sym: str) -> None:
        if self.cur.text != sym:
            raise self.error(f"unknown operator {self.cur.text!r}: write a single {sym!r}")
        self.i += 1

    def until(self) -> Formula:
        lhs = self.unary()
        while self.at_temporal("U"):
            a, b = self.interval()
            lhs = Until(a, b, lhs, self.unary())
        return lhs

    def unary(self) -> Formula:
        if self.at("!"):
            self.i += 1
            return neg(self.unary())
        if self.at_temporal("G"):
            a, b = self.interval()
            return Always(a, b, self.unary())
        if self.at_temporal("F"):
            a, b = self.interval()
            return Eventually(a, b, self.unary())
        return self.primary()

    def interval(self) -> tuple[int, int]:
        op = self.cur
        self.i += 2  # the name and "["
        lo = self.bound(f"the lower bound of {op.text}[a,b]")
        lo_tok = self.toks[self.i - 1]
        self.expect(",", f"',' between the bounds of {op.text}[a,b]")
        hi = self.bound(f"the upper bound of {op.text}[a,b]")
        self.expect("]", f"']' to close the interval of {op.text}[a,b]")
        if lo > hi:
            raise self.error(f"empty interval [{lo},{hi}]: the bounds of {op.text}[a,b] "
                             f"must satisfy a <= b", lo_tok)
        return lo, hi

    def bound(self, what: str) -> int:
        t = self.cur
        if t.kind == "num" and _INT.match(t.text):
            if len(t.text) > 12 or int(t.text) > MAX_WINDOW:
                raise self.error(f"window bound {t.text} is over the limit of {MAX_WINDOW} "
                                 f"steps (windows are walked step by step)")
            self.i += 1
            return int(t.text)
        if t.kind == "num" or (t.kind == "sym" and t.text == "-"):
            shown = t.text if t.kind == "num" else "a negative number"
            raise self.error(f"interval bounds must be non-negative integers (steps), "
                             f"found {shown}")
        raise self.error(f"expected {what} (a non-negative integer), found {t.describe()}")

    def primary(self) -> Formula:
        t = self.cur
        if t.kind == "sym" and t.text == "(":
            return self.parenthesized()
        if t.kind == "name" and t.text in ("true", "false"):
            nxt = self.peek()
            if not (nxt.kind == "sym" and nxt.text in _ARITH_OR_CMP):
                self.i += 1
                return TRUE if t.text == "true" else FALSE
        if self.at_temporal("U"):
            raise self.error("missing left operand of 'U[a,b]': write 'p U[a,b] q'")
        if t.kind in ("num", "name") or (t.kind == "sym" and t.text == "-"):
            return self.predicate()
        after = self._after()
        missing = "missing operand: " if t.kind == "eof" or t.text in (
            "&", "|", "->", ")", "&&", "||") else ""
        raise self.error(f"{missing}expected a formula{after} (a predicate such as 'x >= 0', "
                         f"'true', 'false', '!', 'G[a,b]', 'F[a,b]' or '('), "
                         f"found {t.describe()}")

    def parenthesized(self) -> Formula:
        # "(" may open an arithmetic group, "(a + b) >= 3", or a formula, "(a >= 3) & b";
        # no text is valid both ways, so try arithmetic first and fall back
        start = self.i
        try:
            return self.predicate()
        except SpecSyntaxError as exc:
            as_arith = exc
        self.i = start
        open_tok = self.cur
        self.i += 1
        try:
            phi = self.formula()
            if not self.at(")"):
                raise self.error(f"unbalanced parentheses: expected ')' to close the '(' at "
                                 f"position {open_tok.pos}, found {self.cur.describe()}")
            self.i += 1
            return phi
        except SpecSyntaxError as exc:
            if as_arith.pos > exc.pos:
                raise as_arith from None
            raise

    # ------------------------------------------------------------------ predicates

    def predicate(self) -> Formula:
        lhs = self.expr()
        t = self.cur
        if t.kind == "sym" and t.text in _CMP:
            self.i += 1
            rhs = self.expr()
            nxt = self.cur
            if nxt.kind == "sym" and nxt.text in _CMP:
                raise self.error(f"chained comparison: write 'a {t.text} x & x {nxt.text} b' "
                                 f"instead of 'a {t.text} x {nxt.text} b'")
            terms = [*lhs.coeffs.items(), *((s, -c) for s, c in rhs.coeffs.items())]
            return pred(terms, t.text, rhs.const - lhs.const)
        if t.kind == "sym" and t.text in ("==", "="):
            raise self.error(f"{t.text!r} is not supported: write 'x >= k & x <= k' for "
                             f"equality")
        if t.kind == "sym" and t.text == "!=":
            raise self.error("'!=' is not supported: write 'x < k | x > k'")
        hint = ""
        if t.kind in ("num", "name") or (t.kind == "sym" and t.text == "("):
            hint = " (write '*' for a product)"
        raise self.error(f"expected a comparison ('<', '<=', '>', '>=') after the arithmetic "
                         f"expression, found {t.describe()}{hint}")

    def expr(self) -> _Lin:
        acc = self.term()
        while self.at("+") or self.at("-"):
            sign = 1 if self.cur.text == "+" else -1
            self.i += 1
            acc = acc.plus(self.term(), sign)
        return acc

    def term(self) -> _Lin:
        acc = self.factor()
        while self.at("*") or self.at("/"):
            op = self.cur
            self.i += 1
            rhs = self.factor()
            if op.text == "*":
                if acc.is_const:
                    acc = rhs.scale(acc.const)
                elif rhs.is_const:
                    acc = acc.scale(rhs.const)
                else:
                    raise self.error("nonlinear term: '*' multiplies two expressions that both "
                                     "contain signals; predicates must be linear", op)
            else:
                if not rhs.is_const:
                    raise self.error("nonlinear term: '/' divides by an expression that "
                                     "contains a signal; divide by a constant only", op)
                if rhs.const == 0:
                    raise self.error("division by zero", op)
                acc = acc.scale(1 / rhs.const)
        return acc

    def factor(self) -> _Lin:
        t = self.cur
        if t.kind == "sym" and t.text == "-":
            self.i += 1
            return self.factor().scale(Fraction(-1))
        if t.kind == "num":
            self.i += 1
            assert t.value is not None
            return _Lin({}, t.value)
        if self.at_temporal():
            raise self.error(f"expected a number, a signal name or '(' in the arithmetic "
                             f"expression, found the temporal operator '{t.text}['; "
                             f"parenthesize the predicate before it")
        if t.kind == "name":
            self.i += 1
            return _Lin({t.text: Fraction(1)})
        if t.kind == "sym" and t.text == "(":
            self.i += 1
            inner = self.expr()
            if not self.at(")"):
                raise self.error(f"expected ')' to close the '(' at position {t.pos}, "
                                 f"found {self.cur.describe()}")
            self.i += 1
            return inner
        after = self._after()
        raise self.error(f"missing operand: expected a number, a signal name or '('{after}, "
                         f"found {t.describe()}")


def check_text_length(text: str, what: str, err=SpecSyntaxError) -> None:
    """Refuse ``text`` longer than ``MAX_FORMULA_CHARS`` before reading it (the message
    shows its start only)."""
    if len(text) > MAX_FORMULA_CHARS:
        raise err(f"the {what} has {len(text)} characters, more than the limit of "
                  f"{MAX_FORMULA_CHARS} (text is parsed before any budget applies; build "
                  f"large formulas as ASTs with synth.stl)", text[:40] + "...", 0)


def parse(text: str) -> Formula:
    """Parse an STL formula from text (see the module docstring for the grammar).

    Parameters
    ----------
    text : str
        For example ``"G[1,10](vl >= 0) -> G[1,10](gap >= 5 & v >= 0 & v <= 40)"``.

    Returns
    -------
    Formula
        In normal form (smart constructors), so ``parse(str(phi)) == phi`` for normal ``phi``.

    Raises
    ------
    SpecSyntaxError
        On any syntax error, with a caret under the offending token.

    >>> str(parse("gap >= v + 5"))
    'gap - v >= 5'
    """
    if not isinstance(text, str):
        raise InputTypeError(f"parse() expects a str, got {type(text).__name__}")
    check_text_length(text, "formula")
    try:
        return _Parser(text).parse()
    except RecursionError:
        raise SpecSyntaxError("formula nested too deeply", text, 0) from None
