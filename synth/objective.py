"""Objectives: a convex piecewise-linear cost over a game's states and inputs (issue 18).

An :class:`Objective` is a per-step cost ``f(x, u) = l(x, u) + sum_j c_j |l_j(x, u)|`` with
linear ``l``, ``l_j`` and weights ``c_j > 0``, read from text such as ``"abs(v - 25) +
0.1*abs(a)"``. The cost of an input sequence is ``J(u) = sum_{k=0}^{H-1} f(x_{k+1}, u_k)``
along the *nominal* run: states at steps 1..H, inputs at 0..H-1, each disturbance at the
midpoint of its step's set, or at the value ``nominal`` gives it (clipped into that step's
set, so a step the problem fixes keeps its fixed value). ``J`` is convex in ``u`` (the nominal
states are affine in ``u``) and piecewise linear, so minimizing it subject to linear
constraints is a linear program, exactly solvable in rationals (Z3's ``Optimize``).

Everything is exact (``Fraction``): :meth:`Objective.evaluate` gives ``J(u)`` exactly,
:meth:`Objective.encode` the Z3 terms for the candidate oracle of optimal eps-CEGIS
(``synth.solvers.eps_cegis``), :meth:`Objective.lp_form` the LP over ``(u, t)`` for LP solvers.

Grammar (a small recursive-descent parser; the tokens are :mod:`synth.parser`'s)::

    objective ::= sum
    sum       ::= term ( ("+" | "-") term )*
    term      ::= factor ( ("*" | "/") factor )*       (* one side of "*" a constant *)
    factor    ::= "-" factor | NUMBER | NAME | "abs" "(" sum ")" | "(" sum ")"

``abs(...)`` takes a linear argument. Every expression is kept as ``linear + sum_j c_j
|l_j|`` with any signs while parsing; at the end each ``l_j`` is scaled to a leading
coefficient of +1 (``|2 v - 4| = 2 |v - 2|``, ``|-v| = |v|``), equal ones are merged, and a
remaining negative weight is the error "not convex": with the ``l_j`` pairwise
non-proportional, a negative weight puts a concave kink on the hyperplane ``l_j = 0``, so
this check accepts exactly the convex sums (``2*abs(v) - abs(v)`` is ``abs(v)``, accepted).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import z3

from .errors import ProblemError, SpecSyntaxError, SynthError
from .printer import format_number

__all__ = ["Linear", "Objective", "ObjectiveError", "ObjectiveLP", "parse_objective"]

_EXAMPLE = "'abs(v - 25) + 0.1*abs(a)'"
# names that read as functions; each gets its own hint
_FUNCTION_HINTS = {
    "max": "max(a, b) is convex but not in the grammar: write (a + b)/2 + abs(a - b)/2",
    "min": "min(...) is concave, and the objective must be convex",
    "sqrt": "the objective is piecewise linear: abs(...) is the only function",
    "pow": "the objective is piecewise linear (no powers): abs(...) is the only function",
}
_NON_NUMBERS = {"nan", "inf", "infinity"}


class ObjectiveError(ProblemError):
    """An objective that cannot be used: a syntax error, a non-convex or nonlinear term, an
    unknown name, a weight that is not a finite number, an empty text. A ``ProblemError``
    (so a ``ValueError``); the message is one line and, where the fault has a place in the
    text, marks it (``abs(v >>>* a)``); ``text`` and ``pos`` keep the text and the offset."""

    def __init__(self, reason: str, text: str | None = None, pos: int | None = None,
                 source: str | None = None, key: str | None = None):
        self.reason, self.text, self.pos = reason, text, pos
        msg = reason if key else f"objective: {reason}"  # a key already says "objective"
        if text is not None and pos is not None:
            msg += f" (at position {pos}: {text[:pos]}>>>{text[pos:]})"
        super().__init__(msg, source, key)

    def located(self, source: str | None, key: str | None) -> ObjectiveError:
        """The same error, naming a file and a key."""
        return ObjectiveError(self.reason, self.text, self.pos, source, key)


def _num(x: Any, what: str) -> Fraction:
    """An exact finite number (``ObjectiveError`` for NaN, infinities, bools, strings)."""
    from .stl import to_fraction

    if isinstance(x, (bool, str)):
        raise ObjectiveError(f"{what} must be a number, got {x!r}")
    try:
        return to_fraction(x)
    except (SynthError, TypeError, ValueError):
        raise ObjectiveError(f"{what} must be a finite number, got {x!r}") from None


# --------------------------------------------------------------------------- linear forms


@dataclass(frozen=True)
class Linear:
    """``sum_i c_i * name_i + const`` (terms sorted by name, no zero terms: equal forms are
    equal objects, so ``|v - a|`` and ``|a - v|`` normalize alike)."""

    terms: tuple[tuple[str, Fraction], ...] = ()
    const: Fraction = Fraction(0)

    @staticmethod
    def of(coeffs: Mapping[str, Any] | Sequence[tuple[str, Any]] = (), const: Any = 0,
           what: str = "a coefficient") -> Linear:
        """A normalized form: like names summed, zeros dropped, terms sorted by name, numbers
        exact and finite."""
        items = coeffs.items() if isinstance(coeffs, Mapping) else coeffs
        acc: dict[str, Fraction] = {}
        for name, c in items:
            if not isinstance(name, str):
                raise ObjectiveError(f"signal names must be strings, got {name!r}")
            acc[name] = acc.get(name, Fraction(0)) + _num(c, what)
        return Linear(tuple(sorted((n, c) for n, c in acc.items() if c != 0)),
                      _num(const, what))

    def names(self) -> list[str]:
        return [n for n, _ in self.terms]

    def scale(self, k: Fraction) -> Linear:
        return Linear.of([(n, c * k) for n, c in self.terms], self.const * k)

    def plus(self, other: Linear, sign: int = 1) -> Linear:
        return Linear.of([*self.terms, *((n, sign * c) for n, c in other.terms)],
                         self.const + sign * other.const)

    def value(self, read) -> Any:
        """``sum c_i * read(name_i) + const`` (exact for Fraction reads; Z3 terms for Z3)."""
        return sum((c * read(n) for n, c in self.terms), self.const)

    def text(self) -> str:
        """The form as the parser reads it back: ``v - 1/3*gap + 2``, ``0`` when empty."""
        items = [(f"{format_number(abs(c))}*{n}" if abs(c) != 1 else n, c < 0)
                 for n, c in self.terms]
        if self.const != 0 or not items:
            items.append((format_number(abs(self.const)), self.const < 0))
        (first, neg), rest = items[0], items[1:]
        return " ".join([("-" if neg else "") + first,
                         *((f"- {b}" if ng else f"+ {b}") for b, ng in rest)])


def _normalize_abs(weight: Fraction, lin: Linear) -> tuple[Fraction, Linear] | Fraction:
    """``weight * |lin|`` as ``(w', l')`` with ``l'``'s leading coefficient +1, or as a
    constant when ``lin`` has no signal."""
    if not lin.terms:
        return weight * abs(lin.const)
    lead = lin.terms[0][1]
    return weight * abs(lead), lin.scale(1 / lead)


# --------------------------------------------------------------------------- the objective


@dataclass(frozen=True)
class Objective:
    """A convex piecewise-linear per-step cost ``linear + sum_j w_j |l_j|`` (see the module
    docstring), summed over the horizon along the nominal run.

    Parameters
    ----------
    linear : Linear
        The linear part (its constant counts once per step).
    abs_terms : sequence of (weight, Linear)
        ``weight * |l|``; normalized on construction (leading coefficient +1, equal forms
        merged, zero weights and constant forms folded away). A negative weight left after
        that is an :class:`ObjectiveError` (not convex).
    nominal : mapping disturbance name -> number
        The nominal disturbance values (default: the midpoint of each step's set).
    steps : (first, stop), optional
        Sum only the steps ``first <= k < stop`` (states at ``k + 1``, inputs at ``k``); the
        default is every step ``0 .. H-1``. A receding-horizon window prices its planned part
        only (:meth:`over`): its executed past is fixed and its look-ahead is a maneuver.
    """

    linear: Linear = field(default_factory=Linear)
    abs_terms: tuple[tuple[Fraction, Linear], ...] = ()
    nominal: tuple[tuple[str, Fraction], ...] = ()
    steps: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.linear, Linear):
            raise ObjectiveError(f"linear must be a synth.objective.Linear, got "
                                 f"{type(self.linear).__name__}")
        merged: dict[Linear, Fraction] = {}
        linear = Linear.of(self.linear.terms, self.linear.const)
        const = linear.const
        for item in self.abs_terms:
            w, lin = item
            if not isinstance(lin, Linear):
                raise ObjectiveError("abs_terms must be pairs (weight, Linear)")
            norm = _normalize_abs(_num(w, "an abs(...) weight"), Linear.of(lin.terms, lin.const))
            if isinstance(norm, Fraction):
                const += norm
                continue
            merged[norm[1]] = merged.get(norm[1], Fraction(0)) + norm[0]
        bad = [lin for lin, w in merged.items() if w < 0]
        if bad:
            raise ObjectiveError(f"not convex: abs({bad[0].text()}) has the negative weight "
                                 f"{format_number(merged[bad[0]])}; expected a sum of linear "
                                 f"terms and nonnegative multiples of abs(linear)")
        set_(self, "linear", Linear(linear.terms, const))
        set_(self, "abs_terms", tuple((w, lin) for lin, w in merged.items() if w != 0))
        nom = self.nominal.items() if isinstance(self.nominal, Mapping) else self.nominal
        set_(self, "nominal", tuple((str(n), _num(v, f"nominal value of {n}")) for n, v in nom))

    def over(self, first: int, stop: int) -> Objective:
        """The same cost summed over the steps ``first <= k < stop`` only."""
        from dataclasses import replace

        if not 0 <= first <= stop:
            raise ObjectiveError(f"steps must satisfy 0 <= first <= stop, got ({first}, {stop})")
        return replace(self, steps=(int(first), int(stop)))

    def _ks(self, horizon: int) -> range:
        """The steps summed over a run of ``horizon`` steps."""
        if self.steps is None:
            return range(horizon)
        return range(min(self.steps[0], horizon), min(self.steps[1], horizon))

    # ------------------------------------------------------------ text

    @staticmethod
    def parse(text: str, nominal: Mapping[str, Any] | None = None, *,
              states: Sequence[str] | None = None, inputs: Sequence[str] | None = None,
              disturbances: Sequence[str] = ()) -> Objective:
        """The objective of ``text`` (see the module docstring); with ``states`` and
        ``inputs`` given, every name must be one of them (the error marks the name)."""
        return parse_objective(text, nominal, states=states, inputs=inputs,
                               disturbances=disturbances)

    def __str__(self) -> str:
        lin = self.linear
        parts = [lin.text()] if lin.terms or lin.const != 0 else []
        for w, form in self.abs_terms:
            body = f"abs({form.text()})"
            parts.append(body if w == 1 else f"{format_number(w)}*{body}")
        return " + ".join(parts) if parts else "0"

    def names(self) -> list[str]:
        """The signals read, in order of first appearance."""
        out: dict[str, None] = dict.fromkeys(self.linear.names())
        for _, lin in self.abs_terms:
            out.update(dict.fromkeys(lin.names()))
        return list(out)

    def check_names(self, states: Sequence[str], inputs: Sequence[str],
                    disturbances: Sequence[str] = ()) -> None:
        """Every name a state or an input, every nominal name a disturbance (the error marks
        the first bad name in ``str(self)``)."""
        unknown = sorted(set(self.names()) - set(states) - set(inputs))
        if unknown:  # parsed again for the error that marks the name in the text
            parse_objective(str(self), states=states, inputs=inputs, disturbances=disturbances)
            raise ObjectiveError(f"unknown name(s) {', '.join(unknown)}: expected states and "
                                 f"inputs ({_listing([*states, *inputs])})")
        for n, _ in self.nominal:
            if n not in disturbances:
                raise ObjectiveError(f"nominal value for {n!r}, which is not a disturbance; "
                                     f"expected one of {_listing(disturbances)}")

    # ------------------------------------------------------------ the nominal run

    def nominal_disturbances(self, problem) -> list[list[Fraction]]:
        """H rows of n_w exact values: the ``nominal`` value clipped into the step's set
        (the hull of a finite set), else that set's midpoint."""
        given = dict(self.nominal)
        rows, seen = [], {}  # a set object met again (the free steps share W's): its value
        for t in range(problem.horizon):
            row = []
            for n in problem.system.disturbances:
                s = problem.set_at(n, t)
                if s.lo == s.hi:  # a fixed step (the executed past): its one value
                    row.append(s.lo)
                    continue
                key = (id(s), n)
                got = seen.get(key)
                if got is None:
                    v = given.get(n, (s.lo + s.hi) / 2)
                    got = seen[key] = min(max(v, s.lo), s.hi)
                row.append(got)
            rows.append(row)
        return rows

    def step_cost(self, read) -> Any:
        """``f`` at one step, ``read(name)`` giving the value of each signal there."""
        total = self.linear.value(read)
        for w, lin in self.abs_terms:
            total = total + w * abs(lin.value(read))
        return total

    def evaluate_trace(self, trace: Mapping[str, Sequence], horizon: int) -> Any:
        """``sum_{k<H} f(x_{k+1}, u_k)`` over a trace (states at 0..H, inputs at 0..H-1):
        exact for Fraction traces, float for float ones."""
        states = _state_names(trace, horizon)
        total: Any = Fraction(0)
        for k in self._ks(horizon):
            total = total + self.step_cost(
                lambda n, k=k: trace[n][k + 1] if n in states else trace[n][k])
        return total

    def evaluate(self, problem, controls) -> Fraction:
        """The exact cost ``J(u)`` of ``controls`` ((H, n_u) numbers, read exactly: floats
        at their shortest repr, as everywhere in rhsim) for ``problem``."""
        u = _exact_rows(problem, controls)
        tr = _exact_run(problem, u, self.nominal_disturbances(problem))
        return self.evaluate_trace(tr, problem.horizon)

    # ------------------------------------------------------------ Z3

    def encode(self, trace: Mapping[str, Sequence], horizon: int, prefix: str = "obj"):
        """``(cost, side)``: a Z3 term and constraints with ``min {cost : side} = J`` for
        each value of the trace's variables. ``|l|`` becomes a fresh real ``t >= l, t >=
        -l`` (weights are > 0, so a minimum takes ``t = |l|``). The terms are linear in
        whatever the trace's entries are linear in: over a trace of an affine strategy's
        nominal run (inputs ``v + K w_nom``) they are linear in ``(v, K, t)``."""
        from .smt import lift

        states = _state_names(trace, horizon)
        cost: Any = z3.RealVal(0)
        side = []
        for k in self._ks(horizon):
            def read(n, k=k):
                return lift(trace[n][k + 1] if n in states else trace[n][k])

            cost = cost + self.linear.value(read)
            for j, (w, lin) in enumerate(self.abs_terms):
                t = z3.Real(f"{prefix}!abs{j}!{k}")
                e = lin.value(read)
                side += [t >= e, t >= -e]
                cost = cost + lift(w) * t
        return z3.simplify(cost), side

    def encode_nominal(self, problem, u_exprs: Sequence[Sequence[Any]], prefix: str = "obj"):
        """:meth:`encode` over the nominal run of ``problem`` with inputs ``u_exprs`` (H
        rows of n_u Z3 expressions or numbers: variables, or an affine strategy's ``v_k +
        K_k w_nom``)."""
        from .smt import symbolic_trace

        H = problem.horizon
        w = self.nominal_disturbances(problem)
        tr = symbolic_trace(problem.system, list(problem.x0),
                            [list(r) for r in u_exprs] if problem.n_u else None,
                            w if problem.n_w else None)
        return self.encode(tr, H, prefix)

    # ------------------------------------------------------------ LP

    def lp_form(self, problem) -> ObjectiveLP:
        """The LP of ``min J(u)`` over ``z = (u_flat, t)`` (see :class:`ObjectiveLP`), exact:
        the nominal states are read off the system's exact unrolling
        (:meth:`synth.systems.LinearSystem.affine`, ``x_t = Phi_t x0 + Gu_t u + Gw_t w +
        d_t``) with ``w`` at its nominal values. The one source of the objective over the
        flat inputs: ``synth.linear``'s optimizer takes its floats from here."""
        sysm, H, nu = problem.system, problem.horizon, problem.n_u
        n = H * nu
        aff = sysm.affine(H, exact=True)
        x0 = [Fraction(v) for v in problem.x0]
        w = [v for row in self.nominal_disturbances(problem) for v in row]
        index = {s: i for i, s in enumerate(sysm.states)}
        inputs = {s: i for i, s in enumerate(sysm.inputs)}
        rows_of: dict[tuple[int, int], tuple[list, Fraction]] = {}
        zero = Fraction(0)
        sparse = _sparse(aff)

        def state(t: int, i: int) -> tuple[list, Fraction]:
            """``x_t[i]`` as (the nonzero ``(j, Gu_t[i, j])``, ``Phi_t[i] x0 + Gw_t[i] w +
            d_t[i]``)."""
            if (t, i) not in rows_of:
                gu, phi, gw = sparse[t][i]
                const = aff.d[t, i] + sum((a * x0[j] for j, a in phi if x0[j]), zero) + sum(
                    (g * w[j] for j, g in gw if w[j]), zero)
                rows_of[t, i] = (gu, const)
            return rows_of[t, i]

        def form(lin: Linear, k: int) -> tuple[dict[int, Fraction], Fraction]:
            """``lin`` at cost step ``k`` (states at ``k + 1``, inputs at ``k``): its nonzero
            coefficients over the flat inputs and its constant."""
            coef: dict[int, Fraction] = {}
            const = lin.const
            for name, c in lin.terms:
                if name in index:
                    nz, x_const = state(k + 1, index[name])
                    for j, g in nz:
                        coef[j] = coef.get(j, zero) + c * g
                    const += c * x_const
                else:
                    j = k * nu + inputs[name]
                    coef[j] = coef.get(j, zero) + c
            return coef, const

        def dense(coef: dict[int, Fraction]) -> list[Fraction]:
            out = [zero] * n
            for j, v in coef.items():
                out[j] = v
            return out

        cost: dict[int, Fraction] = {}
        c0 = zero
        rows = []
        for k in self._ks(H):
            g, g0 = form(self.linear, k)
            for j, v in g.items():
                cost[j] = cost.get(j, zero) + v
            c0 += g0
            for wt, lin in self.abs_terms:
                a, b = form(lin, k)
                rows.append((wt, tuple(dense(a)), b))
        return ObjectiveLP(tuple(dense(cost)), c0, tuple(rows))


@dataclass(frozen=True)
class ObjectiveLP:
    """``J(u) = cost . u + const + sum_r w_r |a_r . u + b_r|`` over the flat inputs ``u``
    (time-major, exact). As an LP over ``z = (u, t)``: minimize ``cost . u + sum_r w_r t_r``
    subject to ``a_r . u - t_r <= -b_r`` and ``-a_r . u - t_r <= b_r`` (plus ``const``)."""

    cost: tuple[Fraction, ...]
    const: Fraction
    rows: tuple[tuple[Fraction, tuple[Fraction, ...], Fraction], ...]

    def value(self, u: Sequence[Fraction]) -> Fraction:
        """``J(u)`` exactly from this form (a check of :meth:`Objective.evaluate`)."""
        u = [Fraction(x) for x in u]
        out = self.const + sum((c * x for c, x in zip(self.cost, u, strict=True)), Fraction(0))
        for w, a, b in self.rows:
            out += w * abs(sum((ai * x for ai, x in zip(a, u, strict=True)), b))
        return out

    def arrays(self):
        """Float ``(c, A_ub, b_ub, const)`` for ``scipy.optimize.linprog``-style solvers over
        ``z = (u, t)``; the caller adds the inputs' bounds (``t`` is free: the rows bound it
        below by ``|a . u + b| >= 0``)."""
        import numpy as np

        n, m = len(self.cost), len(self.rows)
        c = np.array([float(x) for x in self.cost] + [float(w) for w, _, _ in self.rows])
        A = np.zeros((2 * m, n + m))
        b = np.zeros(2 * m)
        for r, (_, a, off) in enumerate(self.rows):
            A[2 * r, :n], A[2 * r, n + r], b[2 * r] = [float(x) for x in a], -1, -float(off)
            A[2 * r + 1, :n], A[2 * r + 1, n + r], b[2 * r + 1] = \
                [-float(x) for x in a], -1, float(off)
        return c, A, b, float(self.const)


# --------------------------------------------------------------------------- helpers


def _listing(names: Sequence[str]) -> str:
    return ", ".join(names) if names else "(none)"


def _state_names(trace: Mapping[str, Sequence], horizon: int) -> set[str]:
    return {n for n, seq in trace.items() if len(seq) == horizon + 1}


_SPARSE: dict[int, tuple[Any, list]] = {}  # id(AffineForm) -> (the form, its nonzeros)


def _sparse(aff) -> list[list[tuple[list, list, list]]]:
    """The nonzero entries ``(j, value)`` of each row of ``Gu``, ``Phi`` and ``Gw`` of an
    exact :class:`synth.systems.AffineForm`, per ``[t][i]`` (a Fraction's product costs even
    at zero). Kept for the last few forms (a loop's windows share one)."""
    got = _SPARSE.get(id(aff))
    if got is not None and got[0] is aff:
        return got[1]

    def nz(row) -> list:
        return [(j, v) for j, v in enumerate(row) if v]

    rows = [[(nz(aff.Gu[t, i]), nz(aff.Phi[t, i]), nz(aff.Gw[t, i]))
             for i in range(aff.Phi.shape[1])] for t in range(aff.H + 1)]
    if len(_SPARSE) >= 8:
        _SPARSE.pop(next(iter(_SPARSE)))
    _SPARSE[id(aff)] = (aff, rows)
    return rows


def _exact_rows(problem, controls) -> list[list[Fraction]]:
    import numpy as np

    vals = np.asarray(controls, dtype=object).reshape(-1).tolist()
    need = problem.horizon * problem.n_u
    if len(vals) != need:
        raise ObjectiveError(f"controls have {len(vals)} values, expected H x n_u = {need}")
    ex = [_num(v, "a control value") for v in vals]
    n = problem.n_u
    return [ex[t * n:(t + 1) * n] for t in range(problem.horizon)]


def _exact_run(problem, u, w) -> dict[str, list[Fraction]]:
    """``x_{k+1} = A x_k + B u_k + C w_k + c`` in Fractions: states at 0..H, inputs at
    0..H-1 (``synth.arena.exact_trace`` computes the same in integers; not imported here,
    the arena builds on problems)."""
    sysm = problem.system
    A, B, C, c = sysm.A_exact, sysm.B_exact, sysm.C_exact, sysm.c_exact
    x = list(problem.x0)
    out: dict[str, list] = {s: [v] for s, v in zip(sysm.states, x, strict=True)}
    for ut, wt in zip(u, w, strict=True):
        x = [sum((a * v for a, v in zip(A[r], x, strict=True)), Fraction(0))
             + sum((b * v for b, v in zip(B[r], ut, strict=True)), Fraction(0))
             + sum((g * v for g, v in zip(C[r], wt, strict=True)), Fraction(0)) + c[r]
             for r in range(len(x))]
        for s, v in zip(sysm.states, x, strict=True):
            out[s].append(v)
    for i, name in enumerate(sysm.inputs):
        out[name] = [row[i] for row in u]
    return out


# --------------------------------------------------------------------------- the parser


@dataclass
class _Cvx:
    """A parsed value ``lin + sum w |l|`` with any signs (checked at the end), each abs
    term with the text offset of its ``abs``."""

    lin: Linear
    abs_terms: list[tuple[Fraction, Linear, int]]

    @property
    def is_const(self) -> bool:
        return not self.lin.terms and not self.abs_terms

    def scale(self, k: Fraction) -> _Cvx:
        return _Cvx(self.lin.scale(k), [(w * k, lin, p) for w, lin, p in self.abs_terms])

    def plus(self, other: _Cvx, sign: int) -> _Cvx:
        return _Cvx(self.lin.plus(other.lin, sign),
                    self.abs_terms + [(sign * w, lin, p) for w, lin, p in other.abs_terms])


class _Parser:
    def __init__(self, text: str, names: Mapping[str, str] | None):
        from .parser import _tokenize

        self.text, self.names = text, names
        if "^" in text or "**" in text:
            pos = min(i for i in (text.find("^"), text.find("**")) if i >= 0)
            raise self.error_at("powers are not supported: the objective is piecewise linear "
                                f"(linear terms and weights times abs(linear)), as in {_EXAMPLE}",
                                pos)
        try:
            self.toks = _tokenize(text)
        except SpecSyntaxError as exc:
            reason = exc.reason
            if reason.startswith("unexpected character"):
                reason = (f"unexpected character {text[exc.pos]!r}: expected numbers, state "
                          f"and input names, abs(...), '+', '-', '*', '/' and parentheses")
            raise self.error_at(reason, exc.pos) from None
        self.i = 0

    def error_at(self, reason: str, pos: int) -> ObjectiveError:
        return ObjectiveError(reason, self.text, pos)

    def error(self, reason: str, tok=None) -> ObjectiveError:
        return self.error_at(reason, (tok or self.cur).pos)

    @property
    def cur(self):
        return self.toks[self.i]

    def at(self, sym: str) -> bool:
        return self.cur.kind == "sym" and self.cur.text == sym

    def parse(self) -> _Cvx:
        if self.cur.kind == "eof":
            raise ObjectiveError(f"empty objective: expected a cost such as {_EXAMPLE}")
        value = self.sum()
        if self.cur.kind != "eof":
            t = self.cur
            if t.kind == "sym" and t.text == ")":
                raise self.error("unbalanced parentheses: this ')' has no matching '('")
            hint = " (an objective is a cost, not a comparison)" if t.text in (
                "<", "<=", ">", ">=", "==", "=", "!=") else ""
            raise self.error(f"expected '+', '-', '*', '/' or the end of the objective, found "
                             f"{_describe(t)}{hint}")
        return value

    def sum(self) -> _Cvx:
        acc = self.term()
        while self.at("+") or self.at("-"):
            sign = 1 if self.cur.text == "+" else -1
            self.i += 1
            acc = acc.plus(self.term(), sign)
        return acc

    def term(self) -> _Cvx:
        acc = self.factor()
        while self.at("*") or self.at("/"):
            op = self.cur
            self.i += 1
            rhs = self.factor()
            if op.text == "/":
                if not rhs.is_const:
                    raise self.error("'/' divides by an expression that contains a signal; "
                                     "divide by a constant only", op)
                if rhs.lin.const == 0:
                    raise self.error("division by zero", op)
                acc = acc.scale(1 / rhs.lin.const)
            elif acc.is_const:
                acc = rhs.scale(acc.lin.const)
            elif rhs.is_const:
                acc = acc.scale(rhs.lin.const)
            elif acc.abs_terms or rhs.abs_terms:
                raise self.error("not convex: a product of abs(...) with a non-constant "
                                 "expression; expected weights (numbers) times abs(linear)", op)
            else:
                raise self.error("nonlinear term: '*' multiplies two expressions that both "
                                 "contain signals; one side of '*' must be a number", op)
        return acc

    def factor(self) -> _Cvx:
        t = self.cur
        if self.at("-"):
            self.i += 1
            return self.factor().scale(Fraction(-1))
        if t.kind == "num":
            self.i += 1
            return _Cvx(Linear((), t.value), [])
        if t.kind == "name" and self.toks[self.i + 1].text == "(":
            return self.call()
        if t.kind == "name":
            self.i += 1
            return _Cvx(Linear(((self.signal(t), Fraction(1)),)), [])
        if self.at("("):
            self.i += 1
            inner = self.sum()
            self.close(t)
            return inner
        after = f" after {self.toks[self.i - 1].text!r}" if self.i else ""
        raise self.error(f"missing operand: expected a number, a state or input name, "
                         f"abs(...) or '('{after}, found {_describe(t)}")

    def close(self, open_tok) -> None:
        if not self.at(")"):
            raise self.error(f"expected ')' to close the '(' at position {open_tok.pos}, "
                             f"found {_describe(self.cur)}")
        self.i += 1

    def call(self) -> _Cvx:
        t = self.cur
        if t.text != "abs":
            hint = _FUNCTION_HINTS.get(t.text.lower(), "abs(...) is the only function")
            raise self.error(f"unknown function {t.text!r}: {hint}")
        self.i += 1
        open_tok = self.cur
        self.i += 1
        inner = self.sum()
        if self.at(","):
            raise self.error("abs(...) takes one argument")
        self.close(open_tok)
        if inner.abs_terms:
            raise self.error("not convex in general: abs(...) of an expression that contains "
                             "abs(...); expected abs(linear)", t)
        return _Cvx(Linear(), [(Fraction(1), inner.lin, t.pos)])

    def signal(self, tok) -> str:
        name = tok.text
        if name.lower() in _NON_NUMBERS:
            raise self.error(f"{name!r} is not a finite number: weights and constants must be "
                             f"finite numbers", tok)
        if self.names is not None and name not in self.names:
            raise self.error(self.unknown(name), tok)
        if self.names is not None and self.names[name] == "disturbance":
            raise self.error(f"{name!r} is a disturbance: the objective reads states and inputs "
                             f"only (disturbances take their nominal values; set them with "
                             f"nominal = {{ {name} = ... }})", tok)
        return name

    def unknown(self, name: str) -> str:
        states = [n for n, k in self.names.items() if k == "state"]
        inputs = [n for n, k in self.names.items() if k == "input"]
        return (f"unknown name {name!r}: expected a state ({_listing(states)}) or an input "
                f"({_listing(inputs)})")


def _describe(tok) -> str:
    return "the end of the objective" if tok.kind == "eof" else tok.describe()


def parse_objective(text: str, nominal: Mapping[str, Any] | None = None, *,
                    states: Sequence[str] | None = None, inputs: Sequence[str] | None = None,
                    disturbances: Sequence[str] = ()) -> Objective:
    """Parse an objective (module docstring); see :meth:`Objective.parse`."""
    if not isinstance(text, str):
        raise ObjectiveError(f"the objective must be text such as {_EXAMPLE}, got "
                             f"{type(text).__name__}")
    from .parser import check_text_length

    check_text_length(text, "objective", ObjectiveError)
    names = None
    if states is not None or inputs is not None:
        names = {**dict.fromkeys(disturbances, "disturbance"),
                 **dict.fromkeys(inputs or (), "input"), **dict.fromkeys(states or (), "state")}
    try:
        value = _Parser(text, names).parse()
    except RecursionError:
        raise ObjectiveError("objective nested too deeply", text, 0) from None
    _check_convex(text, value)
    if nominal is not None and not isinstance(nominal, Mapping):
        raise ObjectiveError(f"nominal must be a mapping disturbance -> number, got "
                             f"{type(nominal).__name__}")
    obj = Objective(value.lin, tuple((w, lin) for w, lin, _ in value.abs_terms),
                    tuple((nominal or {}).items()))
    if names is not None:
        obj.check_names(states or (), inputs or (), disturbances)
    return obj


def _check_convex(text: str, value: _Cvx) -> None:
    """A negative merged weight is an error at the first ``abs`` contributing to it."""
    merged: dict[Linear, tuple[Fraction, int]] = {}
    for w, lin, pos in value.abs_terms:
        norm = _normalize_abs(w, lin)
        if isinstance(norm, Fraction):
            continue
        old = merged.get(norm[1], (Fraction(0), pos))
        merged[norm[1]] = (old[0] + norm[0], old[1])
    for lin, (w, pos) in merged.items():
        if w < 0:
            raise ObjectiveError(f"not convex: abs({lin.text()}) has the negative weight "
                                 f"{format_number(w)}; expected a sum of linear terms and "
                                 f"nonnegative multiples of abs(linear)", text, pos)
