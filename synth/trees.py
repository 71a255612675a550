"""Causal decision trees: the reactive strategies of the paper's Sec. 4 ("Building a Decision
Tree").

A :class:`DecisionTree` node at depth ``k`` holds the input ``u_k`` and branches on the
disturbance ``w_k``: each branch is a closed cell ``[lo, hi]`` (a box of ``n_w`` intervals) and
the subtree to follow when ``w_k`` lies in it. Nodes at depth ``H - 1`` have no branches. So
``u_k`` depends only on ``w_0 .. w_{k-1}``: the tree is causal by construction. A dominant
(open-loop) stretch is a chain: one branch whose cell is the whole set.

A node may also carry an affine law of the disturbances already seen (the trees of affine
nodes of :mod:`synth.solvers.affine`, issue 11): ``gain`` holds one row per input, one
coefficient per value of ``w_0 .. w_{k-1}`` flattened in time order, and the node plays
``u + gain . w_seen``. ``gain=None`` (the default) is a constant node.

JSON form (``to_json``/``from_json`` round-trip exactly)::

    {"u": [..n_u..], "branches": [{"lo": [..n_w..], "hi": [..n_w..], "child": {...}}, ...]}
    {"u": [..n_u..], "gain": [[..k n_w..] x n_u], "branches": [...]}   (an affine node)

Numbers are JSON numbers when a float represents them exactly, else exact strings ``"p/q"``
(a model value such as 1/3 must survive the round trip for
:func:`synth.oracles.verify_tree`).

This module is data and logic only (no Z3). :func:`synth.oracles.verify_tree` is the
independent exact check with Z3: for every root-to-leaf
path, ``phi`` holds for all disturbances in the path's cells (and in ``W`` at the last step)
under the path's inputs, and every node's cells cover ``W``; it handles constant nodes only.
:func:`synth.exact.verify_affine_tree` checks trees with affine nodes (and constant ones).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from .errors import SynthError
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


def _observed(x: Any) -> Fraction:
    """An observed value: a float (or numpy float) as its exact binary value, else ``_num``."""
    if isinstance(x, (float, np.floating)):
        xf = float(x)
        if xf != xf or xf in (float("inf"), float("-inf")):
            raise TreeError(f"not a finite number: {x!r}")
        return Fraction(xf)
    return _num(x)


def json_num(x: Fraction):
    """A number for the tree JSON: an int, a float when its shortest repr is exactly ``x``
    (``from_json`` reads floats by their repr, :func:`synth.stl.to_fraction`, so ``0.6875`` and
    ``0.1`` come back as 11/16 and 1/10), else ``"p/q"`` (for example the binary value of the
    float 0.1, which is not 1/10)."""
    if x.denominator == 1 and abs(x.numerator) < 2**53:
        return int(x.numerator)
    f = float(x)
    if Fraction(repr(f)) == x:
        return f
    return f"{x.numerator}/{x.denominator}"


def fmt_num(x: Fraction) -> str:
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

    ``gain`` (optional): ``n_u`` rows of exact coefficients, one per disturbance value seen
    before this node (``w_0 .. w_{k-1}`` flattened in time order, ``k n_w`` per row); the node
    then plays ``u + gain . w_seen`` (an affine node). ``None``: a constant node playing ``u``.
    ``u_float`` gives the floats. Trees are immutable; build them bottom-up.
    """

    u: tuple[Fraction, ...]
    branches: tuple[Branch, ...] = ()
    gain: tuple[tuple[Fraction, ...], ...] | None = None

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
        if self.gain is not None:
            g = self.gain
            if isinstance(g, (str, bytes)) or not isinstance(g, (list, tuple)) or any(
                    isinstance(r, (str, bytes)) or not isinstance(r, (list, tuple)) for r in g):
                raise TreeError(f"'gain' must be a list of rows (one per input) of numbers, "
                                f"got {g!r}")
            if len(g) != len(self.u):
                raise TreeError(f"'gain' has {len(g)} rows but the node has {len(self.u)} "
                                f"inputs: expected one row per input")
            rows = tuple(tuple(_num(x) for x in r) for r in g)
            if len({len(r) for r in rows}) > 1:
                raise TreeError(f"the rows of 'gain' have different lengths "
                                f"{[len(r) for r in rows]}")
            object.__setattr__(self, "gain", rows)

    @property
    def affine(self) -> bool:
        """True iff some node of the tree has a non-zero gain."""
        return (self.gain is not None and any(x for r in self.gain for x in r)) or any(
            b.child.affine for b in self.branches)

    def play(self, w_seen: Sequence[Fraction]) -> tuple[Fraction, ...]:
        """This node's input for the flattened disturbances seen before it (exact): ``u``, or
        ``u + gain . w_seen`` for an affine node (``len(w_seen)`` must match the gain rows)."""
        if self.gain is None:
            return self.u
        n = len(self.gain[0]) if self.gain else 0
        if len(w_seen) != n:
            raise PolicyError(f"the node's gain rows read {n} disturbance values, but "
                              f"{len(w_seen)} were seen")
        return tuple(v + sum((g * x for g, x in zip(row, w_seen, strict=True)), Fraction(0))
                     for v, row in zip(self.u, self.gain, strict=True))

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
        are closed; on a shared boundary the first listed branch is taken. An affine node
        plays ``u + gain . (w_0 .. w_{k-1})`` exactly. A float ``w_j`` is taken as the binary
        number it is (what a simulator applied; ``0.1`` is not 1/10), other numbers as by
        :func:`synth.stl.to_fraction`; the same values choose the branches.

        Raises
        ------
        PolicyError
            when some ``w_j`` lies outside every cell of its node, or the history is longer
            than the tree's depth allows.
        """
        node = self
        seen: list[Fraction] = []
        for j, w in enumerate(w_history):
            wv = tuple(_observed(v) for v in (w if isinstance(w, (list, tuple)) or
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
                cells = ", ".join(cell_text(b.lo, b.hi) for b in node.branches)
                raise PolicyError(f"w{j} = {[fmt_num(v) for v in wv]} lies outside every branch "
                                  f"of its node (cells: {cells})")
            seen.extend(wv)
        return node.play(seen)

    # ------------------------------------------------------------------ JSON

    def to_json(self) -> dict:
        out: dict = {"u": [json_num(v) for v in self.u]}
        if self.gain is not None:
            out["gain"] = [[json_num(g) for g in row] for row in self.gain]
        out["branches"] = [{"lo": [json_num(v) for v in b.lo],
                            "hi": [json_num(v) for v in b.hi],
                            "child": b.child.to_json()} for b in self.branches]
        return out

    @classmethod
    def from_json(cls, data: Any) -> DecisionTree:
        if not isinstance(data, dict) or "u" not in data:
            raise TreeError(f"a tree node must be an object with keys 'u' and 'branches', got "
                            f"{type(data).__name__}")
        extra = set(data) - {"u", "branches", "gain"}
        if extra:
            raise TreeError(f"unknown key(s) {', '.join(sorted(extra))} in a tree node "
                            f"(expected 'u', 'branches' and optionally 'gain')")
        if not isinstance(data["u"], list):
            raise TreeError("'u' must be a list of numbers")
        gain = data.get("gain")
        if gain is not None and (not isinstance(gain, list) or
                                 any(not isinstance(r, list) for r in gain)):
            raise TreeError("'gain' must be a list of rows (one per input) of numbers")
        if not isinstance(data.get("branches", []), list):
            raise TreeError("'branches' must be a list")
        branches = []
        for b in data.get("branches", []):
            if not isinstance(b, dict) or set(b) != {"lo", "hi", "child"}:
                raise TreeError("a branch must be an object with keys 'lo', 'hi', 'child'")
            branches.append(Branch(tuple(b["lo"]), tuple(b["hi"]), cls.from_json(b["child"])))
        return cls(tuple(data["u"]), tuple(branches),
                   None if gain is None else tuple(tuple(r) for r in gain))

    # ------------------------------------------------------------------ text

    def render(self, inputs: Sequence[str] | None = None,
               disturbances: Sequence[str] | None = None) -> str:
        """Indented text, e.g. ``u0 = 1`` then ``if w0 in [0, 0.625]: u1 = 0``."""
        lines: list[str] = []

        def u_text(node: DecisionTree, k: int) -> str:
            names = inputs or (["u"] if len(node.u) == 1 else
                               [f"u[{i}]" for i in range(len(node.u))])
            if node.gain is None or not any(g for r in node.gain for g in r):
                return "; ".join(f"{n}{k} = {fmt_num(v)}"
                                 for n, v in zip(names, node.u, strict=True))
            return "; ".join(f"{n}{k} = {fmt_num(v)} + [{' '.join(fmt_num(g) for g in r)}] . w_seen"
                             for n, v, r in zip(names, node.u, node.gain, strict=True))

        def w_text(b: Branch, k: int) -> str:
            names = disturbances or (["w"] if len(b.lo) == 1 else
                                     [f"w[{i}]" for i in range(len(b.lo))])
            return " and ".join(f"{n}{k} in [{fmt_num(a)}, {fmt_num(c)}]"
                                for n, a, c in zip(names, b.lo, b.hi, strict=True))

        def go(node: DecisionTree, k: int, indent: str, head: str) -> None:
            lines.append(f"{indent}{head}{u_text(node, k)}")
            for b in node.branches:
                go(b.child, k + 1, indent + "  ", f"if {w_text(b, k)}: ")

        go(self, 0, "", "")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.render()


def structural_fault(tree: DecisionTree, problem) -> tuple[str | None, list]:
    """The checks of a tree against ``problem`` that need no solver: depth ``H``, ``n_u``
    inputs per node, ``n_w``-dimensional cells, every ``u_k`` in its set, and the coverage of
    ``W_k`` by the cells where it is decidable by sorting (1-D boxes: sorted and merged;
    finite sets: every value in some cell).

    Returns ``(fault, pending)``: the first failure as a message (or ``None``) and the
    coverage checks left to a solver, as ``(depth, branches, sets)`` (multi-dimensional
    cells; :func:`synth.oracles.verify_tree` decides them exactly).
    """
    H, nu, nw = problem.horizon, problem.n_u, problem.n_w
    sysm = problem.system
    w_sets = [[problem.set_at(n, t) for n in sysm.disturbances] for t in range(H)]
    u_sets = [[problem.set_at(n, t) for n in sysm.inputs] for t in range(H)]
    pending = []
    stack = [(tree, 0)]
    while stack:
        node, k = stack.pop()
        if len(node.u) != nu:
            return f"a node at depth {k} has {len(node.u)} inputs, expected {nu}", pending
        if node.gain is not None and any(g for r in node.gain for g in r):
            return (f"a node at depth {k} has an affine law (a non-zero 'gain'): this check "
                    f"takes constant nodes only; use synth.exact.verify_affine_tree"), pending
        for i, (v, s) in enumerate(zip(node.u, u_sets[k], strict=True)):
            if not s.contains(v):
                return f"u{k}[{i}] = {v} is outside its set {s}", pending
        if k == H - 1:
            if node.branches:
                return f"a node at depth {H - 1} (the last step) has branches", pending
            continue
        if not node.branches:
            return f"a node at depth {k} has no branches; the tree must have depth {H}", pending
        for b in node.branches:
            if len(b.lo) != nw:
                return (f"a cell at depth {k} has {len(b.lo)} coordinates, expected {nw}",
                        pending)
        covered = covers(node.branches, w_sets[k])
        if covered is None:
            pending.append((k, node.branches, w_sets[k]))
        elif not covered:
            return uncovered_text(k, node.branches, w_sets[k]), pending
        stack.extend((b.child, k + 1) for b in node.branches)
    return None, pending


def uncovered_text(k: int, branches: Sequence[Branch], sets) -> str:
    cells = ", ".join(cell_text(b.lo, b.hi) for b in branches)
    return f"the cells at depth {k} ({cells}) do not cover W = {[str(s) for s in sets]}"


def cell_text(lo, hi) -> str:
    return "x".join(f"[{fmt_num(a)}, {fmt_num(b)}]" for a, b in zip(lo, hi, strict=True))


def covers(branches: Sequence[Branch], sets: Sequence[Box | Choices]) -> bool | None:
    """Whether the union of the closed cells contains the product of ``sets``, when that is
    decidable by sorting (one coordinate); ``None`` otherwise (a solver decides it)."""
    if len(sets) != 1:
        return None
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


__all__ = ["Branch", "DecisionTree", "PolicyError", "TreeError", "cell_text", "covers",
           "structural_fault"]
