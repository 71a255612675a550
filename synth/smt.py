"""Z3 encodings of STL over symbolic trajectories (paper Sec. 2.2, "Satisfaction and
Optimization Oracles": STL with linear predicates is a sentence of Real Linear Arithmetic).

A *symbolic trace* maps each signal name to a sequence indexed by step, whose items are Z3
arithmetic expressions or exact numbers (``Fraction``/``int``). Three encodings, each a
:class:`~synth.visitor.FormulaVisitor` with one case per node type (temporal nodes memoized
per step within one call):

* :func:`holds` -- the Boolean semantics (each predicate with its own strictness);
* :func:`at_least` -- the threshold form ``rho(phi, t) >= c`` (or ``> c`` with ``strict``).
  Because min/max commute with thresholds, this is a plain Boolean formula over the
  predicates shifted by ``c``; it is how the eps-strengthened formula reaches every solver
  (the affine solvers ask for its builder form, ``terms=CACHED``: one comparison per
  predicate, negation pushed into the predicates);
* :func:`robustness_term` -- the robustness value itself as a Z3 term (``If``-trees for min and
  max), for optimization oracles and for checking the numeric evaluator.

Exactness: every number crossing into Z3 is a ``Fraction`` rendered with :func:`q`; values come
back through :func:`value_of` (``as_fraction()``), never through ``eval(str(...))``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from fractions import Fraction
from typing import Any

import z3

from .clock import ticker
from .errors import ShapeError, SynthError, TraceError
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
    horizon,
    read_times,
    signals,
    to_fraction,
)
from .systems import Box, Choices, LinearSystem, count_noun, exact_entry, single_value
from .visitor import FormulaVisitor, memoized

SymTrace = Mapping[str, Sequence]


def fresh_context() -> None:
    """Make later encodings live in a new default Z3 context.

    Z3's search depends on the identities of the terms it has seen, so two identical solves
    in one process can pick different (equally valid) models. Starting each unit of work that
    must be reproducible -- an episode -- in a fresh context makes it behave like a fresh
    process. Terms made before the call must not be mixed with terms made after it.
    """
    z3.z3._main_ctx = z3.Context()  # z3's own lazily created default context (z3.main_ctx)


def q(x) -> z3.ArithRef:
    """An exact Z3 rational for a number (floats via their shortest repr)."""
    f = to_fraction(x)
    return z3.RealVal(f"{f.numerator}/{f.denominator}") if f.denominator != 1 else z3.RealVal(
        f.numerator
    )


def lift(x) -> z3.ArithRef:
    """A Z3 arithmetic expression for either a Z3 expression or a number."""
    return x if isinstance(x, z3.ExprRef) else q(x)


def value_of(model: z3.ModelRef, expr) -> Fraction:
    """The exact rational value of ``expr`` in ``model`` (model completion on)."""
    v = model.eval(lift(expr), model_completion=True)
    if z3.is_rational_value(v):
        return v.as_fraction()
    if z3.is_algebraic_value(v):  # cannot happen in linear arithmetic; be explicit if it does
        raise SynthError(f"non-rational model value {v}")
    raise SynthError(f"model gave a non-numeric value {v} for {expr}")


def in_set(vars_: Sequence, sets: Sequence[Box | Choices], terms: Terms | None = None
           ) -> list[z3.BoolRef]:
    """Constraints putting each variable in its set: a finite set as a disjunction of
    equalities (one equality for one value), a degenerate box as an equality, a box as two
    bounds. The one encoding of input and disturbance sets every solver and check uses;
    ``terms`` builds the constants (default :data:`TERMS`)."""
    terms = TERMS if terms is None else terms
    out = []
    for v, s in zip(vars_, sets, strict=True):
        point = single_value(s)
        if point is not None:
            out.append(v == terms.const(point))
        else:
            out.extend(set_bounds(v, s, terms))
    return out


def set_bounds(v: z3.ArithRef, s: Box | Choices, terms: Terms | None = None
               ) -> list[z3.BoolRef]:
    """``v`` in ``s`` by the set's own bounds, a one-point set included: a finite set as the
    disjunction of one equality per value, a box as ``lo <= v``, ``v <= hi``."""
    terms = TERMS if terms is None else terms
    if isinstance(s, Choices):
        return [z3.Or([v == terms.const(c) for c in s.values])]
    return [v >= terms.const(s.lo), v <= terms.const(s.hi)]


def symbolic_trace(system: LinearSystem, x0: Sequence[Any],
                   u_vars: Sequence[Sequence[Any]] | None,
                   w_vars: Sequence[Sequence[Any]] | None = None, *,
                   numbers: bool = False, terms: Terms | None = None) -> dict[str, list]:
    """The run of ``system`` as Z3 expressions, built exactly by the step-wise recursion.

    Parameters
    ----------
    x0 : n_x numbers (int/float/Fraction/str) or Z3 arithmetic expressions
    u_vars : H lists of n_u Z3 Real expressions or numbers (fixed values); ``None`` when
        ``n_u == 0`` (then H comes from ``w_vars``). An input may be any linear term, such
        as a strategy's affine form of the disturbances.
    w_vars : H lists of n_w expressions or numbers; ``None`` when ``n_w == 0``
    numbers : keep every entry that is a constant as its exact ``Fraction`` instead of a Z3
        rational (the encoders fold both; a Fraction costs no Z3 term)
    terms : the term builder (default :data:`TERMS`, what the Python operators build)

    Returns
    -------
    dict name -> list: each state a list of H+1 ``z3.ArithRef`` (``x_0..x_H``), each input and
    disturbance a list of H expressions (``u_0..u_{H-1}``). Coefficients are exact rationals
    (never floats); zero coefficients are skipped, and numeric parts are folded into one
    exact constant per expression.
    """
    if x0 is None or len(x0) != system.n_x:
        raise ShapeError(f"x0 has {0 if x0 is None else len(x0)} entries but expected "
                         f"{system.n_x}: {count_noun(system.n_x, 'state')}")
    U, W = _steps(system, u_vars, w_vars)
    x_parts = [_split(v, f"x0[{j}]") for j, v in enumerate(x0)]
    u_parts = [[_split(v, f"u_vars[{t}][{i}]") for i, v in enumerate(row)]
               for t, row in enumerate(U)]
    w_parts = [[_split(v, f"w_vars[{t}][{i}]") for i, v in enumerate(row)]
               for t, row in enumerate(W)]
    terms = TERMS if terms is None else terms
    rows = unroll(system, x_parts, u_parts, w_parts, terms)

    def entry(part: Part):
        num, expr = part
        return expr if expr is not None else num if numbers else terms.const(num)

    out: dict[str, list] = {nm: [entry(row[r]) for row in rows]
                            for r, nm in enumerate(system.states)}
    for names, parts in ((system.inputs, u_parts), (system.disturbances, w_parts)):
        for i, nm in enumerate(names):
            out[nm] = [entry(row[i]) for row in parts]
    return out


# A trace entry while unrolling: (exact constant, None) or (None, a Z3 term).
Part = tuple[Fraction | None, Any]


def _steps(system: LinearSystem, u_vars, w_vars) -> tuple[list, list]:
    """``u_vars`` and ``w_vars`` as H rows each (empty rows for a missing player), their
    shapes checked against the system; ShapeError names what is wrong."""
    H = None
    seqs = []
    for name, V, n, what in (("u_vars", u_vars, system.n_u, "input"),
                             ("w_vars", w_vars, system.n_w, "disturbance")):
        if V is None:
            if n:
                raise ShapeError(f"{name} is missing: the system has {count_noun(n, what)}")
            seqs.append(None)
            continue
        V = list(V)
        if H is not None and len(V) != H:
            raise ShapeError(f"{name} has {len(V)} steps but u_vars has {H}")
        H = len(V)
        for t, row in enumerate(V):
            if len(row) != n:
                raise ShapeError(f"{name}[{t}] has {len(row)} entries but expected "
                                 f"{n}: {count_noun(n, what)}")
        seqs.append(V)
    if H is None:
        raise ShapeError("give u_vars or w_vars (lists of H steps) so the horizon is known")
    U, W = (V if V is not None else [[] for _ in range(H)] for V in seqs)
    return U, W


def _split(v: Any, where: str) -> Part:
    """A trace entry as (exact number, None) or (None, Z3 arithmetic term)."""
    if isinstance(v, Fraction):
        return v, None
    if isinstance(v, z3.ExprRef):
        if not z3.is_arith(v):
            raise ShapeError(f"{where} is a Z3 expression of sort {v.sort()}, expected "
                             "an arithmetic (Real/Int) expression")
        return None, z3.ToReal(v) if v.is_int() else v
    return exact_entry(where, "", v), None


def unroll(system: LinearSystem, x0: list[Part], u: list[list[Part]],
           w: list[list[Part]], terms: Terms) -> list[list[Part]]:
    """The states ``x_0 .. x_H`` by the step-wise recursion ``x_{t+1} = A x_t + B u_t + C w_t
    + c`` over :data:`Part` pairs: numeric parts fold into one exact constant, zero
    coefficients are skipped, and each ``x_{t+1}`` refers to the terms of ``x_t`` (a DAG that
    Z3 shares), so the Python cost is O(H nnz) instead of the O(H^2) of expanding the affine
    form (:meth:`~synth.systems.LinearSystem.affine`)."""
    A, B, C, c = system.A_exact, system.B_exact, system.C_exact, system.c_exact
    rows = [x0]
    for ut, wt in zip(u, w, strict=True):
        prev = rows[-1]
        blocks = [((A[r], prev), (B[r] if system.n_u else (), ut),
                   (C[r] if system.n_w else (), wt)) for r in range(system.n_x)]
        rows.append([_affine_part(c[r], b, terms) for r, b in enumerate(blocks)])
    return rows


def _affine_part(const: Fraction, blocks, terms: Terms) -> Part:
    """``const + sum a * p`` over the (coefficients, parts) ``blocks``, as a :data:`Part`."""
    out = []
    for coeffs, parts in blocks:
        for a, (num, expr) in zip(coeffs, parts, strict=False):
            if not a:
                continue
            if expr is None:
                const += a * num
            else:
                out.append(terms.scaled(a, expr))
    if not out:
        return const, None
    if const:
        out.append(terms.const(const))
    return None, out[0] if len(out) == 1 else add(out)


# --------------------------------------------------------------------------- term builders
# Real-sorted terms are built through Z3's C API directly: the Python wrappers' operator
# coercions (sort checks per argument) cost more than the solver on small queries. The
# terms are the ones the operators build (``a * x``, ``-x``, ``z3.Sum``).


def _rational(f: Fraction) -> z3.ArithRef:
    return z3.RealVal(f"{f.numerator}/{f.denominator}")


def _mk(fn, args: Sequence[z3.ExprRef], wrap=z3.ArithRef):
    ctx = args[0].ctx
    arr = (z3.Ast * len(args))()
    for i, a in enumerate(args):
        arr[i] = a.as_ast()
    return wrap(fn(ctx.ref(), len(args), arr), ctx)


def add(terms: Sequence[z3.ArithRef]) -> z3.ArithRef:
    """``z3.Sum(terms)`` (two or more Real terms) without the Python API's coercions."""
    return _mk(z3.z3core.Z3_mk_add, terms)


