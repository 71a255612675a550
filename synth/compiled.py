"""A window formula compiled once into arrays of predicate instances (issue 18, latency).

The linear fragment's two walks (:mod:`synth.linear`) -- the plan search's region selection
and the exact certificate's linearization -- visit every node of a window formula at every
step, although a receding-horizon loop asks the same formula (equal structure, the same
predicates at the same times) of windows that differ only in their numbers: the start state,
the executed past and the plan. :class:`Compiled` unrolls the formula once, per system,
horizon and formula: every predicate instance ``(p, t)`` becomes one *leaf* row of arrays
(the float form of :meth:`synth.linear._Lin.instance_float` and the exact integer form of
:meth:`synth.linear._Lin.instance`), and the Boolean structure a small tree of leaf indices.
A step then computes the parts of every leaf that depend on the start state and the plan
with a few matrix products, and walks only the tree.

What each walk returns is exactly what the walker it replaces returns (the same three-valued
results, the same order of rows, the same short-circuits, the same calls of the worst-case
bounds, so the same LPs are asked in the same order): ``tests/synth/test_compiled.py``
compares them on random formulas and windows. Only the arithmetic is batched: the float
products of the selection may differ from the walker's in the last bit (a candidate's
numbers: the certificate is exact), and the exact products are the same integers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .stl import Always, And, BoolConst, Eventually, Formula, Implies, Not, Or, Pred

__all__ = ["Alternatives", "Compiled", "plain"]


class Alternatives(tuple):
    """A disjunction of two or more undecided parts in a linearization: its options, each a
    conjunction (a list of rows ``(g, f, strict)`` and further alternatives). It holds for
    every disturbance when one option's rows all do -- sufficient, not necessary (the
    disturbances may split between the options; then the exact check decides)."""

    __slots__ = ()


def plain(items) -> bool:
    """Whether a linearized conjunction is rows only (no :class:`Alternatives`)."""
    return not any(isinstance(x, Alternatives) for x in items)

# node kinds: (LEAF, r) | (CONST, bool) | (NONE, None) | (AND, children) | (OR, children)
# | (IMPLIES, (not_lhs, rhs)) | (NOT, child) -- NOT only around a non-predicate
LEAF, CONST, NONE, AND, OR, IMPLIES, NOT = range(7)


class Compiled:
    """One formula at ``t = 0`` over one unrolling ``lin`` (:class:`synth.linear._Lin`), as
    leaf arrays and a tree (module docstring). Built by :meth:`of`, cached per ``lin`` and
    formula (structural equality)."""

    _cache: dict[tuple, Compiled] = {}
    _by_id: dict[tuple, tuple] = {}  # (id(lin), id(phi)) -> (phi, compiled): no hashing

    @classmethod
    def of(cls, lin, phi: Formula) -> Compiled:
        fast = cls._by_id.get((id(lin), id(phi)))
        if fast is not None and fast[0] is phi and fast[1].lin is lin:
            return fast[1]
        key = (id(lin), phi)  # an equal formula (a window's, rebuilt each step): its hash
        got = cls._cache.get(key)
        if got is None or got.lin is not lin:
            if len(cls._cache) > 64:
                cls._cache.clear()
            got = cls._cache[key] = cls(lin, phi)
        if len(cls._by_id) > 256:
            cls._by_id.clear()
        cls._by_id[(id(lin), id(phi))] = (phi, got)
        return got

    def __init__(self, lin, phi: Formula):
        self.lin = lin
        self._index: dict[tuple[int, int], int] = {}
        self._insts: list = []
        self._preds: list = []  # the Pred objects kept alive (the instances are keyed by id)
        self.outside = False  # an instance reads outside the run, or a node is not compiled
        self.tree = self._compile(phi, 0)
        L, n_x, n_u = len(self._insts), lin.n_x, lin.H * lin.n_u
        self.size = L
        self.strict = [inst[4] for inst in self._insts]
        self.gains = [inst[2] for inst in self._insts]
        self.has_w = [bool(any(g)) for g in self.gains]
        fl = [lin.instance_float(p, t) for p, t in self._preds]
        self.GXf = np.array([f[0] for f in fl], dtype=float).reshape(L, n_x)
        self.GUf = np.array([f[1] for f in fl], dtype=float).reshape(L, n_u)
        self.Cf = np.array([f[2] for f in fl], dtype=float)
        self.Nf = [f[3] for f in fl]
        self.gu_rows = [f[1] for f in fl]  # the walker's own arrays (the region's rows)
        self.has_u = [bool(f[1].any()) for f in fl]
        self.GXi = np.array([inst[0] for inst in self._insts], dtype=object).reshape(L, n_x)
        self.GUi = np.array([inst[1] for inst in self._insts], dtype=object).reshape(L, n_u)
        self.Ci = np.array([inst[3] for inst in self._insts], dtype=object)
        self.u_rows = np.flatnonzero([any(inst[1]) for inst in self._insts])  # read an input
        # those leaves grouped by how many leading inputs they read (a state at time t reads
        # the inputs before t): one product per group over its leading inputs only
        span = {int(r): 1 + int(np.flatnonzero(self.GUi[r])[-1]) for r in self.u_rows}
        self.u_groups = [(rows, k, self.GUi[np.ix_(rows, np.arange(k))])
                         for k in sorted(set(span.values()))
                         for rows in [np.array([r for r in self.u_rows if span[int(r)] == k])]]
        #: no instance reads an input and every one was compiled (the worst-case bound of an
        #: assumption row must not depend on the plan)
        self.free_of_u = not self.outside and not len(self.u_rows)

    # ------------------------------------------------------------------ compile

    def _leaf(self, p: Pred, t: int):
        inst = self.lin.instance(p, t)
        if inst is None:
            self.outside = True
            return (NONE, None)
        key = (id(p), t)
        r = self._index.get(key)
        if r is None:
            r = self._index[key] = len(self._insts)
            self._insts.append(inst)
            self._preds.append((p, t))
        return (LEAF, r)

    def _compile(self, phi: Formula, t: int):
        if isinstance(phi, Pred):
            return self._leaf(phi, t)
        if isinstance(phi, BoolConst):
            return (CONST, phi.value)
        if isinstance(phi, Not):
            return self._not(phi.arg, t)
        if isinstance(phi, And):
            return self._and([self._compile(f, t) for f in phi.args])
        if isinstance(phi, Always):
            return self._and([self._compile(phi.arg, t + s) for s in range(phi.a, phi.b + 1)])
        if isinstance(phi, Or):
            return (OR, tuple(self._compile(f, t) for f in phi.args))
        if isinstance(phi, Eventually):
            return (OR, tuple(self._compile(phi.arg, t + s) for s in range(phi.a, phi.b + 1)))
        if isinstance(phi, Implies):
            return (IMPLIES, (self._not(phi.lhs, t), self._compile(phi.rhs, t)))
        self.outside = True
        return (NONE, None)  # Until, and anything else: outside the fragment

    def _not(self, arg: Formula, t: int):
        if isinstance(arg, Pred):
            return self._leaf(self.lin.negated(arg), t)
        return (NOT, self._compile(arg, t))

    @staticmethod
    def _and(children):
        """A conjunction, its conjunctions flattened (both walks read a nested conjunction's
        first failing part in the same depth-first order as the flat one's)."""
        flat = []
        for c in children:
            if c[0] == AND:
                flat.extend(c[1])
            else:
                flat.append(c)
        return (AND, tuple(flat))

    # ------------------------------------------------------------------ the selection

    def select(self, x0: np.ndarray, u0: np.ndarray, bound, tol: float):
        """The plan search's region rows (:class:`synth.linear._Region`) at the warm start
        ``u0`` from the start state ``x0`` (floats), ``bound(g)`` the float worst case of gain
        ``g`` (asked lazily, in the node-by-node walker's order): ``(rows, chose, leaves)``
        (the leaves whose rows they are, the region's name across steps) or ``(None, chose,
        ())``."""
        fixed = (self.GXf @ x0 if self.GXf.shape[1] else np.zeros(self.size)) + self.Cf
        at_u0 = self.GUf @ u0 if self.GUf.shape[1] else np.zeros(self.size)
        sel = _Selection(self, fixed.tolist(), at_u0.tolist(), bound, tol)
        idx = sel.visit(self.tree)
        if idx is None:
            return None, sel.chose, ()
        rows = [(self.gu_rows[r], sel.rhs[r], self.strict[r], max(sel.slack[r], 0.0))
                for r in idx]
        return rows, sel.chose, tuple(idx)

    # ------------------------------------------------------------------ the linearization

    def linearize(self, win, c):
        """:meth:`synth.linear._Window.linearize` of the formula at ``t = 0`` with the
        controls ``c`` (a :class:`synth.linear._Controls`): a truth value, a list of rows
        ``(g, f, strict)`` and :class:`Alternatives`, or ``None``: the walker's answer."""
        if c.K is None:  # a plan: f = gx . x0 + gu . u + c V, g = gw (exact integers)
            f = (self.GXi.dot(win.x0_i) if self.GXi.shape[1] else 0) + self.Ci * win.V
            if len(self.u_rows):  # only the leaves that read an input (none: an assumption)
                f = np.array(np.broadcast_to(f, (self.size,)), dtype=object)
                for rows, k, G in self.u_groups:  # each leaf over the inputs before its time
                    f[rows] += G.dot(c.u[:k])
            values = [int(v) for v in np.broadcast_to(f, (self.size,))]
            leaf = self._plan_leaf(values)
        else:
            insts = self._insts

            def leaf(r):
                g, fv = win.row(c, insts[r])
                return _holds(fv, insts[r][4]) if not any(g) else [(g, fv, insts[r][4])]
        return _linearize(self.tree, leaf)

    def _plan_leaf(self, values):
        gains, has_w, strict = self.gains, self.has_w, self.strict

        def leaf(r):
            return [(gains[r], values[r], strict[r])] if has_w[r] else _holds(values[r],
                                                                              strict[r])
        return leaf


class _Selection:
    """One walk of :meth:`Compiled.select` (the walker's ``chose`` flag and each leaf's
    right-hand side and slack)."""

    __slots__ = ("c", "fixed", "at_u0", "bound", "tol", "chose", "rhs", "slack")

    def __init__(self, c: Compiled, fixed, at_u0, bound, tol):
        self.c, self.fixed, self.at_u0, self.bound, self.tol = c, fixed, at_u0, bound, tol
        self.chose = False
        self.rhs: dict[int, float] = {}
        self.slack: dict[int, float] = {}

    def leaf(self, r: int):
        c = self.c
        m = self.bound(c.gains[r]) / c.Nf[r] if c.has_w[r] else 0.0
        rhs = -(self.fixed[r] + m)
        slack = self.at_u0[r] - rhs
        if slack < -self.tol * (1.0 + abs(rhs)):
            return None
        self.rhs[r], self.slack[r] = rhs, slack
        return [r] if c.has_u[r] else []

    def visit(self, node) -> list[int] | None:
        kind, arg = node
        if kind == LEAF:
            return self.leaf(arg)
        if kind == AND:
            out: list[int] = []
            for child in arg:
                got = self.visit(child)
                if got is None:
                    return None
                out.extend(got)
            return out
        if kind == OR:
            return self._first(arg)
        if kind == IMPLIES:  # the conclusion first, then the negated premise
            return self._first((arg[1], arg[0]))
        if kind == CONST:
            return [] if arg else None
        return None  # NONE, and NOT around a non-predicate

    def _first(self, children):
        for i, child in enumerate(children):
            got = self.visit(child)
            if got is not None:
                self.chose |= i > 0
                return got
        return None


def _linearize(node, leaf) -> Any:
    """The linearization walk over the tree (the node-by-node walker's cases,
    ``tests/synth/test_compiled.py``)."""
    kind, arg = node
    if kind == LEAF:
        return leaf(arg)
    if kind == AND:
        rows: list = []
        for child in arg:
            got = _linearize(child, leaf)
            if got is None or got is False:
                return got
            if got is not True:
                rows.extend(got)
        return rows if rows else True
    if kind == OR:
        return _any(_linearize(child, leaf) for child in arg)
    if kind == IMPLIES:  # the negated premise first, then the conclusion
        return _any(_linearize(child, leaf) for child in arg)
    if kind == CONST:
        return arg
    if kind == NOT:
        got = _linearize(arg, leaf)
        return (not got) if isinstance(got, bool) else None
    return None


def _any(parts):
    """A disjunction of linearized parts: decided, one undecided part, or several as one
    :class:`Alternatives`."""
    undecided: list = []
    for got in parts:
        if got is True or got is None:
            return got
        if got is not False:
            undecided.append(got)
    if not undecided:
        return False
    return undecided[0] if len(undecided) == 1 else [Alternatives(undecided)]


def _holds(value, strict: bool) -> bool:
    return value > 0 if strict else value >= 0
