"""Causal decision trees: the reactive strategies of the paper's Sec. 4 ("Building a Decision
Tree").

A :class:`DecisionTree` node at depth ``k`` holds the input ``u_k`` and branches on the
disturbance ``w_k``: each branch is a closed cell ``[lo, hi]`` (a box of ``n_w`` intervals) and
the subtree to follow when ``w_k`` lies in it. Nodes at depth ``H - 1`` have no branches. So
``u_k`` depends only on ``w_0 .. w_{k-1}``: the tree is causal by construction. A dominant
(open-loop) stretch is a chain: one branch whose cell is the whole set.

JSON form (``to_json``/``from_json`` round-trip exactly)::

    {"u": [..n_u..], "branches": [{"lo": [..n_w..], "hi": [..n_w..], "child": {...}}, ...]}

Numbers are JSON numbers when a float represents them exactly, else exact strings ``"p/q"``
(a model value such as 1/3 must survive the round trip for :meth:`DecisionTree.verify`).

:meth:`DecisionTree.verify` is an independent exact check with Z3: for every root-to-leaf
path, ``phi`` holds for all disturbances in the path's cells (and in ``W`` at the last step)
under the path's inputs, and every node's cells cover ``W``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import z3

from .errors import SynthError
from .smt import holds, q
from .stl import to_fraction
from .systems import Box, Choices


class PolicyError(SynthError, ValueError):
    """A disturbance history the tree has no branch for (outside every cell), or of the wrong
    length or shape."""


class TreeError(SynthError, ValueError):
    """A malformed tree (JSON of the wrong shape, inconsistent dimensions)."""


def _num(x: Any) -> Fraction:
    try:
        return to_fraction(x)
    except (SynthError, TypeError, ValueError) as exc:
        raise TreeError(f"not a number: {x!r} ({exc})") from exc


def _json_num(x: Fraction):
    if x.denominator == 1 and abs(x.numerator) < 2**53:
        return int(x.numerator)
    f = float(x)
    if Fraction(f) == x:
        return f
    return f"{x.numerator}/{x.denominator}"


def _fmt(x: Fraction) -> str:
    if x.denominator == 1:
        return str(x.numerator)
    f = float(x)
    if Fraction(f) == x and len(repr(f)) <= 12:
        return repr(f)
    return f"{f:.6g}"


@dataclass(frozen=True, slots=True)
class Branch:
    """A closed cell ``lo <= w_k <= hi`` (componentwise) and the subtree for it."""

    lo: tuple[Fraction, ...]
    hi: tuple[Fraction, ...]
    child: DecisionTree

    def __post_init__(self) -> None:
        lo = tuple(_num(v) for v in self.lo)
        hi = tuple(_num(v) for v in self.hi)
        if len(lo) != len(hi):
            raise TreeError(f"cell bounds of different lengths: lo {lo}, hi {hi}")
        if any(a > b for a, b in zip(lo, hi, strict=True)):
            raise TreeError(f"empty cell: lo {[str(v) for v in lo]} > hi {[str(v) for v in hi]}")
        if not isinstance(self.child, DecisionTree):
            raise TreeError(f"a branch's child must be a DecisionTree, got "
                            f"{type(self.child).__name__}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    def contains(self, w: Sequence[Fraction]) -> bool:
        return all(a <= v <= b for a, v, b in zip(self.lo, w, self.hi, strict=True))


@dataclass(frozen=True, slots=True)
class DecisionTree:
    """One node: ``u`` (the exact input ``u_k``, ``n_u`` Fractions) and ``branches`` on ``w_k``.

    ``u_float`` gives the floats. Trees are immutable; build them bottom-up.
    """

    u: tuple[Fraction, ...]
    branches: tuple[Branch, ...] = ()

    def __post_init__(self) -> None:
        u = self.u
        if not isinstance(u, (list, tuple)):
            u = (u,)
        object.__setattr__(self, "u", tuple(_num(v) for v in u))
        br = tuple(self.branches)
        for b in br:
            if not isinstance(b, Branch):
                raise TreeError(f"branches must be Branch objects, got {type(b).__name__}")
        if br:
            n = len(br[0].lo)
            if any(len(b.lo) != n for b in br):
                raise TreeError("cells of one node have different dimensions")
        object.__setattr__(self, "branches", br)

    # ------------------------------------------------------------------ construction

    @classmethod
    def chain(cls, controls: Sequence[Sequence[Any]], W: Sequence[Sequence[Box | Choices]]
              ) -> DecisionTree:
        """The chain of an open-loop sequence: ``controls[k]`` at depth ``k``, one branch per
        node whose cell is the whole set ``W[k]`` (``W[k]`` lists the sets of ``w_k``)."""
        node = cls(tuple(controls[-1]))
        for k in range(len(controls) - 2, -1, -1):
            lo = tuple(s.lo for s in W[k])
            hi = tuple(s.hi for s in W[k])
            node = cls(tuple(controls[k]), (Branch(lo, hi, node),))
        return node

    # ------------------------------------------------------------------ structure

    @property
    def u_float(self) -> tuple[float, ...]:
        return tuple(float(v) for v in self.u)

    @property
    def size(self) -> int:
        """The number of nodes."""
        return 1 + sum(b.child.size for b in self.branches)

    @property
    def depth(self) -> int:
        """The number of levels (``H`` for a complete tree; 1 for a single node)."""
        return 1 + max((b.child.depth for b in self.branches), default=0)

    @property
    def leaves(self) -> int:
        return 1 if not self.branches else sum(b.child.leaves for b in self.branches)

    def paths(self):
        """Every root-to-leaf path as ``(us, cells)``: ``us`` the inputs ``u_0..u_{d-1}``,
        ``cells`` the ``d - 1`` cells ``(lo, hi)`` taken."""
        if not self.branches:
            yield (self.u,), ()
            return
        for b in self.branches:
            for us, cells in b.child.paths():
                yield (self.u, *us), ((b.lo, b.hi), *cells)

    def is_chain(self) -> bool:
        return len(self.branches) <= 1 and all(b.child.is_chain() for b in self.branches)

    def chain_controls(self) -> tuple[tuple[Fraction, ...], ...]:
        """The inputs along the only path of a chain."""
        if not self.is_chain():
            raise TreeError("not a chain: the tree branches")
        return next(self.paths())[0]

    # ------------------------------------------------------------------ policy

    def policy(self, w_history: Sequence[Any] = ()) -> tuple[Fraction, ...]:
        """``u_k`` for the disturbances ``w_0 .. w_{k-1}`` seen so far (``k = len(w_history)``).

        Each ``w_j`` is a sequence of ``n_w`` numbers (a bare number when ``n_w = 1``). Cells
        are closed; on a shared boundary the first listed branch is taken.

        Raises
        ------
        PolicyError
            when some ``w_j`` lies outside every cell of its node, or the history is longer
            than the tree's depth allows.
        """
        node = self
        for j, w in enumerate(w_history):
            wv = tuple(_num(v) for v in (w if isinstance(w, (list, tuple)) or
                                           hasattr(w, "__len__") else (w,)))
            if not node.branches:
                raise PolicyError(f"the tree has depth {self.depth}: a history of "
                                  f"{len(w_history)} disturbances is too long (at most "
                                  f"{self.depth - 1})")
            if len(wv) != len(node.branches[0].lo):
                raise PolicyError(f"w{j} has {len(wv)} entries but the cells have "
                                  f"{len(node.branches[0].lo)}")
            for b in node.branches:
                if b.contains(wv):
                    node = b.child
                    break
            else:
                cells = ", ".join(_cell_text(b.lo, b.hi) for b in node.branches)
                raise PolicyError(f"w{j} = {[_fmt(v) for v in wv]} lies outside every branch "
                                  f"of its node (cells: {cells})")
        return node.u

    # ------------------------------------------------------------------ JSON

    def to_json(self) -> dict:
        return {"u": [_json_num(v) for v in self.u],
                "branches": [{"lo": [_json_num(v) for v in b.lo],
                              "hi": [_json_num(v) for v in b.hi],
                              "child": b.child.to_json()} for b in self.branches]}

    @classmethod
    def from_json(cls, data: Any) -> DecisionTree:
        if not isinstance(data, dict) or "u" not in data:
            raise TreeError(f"a tree node must be an object with keys 'u' and 'branches', got "
                            f"{type(data).__name__}")
        extra = set(data) - {"u", "branches"}
        if extra:
            raise TreeError(f"unknown key(s) {', '.join(sorted(extra))} in a tree node")
        if not isinstance(data["u"], list):
            raise TreeError("'u' must be a list of numbers")
        branches = []
        for b in data.get("branches", []):
            if not isinstance(b, dict) or set(b) != {"lo", "hi", "child"}:
                raise TreeError("a branch must be an object with keys 'lo', 'hi', 'child'")
            branches.append(Branch(tuple(b["lo"]), tuple(b["hi"]), cls.from_json(b["child"])))
        return cls(tuple(data["u"]), tuple(branches))

    # ------------------------------------------------------------------ text

    def render(self, inputs: Sequence[str] | None = None,
               disturbances: Sequence[str] | None = None) -> str:
        """Indented text, e.g. ``u0 = 1`` then ``if w0 in [0, 0.625]: u1 = 0``."""
        lines: list[str] = []

        def u_text(node: DecisionTree, k: int) -> str:
            names = inputs or (["u"] if len(node.u) == 1 else
                               [f"u[{i}]" for i in range(len(node.u))])
            return "; ".join(f"{n}{k} = {_fmt(v)}" for n, v in zip(names, node.u, strict=True))

        def w_text(b: Branch, k: int) -> str:
            names = disturbances or (["w"] if len(b.lo) == 1 else
                                     [f"w[{i}]" for i in range(len(b.lo))])
            return " and ".join(f"{n}{k} in [{_fmt(a)}, {_fmt(c)}]"
                                for n, a, c in zip(names, b.lo, b.hi, strict=True))

        def go(node: DecisionTree, k: int, indent: str, head: str) -> None:
            lines.append(f"{indent}{head}{u_text(node, k)}")
            for b in node.branches:
                go(b.child, k + 1, indent + "  ", f"if {w_text(b, k)}: ")

        go(self, 0, "", "")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.render()

    # ------------------------------------------------------------------ verification

    def verify(self, problem, timeout_ms: int | None = None, reason: list | None = None) -> bool:
        """Exact, independent check that this tree wins ``problem``.

        * shape: depth ``H``, ``n_u`` inputs per node, ``n_w``-dimensional cells;
        * every ``u_k`` lies in its set;
        * coverage: at every node the cells cover ``W_k`` (1-D boxes: sorted and merged;
          finite sets: every value in some cell; otherwise one Z3 query "a ``w`` in ``W_k``
          outside every cell");
        * winning: for each root-to-leaf path, Z3 proves ``not phi`` unsatisfiable with the
          path's inputs and ``w_j`` in ``W_j`` intersected with the path's cell (``j < H-1``),
          ``w_{H-1}`` in ``W_{H-1}``: one query per leaf.

        Returns False on any failure (the first reason is appended to ``reason`` if given).
        """
        from .cegis import Arena

        def fail(msg: str) -> bool:
            if reason is not None:
                reason.append(msg)
            return False

        H, nu, nw = problem.horizon, problem.n_u, problem.n_w
        sysm = problem.system
        arena = Arena(problem, "u")
        w_sets = [[problem.set_at(n, t) for n in sysm.disturbances] for t in range(H)]
        u_sets = [[problem.set_at(n, t) for n in sysm.inputs] for t in range(H)]
        # shape, inputs in U, coverage
        stack = [(self, 0)]
        while stack:
            node, k = stack.pop()
            if len(node.u) != nu:
                return fail(f"a node at depth {k} has {len(node.u)} inputs, expected {nu}")
            for i, (v, s) in enumerate(zip(node.u, u_sets[k], strict=True)):
                if not s.contains(v):
                    return fail(f"u{k}[{i}] = {v} is outside its set {s}")
            if k == H - 1:
                if node.branches:
                    return fail(f"a node at depth {H - 1} (the last step) has branches")
                continue
            if not node.branches:
                return fail(f"a node at depth {k} has no branches; the tree must have depth {H}")
            for b in node.branches:
                if len(b.lo) != nw:
                    return fail(f"a cell at depth {k} has {len(b.lo)} coordinates, expected {nw}")
            if not _covers(node.branches, w_sets[k], timeout_ms):
                cells = ", ".join(_cell_text(b.lo, b.hi) for b in node.branches)
                return fail(f"the cells at depth {k} ({cells}) do not cover W = "
                            f"{[str(s) for s in w_sets[k]]}")
            stack.extend((b.child, k + 1) for b in node.branches)
        # winning, one query per leaf
        s = z3.Solver()
        if timeout_ms is not None:
            s.set("timeout", timeout_ms)
        s.add(*arena.domain(arena.adv_flat, arena.adv_sets))
        w_vars = arena.w_vars
        for us, cells in self.paths():
            u_flat = [v for row in us for v in row]
            tr = arena.sym_trace(u_flat, arena.adv_flat)
            s.push()
            try:
                for j, (lo, hi) in enumerate(cells):
                    for v, a, c in zip(w_vars[j], lo, hi, strict=True):
                        s.add(v >= q(a), v <= q(c))
                s.add(z3.Not(holds(problem.formula, tr)))
                r = s.check()
                if r != z3.unsat:
                    path = " / ".join(_cell_text(lo, hi) for lo, hi in cells)
                    what = "a refuting w exists" if r == z3.sat else "Z3 gave up"
                    return fail(f"leaf with u = {[[_fmt(v) for v in row] for row in us]} "
                                f"(cells {path}): {what}")
            finally:
                s.pop()
        return True


def _cell_text(lo, hi) -> str:
    return "x".join(f"[{_fmt(a)}, {_fmt(b)}]" for a, b in zip(lo, hi, strict=True))


def _covers(branches: Sequence[Branch], sets: Sequence[Box | Choices],
            timeout_ms: int | None) -> bool:
    """Whether the union of the closed cells contains the product of ``sets``."""
    if len(sets) == 1:
        s = sets[0]
        if isinstance(s, Choices):
            return all(any(b.lo[0] <= v <= b.hi[0] for b in branches) for v in s.values)
        # 1-D box: sweep the cells in order of their lower ends
        reach = s.lo
        for lo, hi in sorted((b.lo[0], b.hi[0]) for b in branches):
            if hi < s.lo:
                continue
            if lo > reach:
                return False  # the points in (reach, lo) -- or s.lo itself -- are uncovered
            reach = max(reach, hi)
            if reach >= s.hi:
                return True
        return False
    ws = [z3.Real(f"cover_w{i}") for i in range(len(sets))]
    slv = z3.Solver()
    if timeout_ms is not None:
        slv.set("timeout", timeout_ms)
    for v, st in zip(ws, sets, strict=True):
        if isinstance(st, Choices):
            slv.add(z3.Or([v == q(c) for c in st.values]))
        else:
            slv.add(v >= q(st.lo), v <= q(st.hi))
    for b in branches:
        slv.add(z3.Or([z3.Or(v < q(a), v > q(c)) for v, a, c in zip(ws, b.lo, b.hi, strict=True)]))
    return slv.check() == z3.unsat


__all__ = ["Branch", "DecisionTree", "PolicyError", "TreeError"]