class Terms:
    """How the encodings build linear terms: the Z3 numeral of an exact constant
    (:meth:`const`) and the product ``a * x`` (:meth:`scaled`).

    Z3's search depends on the identities of the terms it sees (:func:`fresh_context`), so a
    solver's measured behaviour rests on its builder. :data:`TERMS` builds what the Python
    operators build: a fresh numeral per constant, ``x`` for ``a = 1`` and ``-x`` for ``a =
    -1``. :data:`CACHED` (the affine solvers' builder) keeps every numeral in a cache of the
    current default context, alive for later queries, and builds every other product as one
    (``-1 * x``, ``0 * x``)."""

    def __init__(self, cached: bool):
        self.cached = cached
        self._cache: dict[Fraction, z3.ArithRef] = {}
        self._ctx = None  # the context the cache belongs to (a new default context clears it)

    def const(self, f: Fraction) -> z3.ArithRef:
        """The exact Z3 rational of ``f`` (as :func:`q`; cached when the builder caches)."""
        if not self.cached:
            return _rational(f)
        ctx = z3.main_ctx()
        if self._ctx is not ctx or len(self._cache) > 50000:
            self._cache.clear()
            self._ctx = ctx
        hit = self._cache.get(f)
        if hit is None:
            hit = self._cache[f] = q(f)
        return hit

    def scaled(self, a: Fraction, x):
        """``a * x`` for an exact ``a`` and a term ``x`` (a number ``x``: the number)."""
        if isinstance(x, Fraction):
            return a * x
        if a == 1:
            return x
        if a == -1 and not self.cached:
            return z3.ArithRef(z3.z3core.Z3_mk_unary_minus(x.ctx.ref(), x.as_ast()), x.ctx)
        return _mk(z3.z3core.Z3_mk_mul, [self.const(a), x])

    def linear(self, parts: Sequence) -> Fraction | z3.ArithRef:
        """The sum of exact numbers and Z3 terms: a Fraction when every part is one, else one
        term with the numbers folded into a last constant."""
        const = Fraction(0)
        out = []
        for x in parts:
            if isinstance(x, Fraction):
                const += x
            else:
                out.append(x)
        if not out:
            return const
        if const:
            out.append(self.const(const))
        return out[0] if len(out) == 1 else add(out)

    def equal(self, x: z3.ArithRef, y) -> z3.BoolRef:
        """``x == y`` for a term ``x`` and a term or an exact number ``y``."""
        y = self.const(y) if isinstance(y, Fraction) else y
        return z3.BoolRef(z3.z3core.Z3_mk_eq(x.ctx.ref(), x.as_ast(), y.as_ast()), x.ctx)


