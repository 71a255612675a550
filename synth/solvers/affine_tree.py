"""Trees of affine nodes of a fixed depth (the class ``T_d``; ``T_0`` is the affine causal
strategies ``u_k = v_k + K_k . w_<k``): the partition, theta's coordinates and the encodings of
the two oracles of the search in :mod:`synth.solvers.affine` -- the candidate query in theta
and the verifier in ``w`` (Alg. 2 in theta-space).

A node at step ``k`` is keyed by the bits of the split coordinates before step ``k``; it plays
``u_k = v + gain . (w_0 .. w_{k-1})`` and branches on ``w_k`` into the halves of its split
coordinates. The partition is fixed per depth: the first ``d`` *splittable* coordinates (free
interval disturbance coordinates of steps ``0 .. H-2``, in time order) are split at their
midpoints, bit 0 the lower half ``[lo, mid)``, bit 1 the upper ``[mid, hi]``. A gain on a
disturbance whose set is one point, and every gain of an input whose set is finite, is 0 (the
normalized class: proof: docs/design.md, section 'The affine class and its normalization').

Every encoding goes through the shared builders of :mod:`synth.smt` (the trace
:func:`~synth.smt.symbolic_trace`, the sets :func:`~synth.smt.in_set`, the Boolean semantics
:func:`~synth.smt.holds`); the verifier's proof is asked first of the independent exact check
(:func:`synth.exact.verify_affine`, :func:`synth.exact.verify_affine_tree`), which shares none.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from fractions import Fraction

import z3

from ..arena import Budget
from ..errors import InternalError, SolverTimeout
from ..problem import Problem
from ..smt import CACHED, conjunction, disjunction, holds, model_value, set_bounds, symbolic_trace
from ..systems import Box, Choices, single_value
from ..trees import Branch, DecisionTree

Num = Fraction | z3.ArithRef
Node = tuple[int, ...]          # the bits of the split coordinates seen (a prefix of a path)
Counterexample = tuple[list[Fraction], Node]  # a disturbance sequence and the path it takes


def _times(a: Num, b: Num) -> Num:
    """``a * b`` for two exact numbers, or one number and one linear term."""
    if isinstance(a, Fraction) and isinstance(b, Fraction):
        return a * b
    if isinstance(a, Fraction):
        return CACHED.scaled(a, b) if a else Fraction(0)
    if isinstance(b, Fraction):
        return CACHED.scaled(b, a) if b else Fraction(0)
    raise InternalError("an affine law multiplies a parameter by a disturbance variable: one "
                        "of them must be a number")


class AffineEncoder:
    """The sets of ``problem`` per step, theta's coordinates and the encodings of the two
    oracles for the trees of affine nodes of ``depth`` bisection levels (``depth = 0``: one
    node per step, the affine class).

    Nodes are keyed by the bits of the split coordinates already seen (``()`` at the root
    and everywhere when ``depth = 0``); a path is the tuple of all ``depth`` bits; bit ``1``
    means the upper half ``[mid, hi]``.

    Z3's models depend on the identities of the terms it is given, and so on the order in
    which terms are made and freed; the receding-horizon loop's recorded trajectories
    (``tests/test_behaviour_unchanged.py``) rest on this search's models. The encodings
    therefore build their terms with :data:`synth.smt.CACHED` and in a fixed order, and
    keep the lifetimes noted where they matter."""

    def __init__(self, problem: Problem, depth: int = 0):
        self.problem = problem
        sysm = problem.system
        H = self.H = problem.horizon
        self.n_u, self.n_w = problem.n_u, problem.n_w
        self.U = [[problem.set_at(n, t) for n in sysm.inputs] for t in range(H)]
        self.W = [problem.set_at(n, t) for t in range(H) for n in sysm.disturbances]
        self.w_point = [single_value(s) for s in self.W]
        self.gains = self._gain_coordinates()
        self.has_gains = any(g for rows in self.gains for g in rows)
        self._verifiers: dict[str, tuple] = {}
        self._partition(depth)

    def _gain_coordinates(self) -> list[list[list[int]]]:
        """The gain coordinates of row ``(t, i)``: the free disturbances before step ``t``,
        for an input whose set is an interval (none for a finite or one-point set)."""
        out = []
        for t in range(self.H):
            rows = []
            for s in self.U[t]:
                if isinstance(s, Choices) or single_value(s) is not None:
                    rows.append([])
                else:
                    rows.append([j for j in range(t * self.n_w) if self.w_point[j] is None])
            out.append(rows)
        return out

    def _partition(self, depth: int) -> None:
        """The fixed partition: the first ``depth`` splittable coordinates in time order; the
        nodes of step ``t`` are every prefix of bits of the split coordinates before ``t``."""
        H, n_w = self.H, self.n_w
        self.splittable = [j for j in range((H - 1) * n_w)
                           if self.w_point[j] is None and isinstance(self.W[j], Box)]
        self.depth = depth
        self.split = self.splittable[:depth]
        self.split_index = {j: b for b, j in enumerate(self.split)}
        self.mid = {j: (self.W[j].lo + self.W[j].hi) / 2 for j in self.split}
        self.seen_bits = [sum(1 for j in self.split if j < t * n_w) for t in range(H)]
        self.nodes = [list(itertools.product((0, 1), repeat=self.seen_bits[t]))
                      for t in range(H)]
        self.paths = list(itertools.product((0, 1), repeat=len(self.split)))

    # ------------------------------------------------------------ the partition

    def cell(self, node: Node, j: int) -> tuple[Fraction, Fraction]:
        """The closed range of ``w_j`` on the cell of ``node`` (a prefix or a path)."""
        s = self.W[j]
        b = self.split_index.get(j)
        if b is None or b >= len(node):
            return s.lo, s.hi
        return (self.mid[j], s.hi) if node[b] else (s.lo, self.mid[j])

    def path_of(self, w: Sequence[Fraction]) -> Node:
        """The path a disturbance sequence takes: ``[lo, mid)`` is bit 0, ``[mid, hi]`` bit 1."""
        return tuple(int(w[j] >= self.mid[j]) for j in self.split)

    def node_at(self, path: Node, t: int) -> Node:
        return path[:self.seen_bits[t]]

    def rows(self, flat: Sequence[Num]) -> list[list[Num]]:
        """A flat time-major sequence as ``H`` rows of ``n_w``."""
        return [list(flat[t * self.n_w:(t + 1) * self.n_w]) for t in range(self.H)]

    # ------------------------------------------------------------ constants of the bound

    def max_abs_w(self, j: int) -> Fraction:
        s = self.W[j]
        return max(abs(s.lo), abs(s.hi))

    def lipschitz_theta(self, L_u: Fraction, affine: bool) -> Fraction:
        """``L_theta = L_u (1 + M)``, ``M = max_k sum_{j in G_k} max |w_j|`` (``L_u`` for the
        open-loop stage; proof: docs/design.md, section 'Lipschitz bound in theta')."""
        if not affine:
            return L_u
        M = max((sum((self.max_abs_w(j) for j in g), Fraction(0))
                 for rows in self.gains for g in rows), default=Fraction(0))
        return L_u * (1 + M)

    def packing_number(self, L_theta: Fraction, eps: Fraction, affine: bool) -> int:
        """Points pairwise ``R_min = eps / L_theta`` apart in theta's bounding box (every node
        of the tree; the open-loop stage has one node per step; proof: docs/design.md,
        section 'Theta's set, the packing number and the oracle-call bound')."""
        if L_theta == 0:
            return 1
        R = eps / L_theta
        n = 1
        for t in range(self.H):
            for node in (self.nodes[t] if affine else [()]):
                for i in range(self.n_u):
                    n *= self._row_cells(t, i, node if affine else None, R)
        return n

    def _row_cells(self, t: int, i: int, node: Node | None, R: Fraction) -> int:
        """The packing cells of one row ``(v_{t,i}, K_{t,i})`` of ``node`` (``None``: no
        gains): ``|K_j| <= B_j = |U| / |cell_j|`` and ``v`` within ``U`` widened by ``S_c =
        sum_j B_j |c_j|``; at most the number of choices of a finite ``U``."""
        s = self.U[t][i]
        wu = s.hi - s.lo
        n, S_c = 1, Fraction(0)
        for j in (self.gains[t][i] if node is not None else []):
            lo, hi = self.cell(node, j)
            Bj = wu / (hi - lo)
            S_c += Bj * abs((lo + hi) / 2)
            n *= math.floor(2 * Bj / R) + 1
        cells = math.floor((wu + 2 * S_c) / R) + 1
        if isinstance(s, Choices):
            cells = min(cells, len(s.values))
        return n * cells

    # ------------------------------------------------------------ candidate query

    def candidate_solver(self, seed: int, optimize: bool):
        """theta's variables (per step, a dict node -> the node's ``v`` row / gain dicts) and
        a solver holding ``u(theta, w) in U for every w`` in each node's cell (an ``Optimize``
        when the candidate heuristic maximizes the margin).

        ``v + K . w in U`` over a cell is encoded by the extremes ``v + K . c +- |K| . r`` of
        the affine form over the cell's box hull ``c +- r``, with ``a >= K``, ``a >= -K``
        (``a = |K|`` is a witness: exact, not only sound; exact over a finite set too, whose
        extremes are its ``lo``/``hi``). Each constraint is added as it is built, in one
        frame: Z3's models depend on the order in which terms are made and freed, and the
        receding-horizon loop's trajectories on those models."""
        if optimize:
            s = z3.Optimize()
        else:
            s = z3.SolverFor("QF_LRA")
            s.set("random_seed", seed)
        v: list[dict[Node, list[z3.ArithRef]]] = []
        K: list[dict[Node, list[dict[int, z3.ArithRef]]]] = []
        for t in range(self.H):
            vt, Kt = {}, {}
            for node in self.nodes[t]:
                tag = "" if not node else "!p" + "".join(map(str, node))
                vrow = [z3.Real(f"v!{t}!{i}{tag}") for i in range(self.n_u)]
                rows = []
                for i in range(self.n_u):
                    us = self.U[t][i]
                    kv = {j: z3.Real(f"K!{t}!{i}!{j}{tag}") for j in self.gains[t][i]}
                    rows.append(kv)
                    if isinstance(us, Choices) or not kv:
                        s.add(*set_bounds(vrow[i], us, CACHED))
                        continue
                    mid: list[Num] = [vrow[i]]
                    spread: list[Num] = []
                    for j, kj in kv.items():
                        a = z3.Real(f"a!{t}!{i}!{j}{tag}")
                        s.add(a >= kj, a >= -kj)
                        lo, hi = self.cell(node, j)
                        mid.append(CACHED.scaled((lo + hi) / 2, kj))  # a 0 centre too
                        spread.append(CACHED.scaled((hi - lo) / 2, a))
                    m, r = CACHED.linear(mid), CACHED.linear(spread)
                    s.add(m + r <= CACHED.const(us.hi), m - r >= CACHED.const(us.lo))
                vt[node], Kt[node] = vrow, rows
            v.append(vt)
            K.append(Kt)
        return s, v, K

    def u_of(self, v, K, w: Sequence[Num], path: Node) -> list[list[Num]]:
        """``u_k = v_k + K_k . w_<k`` of the nodes on ``path``, for theta symbolic (w numbers)
        or numbers (w symbolic)."""
        out = []
        for t in range(self.H):
            node = self.node_at(path, t)
            out.append([CACHED.linear([v[t][node][i]] + [_times(kj, w[j]) for j, kj in
                                                   K[t][node][i].items()])
                        for i in range(self.n_u)])
        return out

    def open_loop(self, v, K) -> bool:
        """Is theta (numbers) an open-loop plan: every gain 0 and one ``v`` per step?"""
        gains = any(g for Kt in K for rows in Kt.values() for kv in rows for g in kv.values())
        return not gains and all(len({tuple(r) for r in vt.values()}) == 1 for vt in v)

    def dense(self, K) -> tuple[tuple[tuple[Fraction, ...], ...], ...]:
        """The gain dicts of the root path's nodes as H matrices of shape (n_u, k n_w)."""
        return tuple(tuple(tuple(K[t][()][i].get(j, Fraction(0)) for j in range(t * self.n_w))
                           for i in range(self.n_u)) for t in range(self.H))

    # ------------------------------------------------------------ the strategy

    def tree(self, v, K) -> DecisionTree:
        """theta (numbers) as a :class:`~synth.trees.DecisionTree` of affine nodes: each node
        plays ``v + gain . w_seen`` (dense gain rows over ``w_0 .. w_{k-1}``) and branches on
        ``w_k`` into the closed halves of its split coordinates (lower half first; the other
        coordinates take their whole set)."""
        return self._subtree(v, K, 0, ())

    def _subtree(self, v, K, t: int, node: Node) -> DecisionTree:
        gain = tuple(tuple(K[t][node][i].get(j, Fraction(0)) for j in range(t * self.n_w))
                     for i in range(self.n_u))
        branches = []
        if t < self.H - 1:
            for bits, lo, hi in self._branch_cells(t):
                branches.append(Branch(lo, hi, self._subtree(v, K, t + 1, node + bits)))
        return DecisionTree(tuple(v[t][node]), tuple(branches), gain)

    def _branch_cells(self, t: int):
        """``(bits, lo, hi)`` of the closed cells of ``w_t`` a node at step ``t`` branches
        into: one per combination of halves of step ``t``'s split coordinates."""
        coords = range(t * self.n_w, (t + 1) * self.n_w)
        here = [j for j in coords if j in self.split_index]
        for bits in itertools.product((0, 1), repeat=len(here)):
            halves = dict(zip(here, bits, strict=True))
            lo, hi = [], []
            for j in coords:
                s = self.W[j]
                a, b = ((s.lo, s.hi) if j not in halves else
                        (self.mid[j], s.hi) if halves[j] else (s.lo, self.mid[j]))
                lo.append(a)
                hi.append(b)
            yield bits, tuple(lo), tuple(hi)

    # ------------------------------------------------------------ verifier

    def refute(self, v, K, budget: Budget, batch: int = 1) -> list[Counterexample]:
        """Disturbance sequences ``w`` with ``not phi(u(theta, w), w)``, each with the path
        whose closed cell holds it and whose laws it refutes; empty when there is none.

        The proof is asked first of the exact independent checker
        (:func:`synth.exact.verify_affine` at depth 0, :func:`synth.exact.verify_affine_tree`
        for trees), so every strategy the search accepts has passed it. If it fails,
        counterexamples are searched among the vertices of the paths' cells (each interval
        coordinate at the cell's ``lo`` or ``hi``), up to ``batch`` distinct ones over the
        paths in order: vertex counterexamples have small numbers, which keeps later
        candidate queries cheap (a free model of the LP has denominators that grow with every
        round); only when no vertex refutes ``theta`` on any path, each path's whole cell is
        searched until one refutes. At most ``1 + max(batch + P, 2 P)`` oracle calls for
        ``P`` paths."""
        if self._exact_check(v, K, budget):
            return []
        out: list[Counterexample] = []
        if any(isinstance(x, Box) for x, p in zip(self.W, self.w_point, strict=True)
               if p is None):
            for path in self.paths:
                found = self._refute(v, K, budget, True, batch - len(out), path)
                out += [(w, path) for w in found]
                if len(out) >= batch:
                    break
            if out:
                return out
        for path in self.paths:
            found = self._refute(v, K, budget, False, 1, path)
            if found:
                return [(found[0], path)]
        raise InternalError(f"solve_affine: the exact check rejects the strategy "
                            f"{self.tree(v, K).to_json()} but the search's verifier finds no "
                            "counterexample (an encoding bug)")

    def _exact_check(self, v, K, budget: Budget) -> bool:
        """One oracle call: the independent exact check of theta (numbers)."""
        from ..exact import verify_affine, verify_affine_tree

        ms = budget.take()
        tmo = None if ms is None else ms / 1000
        if self.depth == 0:
            vd = tuple(tuple(vt[()]) for vt in v)
            return verify_affine(self.problem, vd, self.dense(K), timeout_s=tmo)
        return verify_affine_tree(self.problem, self.tree(v, K), timeout_s=tmo)

    def _verifier(self, vertices: bool):
        """A solver holding ``w in W`` (or its vertices; a split coordinate's vertices are
        its cell's, added per path) and ``not phi`` over input variables ``u``, built once; a
        candidate is asserted as ``u == v + K w`` in a push/pop scope."""
        key = ("vertices" if vertices else "all")
        hit = self._verifiers.get(key)
        if hit is not None:
            return hit
        finite = vertices or any(isinstance(x, Choices) for x in self.W)
        s = z3.Solver() if finite else z3.SolverFor("QF_LRA")
        wv: list[Num] = []
        for j, p in enumerate(self.w_point):
            if p is not None:
                wv.append(p)
                continue
            x = z3.Real(f"w!{j}")
            ws = self.W[j]
            if vertices and isinstance(ws, Box) and j not in self.split_index:
                s.add(z3.Or(x == CACHED.const(ws.lo), x == CACHED.const(ws.hi)))
            else:
                s.add(*set_bounds(x, ws, CACHED))
            wv.append(x)
        uv = [[z3.Real(f"u!{t}!{i}") for i in range(self.n_u)] for t in range(self.H)]
        s.add(z3.Not(holds(self.problem.formula, symbolic_trace(
            self.problem.system, self.problem.x0, uv, self.rows(wv), numbers=True,
            terms=CACHED))))
        self._verifiers[key] = (s, uv, wv)
        return s, uv, wv

    def _refute(self, v, K, budget: Budget, vertices: bool, batch: int,
                path: Node = ()) -> list[list[Fraction]]:
        """Up to ``batch`` distinct refuting ``w`` on ``path`` (vertices only, or any): the
        candidate ``u == v + K w`` and the path's cell in a push/pop scope, each model
        excluded after it is read. (Z3's models depend on the order in which terms are made
        and freed, and the loop's trajectories on those models: the binding, its loop
        variables and the models stay alive until the scope is popped.)"""
        s, uv, wv = self._verifier(vertices)
        s.push()
        out: list[list[Fraction]] = []
        try:
            eqs = []
            for row, law in zip(uv, self.u_of(v, K, wv, path), strict=True):
                for x, e in zip(row, law, strict=True):
                    eqs.append(CACHED.equal(x, e))
            for j in self.split:
                lo, hi = self.cell(path, j)
                x = wv[j]
                if vertices:
                    eqs.append(z3.Or(x == CACHED.const(lo), x == CACHED.const(hi)))
                else:
                    eqs += [x >= CACHED.const(lo), x <= CACHED.const(hi)]
            s.add(conjunction(eqs))
            while len(out) < batch:
                ms = budget.take()
                s.set("timeout", ms if ms is not None else 4294967295)
                r = s.check()
                if r == z3.unknown:
                    raise SolverTimeout.from_z3(f"affine verifier: {s.reason_unknown()}",
                                                s.reason_unknown())
                if r == z3.unsat:
                    break
                m = s.model()
                w = [x if isinstance(x, Fraction) else model_value(m, x) for x in wv]
                out.append(w)
                free = [x != CACHED.const(val) for x, val in zip(wv, w, strict=True)
                        if not isinstance(x, Fraction)]
                if not free:
                    break
                s.add(disjunction(free))
            return out
        finally:
            s.pop()
