"""Affine causal strategies over a window, ``u_t = v_t + K_t . w_<t`` (Sec. 4's causal
strategies in the affine class of :mod:`synth.solvers.affine`), and trees of affine nodes
(the class ``T_d``, :mod:`synth.solvers.affine_tree`), as the reactive tier builds and checks
them: the rows a window fixes, the feedback law's rows, the last strategy continued one step
later (for a tree: the branch the observed disturbances took), and the exact check of the
rounded strategy whose first move is the applied float.

``v`` is a list of rows (n_u exact rationals) and ``K`` a list of ``n_u`` gain rows per step
(``t * n_w`` rationals at step ``t``, over the window's disturbances flattened in time order).
A tree is a :class:`synth.trees.DecisionTree` over the whole window (its executed steps are
one-point cells, so the node of the first planned step is unique: the first move); it is
checked path by path (:func:`certify_tree`): each root-to-leaf path is an affine chain
``(v, K)`` checked exactly like one on the window restricted to the path's closed cells, and
the cells of every node cover its step's set.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from synth.errors import InputError
from synth.exact import certify_affine, exact_value, tree_shape_error
from synth.linear import certify_linear_affine
from synth.systems import AffineExpr, Box, Choices, LinearSystem, constant, step_affine_exact
from synth.trees import Branch, DecisionTree

from .records import Failure

ROUND_BITS = 20  # a strategy's numbers are rounded to multiples of 2**-20


@dataclass(frozen=True)
class Played:
    """The strategy of the last reactive step: its window started at step ``start``; an
    affine chain ``(v, K)``, or a ``tree`` of affine nodes (``v``, ``K`` then ``None``: the
    chain is the branch the disturbances observed later select, :func:`branch_rows`)."""

    start: int
    v: list | None
    K: list | None
    tree: DecisionTree | None = None

    def rows(self, ws, k: int, n_w: int) -> tuple[list, list] | None:
        """The chain ``(v, K)`` played from step ``k`` on, the disturbances ``ws`` (absolute
        time) observed: the strategy itself, or the tree's branch (``None`` when the tree
        still branches after step ``k`` or an observed value lies in none of its cells)."""
        if self.tree is None:
            return self.v, self.K
        return branch_rows(self.tree, ws[self.start:k], n_w)


def fixed_rows(system: LinearSystem, past_u, n_rows: int, tail) -> tuple[list, list]:
    """Rows of an ``n_rows``-step window strategy with the executed past and the look-ahead
    ``tail`` filled in (``None`` offsets where the plan goes) and zero gains."""
    n_u, n_w = system.n_u, system.n_w
    v: list = [[exact_value(x) for x in row] for row in past_u]
    v += [None] * (n_rows - len(past_u) - len(tail))
    v += [[exact_value(x) for x in row] for row in tail]
    K = [[[Fraction(0)] * (t * n_w) for _ in range(n_u)] for t in range(n_rows)]
    return v, K


def with_feedback(system: LinearSystem, feedback, v: list, K: list, x_start,
                  past_w) -> tuple[list, list]:
    """Fill the rows ``v[t] is None`` with the feedback law ``u_t = F x_t + f`` on the
    predicted state, an affine function of the free disturbances (those after the executed
    ``past_w``), exactly (:func:`synth.systems.step_affine_exact`)."""
    n_u, n_w, hp = system.n_u, system.n_w, len(past_w)
    x = [constant(c) for c in x_start]
    for t in range(len(v)):
        if v[t] is None:
            v[t], K[t] = _feedback_row(feedback, x, t * n_w)
        if t + 1 == len(v):
            break
        u = [(v[t][i], {j: g for j, g in enumerate(K[t][i]) if g}) for i in range(n_u)]
        w = ([constant(c) for c in past_w[t]] if t < hp else
             [(Fraction(0), {t * n_w + i: Fraction(1)}) for i in range(n_w)])
        x = step_affine_exact(system, x, u, w)
    return v, K


def _feedback_row(feedback, x: Sequence[AffineExpr], width: int) -> tuple[list, list]:
    """``F x + f`` on the affine state ``x``: the offsets and the dense gain rows (``width``
    columns)."""
    F, f = feedback
    row_v, row_K = [], []
    for i in range(len(f)):
        const = exact_value(f[i]) + sum((exact_value(F[i][r]) * c for r, (c, _) in enumerate(x)),
                                        Fraction(0))
        gains = [Fraction(0)] * width
        for r, (_, coef) in enumerate(x):
            Fi = exact_value(F[i][r])
            for j, g in coef.items():
                gains[j] += Fi * g
        row_v.append(const)
        row_K.append(gains)
    return row_v, row_K


def continuation(system: LinearSystem, played: Played | None, start: int, k: int, n_rows: int,
                 us, ws, tail, x_start, past_w, feedback) -> tuple[list, list] | None:
    """The last reactive step's strategy seen from the window starting at step ``start``
    with ``n_rows`` rows at the current step ``k``, its new planned rows playing the feedback
    law; ``None`` without one (a new run, or a window that moved back).

    Row ``t`` (absolute time ``a = start + t``) is the old planned row of the same time;
    gains on disturbances already observed (``ws``, before ``k``) fold into the offset;
    executed rows are the executed inputs ``us`` and the look-ahead rows the tail."""
    if played is None:
        return None
    s_old = played.start
    n_u, n_w = system.n_u, system.n_w
    if k <= s_old or start < s_old:
        return None
    old = played.rows(ws, k, n_w)
    if old is None:
        return None
    v_old, K_old = old
    v, K = fixed_rows(system, us[start:k], n_rows, tail)
    plan_end_old = len(v_old) - len(tail)  # old rows after this are the tail
    for t in range(len(past_w), n_rows - len(tail)):
        r = start + t - s_old
        if r >= plan_end_old:
            break  # rows from here on: the feedback law
        row_v = list(v_old[r])
        row_K = [[Fraction(0)] * (t * n_w) for _ in range(n_u)]
        for i in range(n_u):
            for j, g in enumerate(K_old[r][i]):
                if not g:
                    continue
                b = s_old + j // n_w  # the disturbance's absolute time
                if b < k:
                    row_v[i] += g * exact_value(ws[b][j % n_w])
                else:
                    row_K[i][(b - start) * n_w + j % n_w] = g
        v[t], K[t] = row_v, row_K
    return with_feedback(system, feedback, v, K, x_start, past_w)


def chain_rows(tree, n_w: int) -> tuple[list[list[Fraction]], list[list[list[Fraction]]]]:
    """``(v, K)`` of a depth-0 strategy (a chain of affine nodes): ``v[k]`` the offsets of
    step ``k``, ``K[k]`` its ``n_u`` gain rows over ``w_0 .. w_{k-1}`` (``k * n_w`` values;
    zeros for a node without gains)."""
    v, K, node, k = [], [], tree, 0
    while True:
        if len(node.branches) > 1:
            raise InputError("chain_rows takes a depth-0 strategy (a chain of affine "
                             "nodes); this tree branches")
        v.append(list(node.u))
        K.append([list(r) for r in node.gain] if node.gain is not None
                 else [[Fraction(0)] * (k * n_w) for _ in node.u])
        if not node.branches:
            return v, K
        node, k = node.branches[0].child, k + 1


def path_rows(nodes: Sequence[DecisionTree], n_w: int) -> tuple[list, list]:
    """``(v, K)`` of one root-to-leaf path of a tree (its nodes in step order), the shapes of
    :func:`chain_rows`."""
    v = [list(n.u) for n in nodes]
    K = [[list(r) for r in n.gain] if n.gain is not None else
         [[Fraction(0)] * (t * n_w) for _ in n.u] for t, n in enumerate(nodes)]
    return v, K


def tree_paths(tree: DecisionTree) -> Iterator[tuple[list[DecisionTree], list[tuple]]]:
    """Every root-to-leaf path as ``(nodes, cells)``: the nodes in step order and the closed
    cells ``(lo, hi)`` of the branches taken (one fewer)."""
    if not tree.branches:
        yield [tree], []
        return
    for b in tree.branches:
        for nodes, cells in tree_paths(b.child):
            yield [tree, *nodes], [(b.lo, b.hi), *cells]


def branch_rows(tree: DecisionTree, observed, n_w: int) -> tuple[list, list] | None:
    """The chain a tree plays once the disturbances ``observed`` (its first steps, floats at
    their binary values) are known: the nodes of the branches they select (the first listed
    closed cell that holds a value, as :meth:`synth.trees.DecisionTree.policy`), then the
    subtree's only path. ``None`` when a value lies in no cell or the subtree still branches
    (a later disturbance decides: nothing to continue)."""
    nodes, node = [], tree
    for w in observed:
        wv = tuple(exact_value(float(x)) for x in w)
        nodes.append(node)
        nxt = next((b.child for b in node.branches if b.contains(wv)), None)
        if nxt is None:
            return None
        node = nxt
    if not node.is_chain():
        return None
    while True:
        nodes.append(node)
        if not node.branches:
            return path_rows(nodes, n_w)
        node = node.branches[0].child


def tree_depth(tree: DecisionTree) -> int:
    """The bisection levels ``d`` of a tree of ``T_d`` (``2**d`` paths; 0 for a chain).
    InputError for a tree whose number of paths is not a power of two (not of ``T_d``)."""
    n = tree.leaves
    d = n.bit_length() - 1
    if n != 1 << d:
        raise InputError(f"a tree with {n} paths is not a tree of affine nodes of T_d "
                         f"(2**d paths)")
    return d


def first_node(tree: DecisionTree, past_w) -> DecisionTree:
    """The node of the window's first planned step (after the ``hp`` executed ones, whose
    disturbances ``past_w`` are known): InputError when the tree branches before it (a
    tree over the window has one-point cells there)."""
    node = tree
    for t, w in enumerate(past_w):
        wv = tuple(exact_value(float(x)) for x in w)
        if len(node.branches) != 1 or not node.branches[0].contains(wv):
            raise InputError(f"the tree branches at the executed step {t} or misses its "
                             f"recorded disturbance: expected one cell holding "
                             f"{[str(x) for x in wv]}")
        node = node.branches[0].child
    return node


def tree_move(tree: DecisionTree, past_w) -> list[Fraction]:
    """The tree's move at the first planned step, given the executed ``past_w`` (exact)."""
    node = first_node(tree, past_w)
    seen = [exact_value(float(x)) for row in past_w for x in row]
    return list(node.play(seen))