TERMS = Terms(cached=False)
CACHED = Terms(cached=True)


def conjunction(xs: Sequence[z3.BoolRef]) -> z3.BoolRef:
    """``z3.And(xs)`` (``True`` for none, the term itself for one) without coercions."""
    if not xs:
        return z3.BoolVal(True)
    return xs[0] if len(xs) == 1 else _mk(z3.z3core.Z3_mk_and, xs, z3.BoolRef)


def disjunction(xs: Sequence[z3.BoolRef]) -> z3.BoolRef:
    """``z3.Or(xs)`` (``False`` for none, the term itself for one) without coercions."""
    if not xs:
        return z3.BoolVal(False)
    return xs[0] if len(xs) == 1 else _mk(z3.z3core.Z3_mk_or, xs, z3.BoolRef)


def model_value(m: z3.ModelRef, x: z3.ArithRef) -> Fraction:
    """:func:`value_of` for a variable, through the C API (one evaluation and one numeral
    string per value; the exact rational, never a decimal approximation)."""
    ctx = m.ctx
    out = (z3.Ast * 1)()
    if z3.z3core.Z3_model_eval(ctx.ref(), m.model, x.as_ast(), True, out):
        a = out[0]
        if z3.z3core.Z3_get_ast_kind(ctx.ref(), a) == z3.Z3_NUMERAL_AST:
            return Fraction(z3.z3core.Z3_get_numeral_string(ctx.ref(), a))
    return value_of(m, x)


class VarStore:
    """Z3 ``Real`` variables keyed by ``(signal, t)``: one per decision variable, created on
    first use and shared by every encoding that mentions the same key."""

    def __init__(self, prefix: str = ""):
        self.prefix = prefix
        self._vars: dict[tuple[str, int], z3.ArithRef] = {}

    def __call__(self, name: str, t: int) -> z3.ArithRef:
        key = (name, t)
        v = self._vars.get(key)
        if v is None:
            v = self._vars[key] = z3.Real(f"{self.prefix}{name}@{t}")
        return v

    def __contains__(self, key) -> bool:
        return key in self._vars

    def items(self):
        return self._vars.items()


def _const(x) -> Fraction | None:
    """The exact value of a number or a Z3 rational literal; ``None`` for anything symbolic."""
    if isinstance(x, z3.ExprRef):
        return x.as_fraction() if z3.is_rational_value(x) else None
    return to_fraction(x)


def _entry(trace: SymTrace, name: str, t: int):
    """``trace[name][t]``, or a TraceError naming the missing signal or step."""
    try:
        seq = trace[name]
    except KeyError:
        raise TraceError(
            f"signal {name!r} is not in the symbolic trace (has: {', '.join(sorted(trace))})"
        ) from None
    if t >= len(seq):
        raise TraceError(f"signal {name!r} has no value at step {t} (length {len(seq)})")
    return seq[t]