def map_tree(tree: DecisionTree, f: Callable[[DecisionTree, int], tuple]) -> DecisionTree:
    """The tree with each node at step ``t`` replaced by ``DecisionTree(u, branches, gain)``
    for ``(u, gain) = f(node, t)`` (cells kept)."""
    def go(node: DecisionTree, t: int) -> DecisionTree:
        u, gain = f(node, t)
        return DecisionTree(tuple(u), tuple(Branch(b.lo, b.hi, go(b.child, t + 1))
                                           for b in node.branches), gain)
    return go(tree, 0)


def path_problem(problem, cells):
    """The window restricted to one path: each disturbance of step ``t < len(cells)`` to its
    set intersected with the path's closed cell (``None`` when that is empty: no disturbance
    follows the path). The objective is dropped (a certificate does not read it)."""
    bounds = dict(problem.step_bounds)
    for t, (lo, hi) in enumerate(cells):
        for i, n in enumerate(problem.system.disturbances):
            s = _restrict(problem.set_at(n, t), lo[i], hi[i])
            if s is None:
                return None
            bounds[(n, t)] = s
    return problem.replace(step_bounds=bounds, objective=None)


def _restrict(s, lo: Fraction, hi: Fraction):
    if isinstance(s, Choices):
        vals = tuple(v for v in s.values if lo <= v <= hi)
        return Choices(vals) if vals else None
    a, b = max(s.lo, lo), min(s.hi, hi)
    return Box(a, b) if a <= b else None