def linear_value(p: Pred, trace: SymTrace, t: int):
    """``sum c_i s_i(t) - const``: the signed quantity of a predicate before its sign.

    A ``Fraction`` when every signal it reads is a constant at ``t`` (the executed past of a
    receding-horizon window), so the encodings fold it instead of building Z3 terms."""
    parts = []
    folded = -p.const
    for name, c in p.terms:
        s = _entry(trace, name, t)
        k = _const(s)
        if k is not None:
            folded += c * k
        else:
            parts.append(s if c == 1 else q(c) * s)
    if not parts:
        return folded
    lhs = z3.Sum(parts) if len(parts) > 1 else parts[0]
    return lhs + q(folded) if folded != 0 else lhs


class Threshold:
    """A symbolic threshold for :func:`at_least`: ``sign * var`` with ``var`` a Z3 Real, so
    one encoding of ``rho(phi) >= r`` serves every value of ``r`` (bound per query)."""

    __slots__ = ("var", "sign")

    def __init__(self, var: z3.ArithRef, sign: int = 1):
        self.var, self.sign = var, sign

    def __neg__(self) -> Threshold:
        return Threshold(self.var, -self.sign)

    def __hash__(self) -> int:
        return hash((self.var.get_id(), self.sign))

    def __eq__(self, other) -> bool:
        return (isinstance(other, Threshold) and other.sign == self.sign
                and other.var.eq(self.var))

    def term(self) -> z3.ArithRef:
        return self.var if self.sign > 0 else -self.var


def _cmp(v, op: str, k) -> z3.BoolRef:
    """``v op k`` for a Z3 term or (folded) a number; ``k`` a Fraction or a Threshold."""
    if isinstance(k, Threshold):
        kq, v = k.term(), q(v) if isinstance(v, Fraction) else v
    elif isinstance(v, Fraction):
        return z3.BoolVal({">=": v >= k, ">": v > k, "<=": v <= k, "<": v < k}[op])
    else:
        kq = q(k)
    return {">=": v >= kq, ">": v > kq, "<=": v <= kq, "<": v < kq}[op]


def _and(xs) -> z3.BoolRef:
    """Conjunction that drops ``true`` and absorbs ``false`` (folded constants)."""
    keep = []
    for x in xs:
        if z3.is_false(x):
            return z3.BoolVal(False)
        if not z3.is_true(x):
            keep.append(x)
    if not keep:
        return z3.BoolVal(True)
    return keep[0] if len(keep) == 1 else z3.And(keep)


def _or(xs) -> z3.BoolRef:
    keep = []
    for x in xs:
        if z3.is_true(x):
            return z3.BoolVal(True)
        if not z3.is_false(x):
            keep.append(x)
    if not keep:
        return z3.BoolVal(False)
    return keep[0] if len(keep) == 1 else z3.Or(keep)


def _not(x) -> z3.BoolRef:
    if z3.is_true(x):
        return z3.BoolVal(False)
    if z3.is_false(x):
        return z3.BoolVal(True)
    return z3.Not(x)


def _check(phi: Formula, trace: SymTrace, t: int) -> None:
    """Reject t < 0 and traces too short for ``phi``'s horizon (per-signal lengths are
    checked again at each access, for traces whose signals differ in length)."""
    if t < 0:
        raise TraceError(f"t must be >= 0, got {t}")
    need = t + horizon(phi)
    short = [n for n in signals(phi) if n in trace and len(trace[n]) <= need
             and not _reads_only_before(phi, n, len(trace[n]) - 1, t)]
    if short:
        raise TraceError(
            f"formula reads up to step {need} but signal(s) {', '.join(sorted(short))} end "
            f"before it (horizon {horizon(phi)} from t={t})"
        )


def _reads_only_before(phi: Formula, name: str, last: int, t: int) -> bool:
    times = [k for p, ks in read_times(phi, t).items() if name in p.signals for k in ks]
    return max(times, default=-1) <= last


# --------------------------------------------------------------------------- Boolean semantics


def holds(phi: Formula, trace: SymTrace, t: int = 0) -> z3.BoolRef:
    """Z3 formula true iff ``(xi, t) |= phi`` in the Boolean semantics."""
    _check(phi, trace, t)
    return _Holds(trace).visit(phi, t)


class _Encoding:
    """What the encodings (walkers below) share: the symbolic trace, the memo of temporal
    nodes, one per top-level call (:func:`~synth.visitor.memoized`), and the solve's clock
    (:func:`synth.clock.ticker`, ``None`` outside a solve's guard): each predicate instance
    ticks it, so an encoding stops with :class:`~synth.errors.SolverTimeout` within a few
    instances of the deadline instead of running on past the budget."""

    __slots__ = ("trace", "memo", "clock")

    def __init__(self, trace: SymTrace):
        self.trace = trace
        self.memo: dict = {}
        self.clock = ticker()


class _Holds(_Encoding, FormulaVisitor):
    """``visit(phi, t)``: the Boolean semantics (each predicate with its own strictness)."""

    __slots__ = ()

    def visit_bool_const(self, phi: BoolConst, t: int):
        return z3.BoolVal(phi.value)

    def visit_pred(self, phi: Pred, t: int):
        if self.clock is not None:
            self.clock.tick()
        v = linear_value(Pred(phi.terms, ">=", Fraction(0)), self.trace, t)
        return _cmp(v, phi.op, phi.const)

    def visit_not(self, phi: Not, t: int):
        return _not(self.visit(phi.arg, t))

    def visit_and(self, phi: And, t: int):
        return _and(self.visit(c, t) for c in phi.args)

    def visit_or(self, phi: Or, t: int):
        return _or(self.visit(c, t) for c in phi.args)

    def visit_implies(self, phi: Implies, t: int):
        return _or([_not(self.visit(phi.lhs, t)), self.visit(phi.rhs, t)])

    @memoized
    def visit_always(self, phi: Always, t: int):
        return _and(self.visit(phi.arg, k) for k in range(t + phi.a, t + phi.b + 1))

    @memoized
    def visit_eventually(self, phi: Eventually, t: int):
        return _or(self.visit(phi.arg, k) for k in range(t + phi.a, t + phi.b + 1))

    @memoized
    def visit_until(self, phi: Until, t: int):
        options = []
        for k in range(t + phi.a, t + phi.b + 1):
            before = [self.visit(phi.lhs, j) for j in range(t, k)]
            options.append(_and([self.visit(phi.rhs, k), *before]))
        return _or(options)


# --------------------------------------------------------------------------- thresholds


def at_least(phi: Formula, trace: SymTrace, c=0, t: int = 0, strict: bool = False, *,
             terms: Terms | None = None) -> z3.BoolRef:
    """Z3 formula true iff ``rho(phi, t) >= c`` (``> c`` when ``strict``).

    With ``c = eps > 0`` this is the eps-strengthened formula of the paper's eps-completeness
    argument (Thm. "eps-Completeness"): it ignores the predicates' own strictness, which only
    matters at robustness exactly 0. ``c`` may be a :class:`Threshold` (a Z3 variable).

    ``terms`` chooses the form of the (equivalent) terms; Z3's models depend on it
    (:class:`Terms`), so each solver keeps the form it was measured with:

    * ``None`` (default): each predicate's robustness on one side of its comparison and the
      threshold on the other (``-(x - 3) >= c``), negation as ``Not`` with the strictness
      flipped, ``true``/``false`` folded out of conjunctions and disjunctions;
    * a builder (the affine solvers pass :data:`CACHED`): negation pushed into the
      predicates (``rho(!f) >= c`` is ``rho(f) <= -c``), each predicate one comparison of its
      symbolic part with one constant built by ``terms`` (``S >= c - c0``, ``S <= -c - c0``;
      a threshold variable joins ``S``: ``S - m >= -c0``), and/or nodes not folded.
    """
    _check(phi, trace, t)
    return _AtLeast(trace, terms).visit(
        phi, t, c if isinstance(c, Threshold) else to_fraction(c), strict, False)