def check_tree(problem, tree: DecisionTree, assumption, timeout: float
               ) -> tuple[bool, bool | None]:
    """``(wins, satisfiable)`` of a tree of affine nodes on the window ``problem``, exactly:
    the tree's shape and each node's coverage of its step's set
    (:func:`synth.exact.tree_shape_error`), then every path's chain on the window restricted
    to the path's closed cells (:func:`path_problem`) by
    :func:`synth.linear.certify_linear_affine` where it has a proof, else
    :func:`synth.exact.certify_affine` (``u`` in U and ``phi`` for every disturbance of the
    cells). Closed cells: a boundary value is checked on both paths, so whichever branch the
    tree takes there wins. ``satisfiable``: some path's cells hold a disturbance sequence
    meeting ``assumption`` on that path's run (``None`` without an assumption)."""
    if tree_shape_error(problem, tree) is not None:
        return False, None
    n_w = problem.n_w
    sat: bool | None = None if assumption is None else False
    for nodes, cells in tree_paths(tree):
        pp = path_problem(problem, cells)
        if pp is None:
            continue  # vacuous: no disturbance of W follows this path
        v, K = path_rows(nodes, n_w)
        ask = assumption if sat is False else None  # one witness is enough
        won, s = certify_linear_affine(pp, v, K, ask) or \
            certify_affine(pp, v, K, ask, timeout_s=timeout)
        if not won:
            return False, None
        if s:
            sat = True
    return True, sat