class _AtLeast(_Encoding, FormulaVisitor):
    """``visit(phi, t, c, strict, up)``: ``rho(phi, t) >= c`` (``<= c`` when ``up``; ``>`` or
    ``<`` when ``strict``) as a Boolean formula over the predicates shifted by ``c`` (min/max
    commute with thresholds, and swap under ``up``). ``up`` is only ever set with a builder
    (:func:`at_least`), which pushes negation into the predicates."""

    __slots__ = ("terms", "moved")

    def __init__(self, trace: SymTrace, terms: Terms | None):
        super().__init__(trace)
        self.terms = terms
        self.moved: dict[int, z3.ArithRef] = {}

    def _join(self, xs, conj: bool) -> z3.BoolRef:
        if self.terms is None:  # folds constants (and stops at an absorbing one)
            return _and(xs) if conj else _or(xs)
        xs = list(xs)
        return conjunction(xs) if conj else disjunction(xs)

    def _negated(self, f: Formula, t: int, c, strict: bool, up: bool) -> z3.BoolRef:
        """``rho(!f, t) >= c`` (``<= c`` when ``up``)."""
        if self.terms is None:
            # rho(!f) >= c <=> !(rho(f) > -c);   rho(!f) > c <=> !(rho(f) >= -c)
            return _not(self.visit(f, t, -c, not strict, up))
        return self.visit(f, t, -c, strict, not up)  # rho(!f) >= c <=> rho(f) <= -c

    def visit_bool_const(self, phi: BoolConst, t: int, c, strict: bool, up: bool):
        # rho(true) = +inf >= c always; rho(false) = -inf never (and the reverse for <= c)
        return z3.BoolVal(phi.value != up)

    def visit_pred(self, phi: Pred, t: int, c, strict: bool, up: bool):
        if self.clock is not None:
            self.clock.tick()
        if self.terms is not None:
            return self._compare(phi, t, c, strict, up)
        v = linear_value(phi, self.trace, t)
        r = v if phi.sign > 0 else -v
        return _cmp(r, ">" if strict else ">=", c)

    def _compare(self, p: Pred, t: int, c, strict: bool, up: bool) -> z3.BoolRef:
        """``k (S + c0) >= d`` for ``rho(p, t) >= c`` (``k = sign``, ``d = c``) or ``<= c``
        (``k = -sign``, ``d = -c``), with ``S + c0`` the predicate's linear value (``S`` its
        symbolic part): one comparison ``S >= d - c0`` (``k = 1``) or ``S <= -d - c0`` for a
        number ``d``, ``S - d >= -c0`` or ``S + d <= -c0`` for a threshold variable."""
        b = self.terms
        k, d = (-p.sign, -c) if up else (p.sign, c)
        lhs: list[z3.ArithRef] = []
        c0 = -p.const
        tr = self.trace
        for name, a in p.terms:
            try:
                x = tr[name][t]
            except (KeyError, IndexError):
                x = _entry(tr, name, t)  # raises the TraceError naming what is missing
            if isinstance(x, Fraction):
                c0 += a * x
            elif isinstance(x, z3.ExprRef):
                lhs.append(b.scaled(a, x))
            else:
                c0 += a * to_fraction(x)
        if isinstance(d, Threshold):
            lhs.append(self._moved(d, k))
            rhs = -c0
        else:
            if not lhs:
                return z3.BoolVal(k * c0 > d if strict else k * c0 >= d)
            rhs = k * d - c0
        s = lhs[0] if len(lhs) == 1 else add(lhs)
        core = z3.z3core
        mk = ((core.Z3_mk_gt if strict else core.Z3_mk_ge) if k > 0
              else (core.Z3_mk_lt if strict else core.Z3_mk_le))
        return z3.BoolRef(mk(s.ctx.ref(), s.as_ast(), b.const(rhs).as_ast()), s.ctx)

    def _moved(self, d: Threshold, k: int) -> z3.ArithRef:
        """The threshold's term moved to the predicate's side: ``-d`` (``k > 0``) or ``d``,
        built once per call (one variable per call: ``d`` is ``+-`` the top-level one)."""
        key = k * d.sign
        hit = self.moved.get(key)
        if hit is None:
            hit = self.moved[key] = (-d).term() if k > 0 else d.term()
        return hit

    def visit_not(self, phi: Not, t: int, c, strict: bool, up: bool):
        return self._negated(phi.arg, t, c, strict, up)

    def visit_and(self, phi: And, t: int, c, strict: bool, up: bool):
        return self._join((self.visit(a, t, c, strict, up) for a in phi.args), not up)

    def visit_or(self, phi: Or, t: int, c, strict: bool, up: bool):
        return self._join((self.visit(a, t, c, strict, up) for a in phi.args), up)

    def visit_implies(self, phi: Implies, t: int, c, strict: bool, up: bool):
        return self._join([self._negated(phi.lhs, t, c, strict, up),
                           self.visit(phi.rhs, t, c, strict, up)], up)

    @memoized
    def visit_always(self, phi: Always, t: int, c, strict: bool, up: bool):
        return self._join((self.visit(phi.arg, k, c, strict, up)
                           for k in range(t + phi.a, t + phi.b + 1)), not up)

    @memoized
    def visit_eventually(self, phi: Eventually, t: int, c, strict: bool, up: bool):
        return self._join((self.visit(phi.arg, k, c, strict, up)
                           for k in range(t + phi.a, t + phi.b + 1)), up)

    @memoized
    def visit_until(self, phi: Until, t: int, c, strict: bool, up: bool):
        # Each form encodes the operands in its measured order (the order fixes the new
        # terms' ids, on which Z3's search depends): lhs first by default, rhs with a builder.
        rhs_first = self.terms is not None
        options = []
        for k in range(t + phi.a, t + phi.b + 1):
            head = self.visit(phi.rhs, k, c, strict, up) if rhs_first else None
            before = [self.visit(phi.lhs, j, c, strict, up) for j in range(t, k)]
            if not rhs_first:
                head = self.visit(phi.rhs, k, c, strict, up)
            options.append(self._join([head, *before], not up))
        return self._join(options, up)