def certify_tree(problem, assumption, tree: DecisionTree, past_w, n_u: int,
                 clip: Callable[[np.ndarray], np.ndarray],
                 timeout: float) -> tuple[DecisionTree, bool | None] | Rejected:
    """:func:`certify_strategy` for a tree of affine nodes: its move at the first planned
    step (unique: the executed steps have one-point cells) as the ``clip``-ed float, the other
    nodes' numbers rounded to multiples of ``2**-20`` (else exact), checked by
    :func:`check_tree`. ``(tree, satisfiable)`` as certified, or :class:`Rejected`."""
    hp = len(past_w)
    try:
        move = tree_move(tree, past_w)
    except InputError as exc:
        return Rejected(Failure.NOT_CERTIFIED, str(exc))
    u0 = [exact_value(c) for c in clip(np.array([[float(c) for c in move]]))[0]]

    def with_move(node: DecisionTree, t: int, rnd) -> tuple:
        if t == hp:  # the first planned step: the float u0, no gain
            return u0, tuple((Fraction(0),) * (t * problem.n_w) for _ in range(n_u))
        gain = None if node.gain is None else tuple(tuple(rnd(g) for g in r)
                                                    for r in node.gain)
        return tuple(rnd(c) for c in node.u), gain

    failure, why = Failure.NOT_CERTIFIED, "fails the exact check"
    for rnd in (dyadic, lambda c: c):
        cand = map_tree(tree, lambda node, t, rnd=rnd: with_move(node, t, rnd))
        won, sat = check_tree(problem, cand, assumption, timeout)
        if won and sat is not False:
            return cand, sat
        if won:
            failure, why = Failure.VACUOUS, "vacuous (the assumption cannot hold given the past)"
    return Rejected(failure, f"the tree with the executed float {fmt(u0)} {why}")


def tree_json(tree: DecisionTree) -> dict:
    """A tree of affine nodes as JSON, every number an exact rational string
    (``str(Fraction)``, as :func:`strategy_json`): ``{"u", "gain", "branches": [{"lo", "hi",
    "child"}]}``."""
    out: dict = {"u": [str(c) for c in tree.u]}
    if tree.gain is not None:
        out["gain"] = [[str(g) for g in r] for r in tree.gain]
    out["branches"] = [{"lo": [str(c) for c in b.lo], "hi": [str(c) for c in b.hi],
                        "child": tree_json(b.child)} for b in tree.branches]
    return out


def tree_plan(tree: DecisionTree, past_w, horizon: int) -> np.ndarray:
    """The float plan of a tree's nominal path: the executed ``past_w``, then every later
    disturbance at its cell's point nearest 0 (the nominal row a chain's ``v`` gives), the
    ``horizon`` planned inputs (for the record and the adversaries that read it)."""
    seen = [exact_value(float(x)) for row in past_w for x in row]
    node, rows = first_node(tree, past_w), []
    for _ in range(horizon):
        rows.append([float(c) for c in node.play(seen)])
        if not node.branches:
            break
        b = node.branches[0]
        for cand in node.branches:  # the cell holding the point nearest 0
            if all(lo <= 0 <= hi for lo, hi in zip(cand.lo, cand.hi, strict=True)):
                b = cand
                break
        seen += [min(max(Fraction(0), lo), hi) for lo, hi in zip(b.lo, b.hi, strict=True)]
        node = b.child
    return np.array(rows, float)


def nominal_controls(problem, played: Played) -> list[list[Fraction]]:
    """The inputs a certified strategy plays over the window ``problem`` along the nominal
    run of its objective (:meth:`synth.objective.Objective.nominal_disturbances`: each free
    disturbance at its set's midpoint unless ``nominal`` says otherwise; the executed steps
    at their recorded values), exactly: ``u_t = v_t + K_t . w_<t`` for a chain, and for a
    tree the nodes the nominal disturbances select (:meth:`synth.trees.DecisionTree.policy`:
    closed cells, the first listed on a shared boundary -- the branch the tree itself takes
    when that disturbance is observed)."""
    w = problem.objective.nominal_disturbances(problem)
    if played.tree is not None:
        return [list(played.tree.policy(w[:t])) for t in range(problem.horizon)]
    flat = [x for row in w for x in row]
    n_w = problem.n_w
    return [[vi + sum((g * x for g, x in zip(Ki, flat[:t * n_w], strict=True)), Fraction(0))
             for vi, Ki in zip(played.v[t], played.K[t], strict=True)]
            for t in range(problem.horizon)]


def nominal_cost(problem, played: Played) -> Fraction:
    """The exact objective of a certified strategy along its nominal run
    (:func:`nominal_controls`, :meth:`synth.objective.Objective.evaluate`): the value the
    loop compares with an open-loop plan's (docs/design.md, section 'Choosing between a
    plan and a strategy')."""
    return problem.objective.evaluate(problem, nominal_controls(problem, played))


@dataclass(frozen=True)
class Rejected:
    """Why a strategy was not certified: :class:`~mpc.tiers.base.Failure` and the text."""

    failure: Failure
    detail: str


def certify_strategy(problem, assumption, v, K, past_w, n_u: int,
                     clip: Callable[[np.ndarray], np.ndarray],
                     timeout: float) -> tuple[tuple[list, list], bool | None] | Rejected:
    """The strategy ``(v, K)`` whose first planned move is a float (``clip``-ed into U):
    rounded to multiples of ``2**-20`` elsewhere, else exact with only that move rounded,
    checked exactly -- by :func:`synth.linear.certify_linear_affine` where the window is in
    the linear fragment, else by :func:`synth.exact.certify_affine` (u in U and the window's
    formula for every disturbance sequence, and the assumption satisfiable).
    ``((v, K), satisfiable)`` or :class:`Rejected`; a timeout raises
    :class:`~synth.errors.SolverTimeout`."""
    hp = len(past_w)
    w_past = [exact_value(x) for row in past_w for x in row]
    move = [v[hp][i] + sum((g * x for g, x in zip(K[hp][i], w_past, strict=True)),
                           Fraction(0)) for i in range(n_u)]
    u0 = [exact_value(c) for c in clip(np.array([[float(c) for c in move]]))[0]]

    def with_move(vv, KK):  # the first planned move is the float u0, exactly
        vv = [list(r) for r in vv]
        KK = [[list(r) for r in Kk] for Kk in KK]
        vv[hp] = list(u0)
        KK[hp] = [[Fraction(0)] * len(r) for r in KK[hp]]
        return vv, KK

    rounded = ([[dyadic(c) for c in r] for r in v], [[[dyadic(g) for g in r] for r in Kk]
                                                    for Kk in K])
    failure, why = Failure.NOT_CERTIFIED, "fails the exact check"
    for cand in (with_move(*rounded), with_move(v, K)):
        won, sat = certify_linear_affine(problem, *cand, assumption) or \
            certify_affine(problem, *cand, assumption, timeout_s=timeout)
        if won and sat is not False:
            return cand, sat
        if won:
            failure, why = Failure.VACUOUS, "vacuous (the assumption cannot hold given the past)"
    return Rejected(failure, f"the strategy with the executed float {fmt(u0)} {why}")


def dyadic(c: Fraction, bits: int = ROUND_BITS) -> Fraction:
    """``c`` to the nearest multiple of ``2**-bits``: a binary float, with a short
    denominator (exact checks slow down on 53-bit ones: 100 ms instead of 5 ms per window)."""
    return Fraction(round(c * 2**bits), 2**bits)


def strategy_json(v, K) -> dict:
    """An affine strategy as JSON: exact rationals as strings (``str(Fraction)``)."""
    return {"v": [[str(c) for c in row] for row in v],
            "K": [[[str(g) for g in r] for r in Kk] for Kk in K]}


def fmt(row: Sequence[Fraction]) -> str:
    return "(" + ", ".join(str(v) for v in row) + ")"


__all__ = ["Played", "Rejected", "branch_rows", "certify_strategy", "certify_tree", "chain_rows",
           "check_tree", "continuation", "fixed_rows", "nominal_controls", "nominal_cost",
           "path_problem", "tree_depth", "tree_json", "tree_move", "tree_plan", "with_feedback"]