# --------------------------------------------------------------------------- robustness term


class _Inf:
    """+inf / -inf sentinels for ``true``/``false`` inside robustness terms."""

    __slots__ = ("sign",)

    def __init__(self, sign: int):
        self.sign = sign

    def __neg__(self) -> _Inf:
        return POS_INF if self.sign < 0 else NEG_INF


POS_INF = _Inf(1)
NEG_INF = _Inf(-1)


def _min(xs):
    xs = [x for x in xs if x is not POS_INF]
    if any(x is NEG_INF for x in xs):
        return NEG_INF
    if not xs:
        return POS_INF
    out = xs[0]
    for x in xs[1:]:
        out = z3.If(x < out, x, out)
    return out


def _max(xs):
    return _neg(_min([_neg(x) for x in xs]))


def _neg(x):
    return -x


def robustness_term(phi: Formula, trace: SymTrace, t: int = 0):
    """``rho(phi, t)`` as a Z3 arithmetic term (Eq. robust_STL; min/max as ``If``).

    Returns a Z3 term, or raises :class:`~synth.errors.SynthError` when the value is +-inf
    (the formula is ``true``/``false`` after absorbing constants), which has no Z3 term.
    """
    _check(phi, trace, t)
    r = _RobustnessTerm(trace).visit(phi, t)
    if isinstance(r, _Inf):
        raise SynthError(f"robustness of {phi} is {'+' if r.sign > 0 else '-'}inf: no Z3 term")
    return r


class _RobustnessTerm(_Encoding, FormulaVisitor):
    """``visit(phi, t)``: ``rho(phi, t)`` as a Z3 term, or the sentinel ``POS_INF``/``NEG_INF``."""

    __slots__ = ()

    def visit_bool_const(self, phi: BoolConst, t: int):
        return POS_INF if phi.value else NEG_INF

    def visit_pred(self, phi: Pred, t: int):
        if self.clock is not None:
            self.clock.tick()
        v = linear_value(phi, self.trace, t)
        v = q(v) if isinstance(v, Fraction) else v
        return v if phi.sign > 0 else -v

    def visit_not(self, phi: Not, t: int):
        return _neg(self.visit(phi.arg, t))

    def visit_and(self, phi: And, t: int):
        return _min([self.visit(a, t) for a in phi.args])

    def visit_or(self, phi: Or, t: int):
        return _max([self.visit(a, t) for a in phi.args])

    def visit_implies(self, phi: Implies, t: int):
        return _max([_neg(self.visit(phi.lhs, t)), self.visit(phi.rhs, t)])

    @memoized
    def visit_always(self, phi: Always, t: int):
        return _min([self.visit(phi.arg, k) for k in range(t + phi.a, t + phi.b + 1)])

    @memoized
    def visit_eventually(self, phi: Eventually, t: int):
        return _max([self.visit(phi.arg, k) for k in range(t + phi.a, t + phi.b + 1)])

    @memoized
    def visit_until(self, phi: Until, t: int):
        options = []
        for k in range(t + phi.a, t + phi.b + 1):
            before = [self.visit(phi.lhs, j) for j in range(t, k)]
            options.append(_min([self.visit(phi.rhs, k), *before]))
        return _max(options)
