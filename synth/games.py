"""The reactive hierarchy of the paper's Sec. 4: order-preserving games, the causal subset, the
game transition system D, and the reactive synthesizer that walks it.

Games as quantifier prefixes
----------------------------
A game over a horizon ``H`` is a quantifier prefix over ``u_0..u_{H-1}`` (the system, "E")
and ``w_0..w_{H-1}`` (the environment, "A"), e.g. ``∃u0 ∀w0 ∃u1 ∀w1``; :class:`Game` is an
immutable tuple of ``(quantifier, side, k)`` triples. The *order-preserving* games ``Q`` are
the interleavings of ``σ_u = ∃u0 .. ∃u_{H-1}`` and ``σ_w = ∀w0 .. ∀w_{H-1}``
(:func:`order_preserving`, ``C(2H, H)`` of them); the *causal* ones have ``pos(u_k) <
pos(w_k)`` for every ``k`` (:func:`is_causal`): the system commits to ``u_k`` before it sees
``w_k``, as in a real simultaneous-move round.

The transition system D
-----------------------
Nodes are ``(decision variable u_k, game q)`` plus the sinks ⊥ (no causal controller along
this prefix) and ℂ (a causal controller exists). The walk starts at

.. math:: a_0 = (\\exists u_0,\\ \\exists u_0 \\forall w_0 \\dots \\forall w_{H-1}
                 \\exists u_1 \\dots \\exists u_{H-1})

and, with ``L = ⟦q⟧`` (does the system win ``q``?), follows the paper's four edge rules:

* (PathToCont) ``L`` and ``q`` causal: ℂ;
* (UpdateDom) ``L`` and ``q`` not causal: ``(u_{k+1}, extend(q, k))``;
* (UpdateReact) not ``L`` and some ``w_j``, ``j < k``, appears after ``u_k``:
  ``(u_k, reveal(q, k))``;
* (PathToBot) not ``L`` and no such ``w_j``: ⊥.

Reading of the paper: its PathToBot condition is printed as ``pos(q, w_k) = pos(q, u_k) - 1``
and UpdateReact's as ``pos(q, w_k) > pos(q, u_k)``, in the 1-indexed rounds of its ``Σ``. Its
prose ("we allow u_k to depend on moves the environment has played since the last dominant
fragment. If there aren't any, we move to bottom") and Lemma TwoFalseEdge ("reveal moves all
revealed w_j before u_k, thus the condition for PathToBot is true") fix the meaning used here:
the test is whether an *earlier-round* environment move ``w_j`` (``j < k``) still follows
``u_k``. With it, :func:`walk` reaches a sink within ``2H`` transitions for every oracle
(Lemmas AlphaMonotonic and TwoFalseEdge; ``tests/test_games.py`` checks every Boolean oracle
for H <= 3 and many random ones up to H = 5).

The reactive synthesizer
------------------------
:func:`solve_reactive` builds a causal decision tree stage by stage (see its docstring).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import z3

from .cegis import Budget, SynthResult
from .errors import InputError, InternalError, SynthError
from .lipschitz import predicate_gradient
from .problem import Problem
from .smt import at_least, holds, q, value_of
from .stl import read_times
from .systems import Box, Choices
from .trees import Branch, DecisionTree

# =========================================================================== games

Quant = tuple[str, str, int]  # ("E", "u", k) or ("A", "w", k)


@dataclass(frozen=True, slots=True)
class Game:
    """A quantifier prefix: a tuple of ``("E", "u", k)`` / ``("A", "w", k)``.

    ``str(g)`` reads like the paper, e.g. ``∃u0 ∀w0 ∃u1 ∀w1``; :meth:`parse` reads that back
    (``E``/``A`` may stand for ``∃``/``∀``).
    """

    prefix: tuple[Quant, ...]

    def __post_init__(self) -> None:
        pre = tuple(tuple(x) for x in self.prefix)
        for qt, side, k in pre:
            if (qt, side) not in (("E", "u"), ("A", "w")) or not isinstance(k, int) or k < 0:
                raise SynthError(f"bad quantifier {(qt, side, k)!r}: expected ('E', 'u', k) or "
                                 "('A', 'w', k) with an integer k >= 0")
        if len(set(pre)) != len(pre):
            raise SynthError(f"a variable is quantified twice in {pre!r}")
        object.__setattr__(self, "prefix", pre)

    @classmethod
    def parse(cls, text: str) -> Game:
        out = []
        for tok in text.split():
            sym, side, k = tok[0], tok[1], tok[2:]
            qt = {"∃": "E", "E": "E", "∀": "A", "A": "A"}.get(sym)
            if qt is None or side not in "uw" or not k.isdigit():
                raise SynthError(f"cannot read quantifier {tok!r} (expected like ∃u0 or ∀w1)")
            out.append((qt, side, int(k)))
        return cls(tuple(out))

    def __str__(self) -> str:
        return " ".join(("∃" if qt == "E" else "∀") + f"{s}{k}" for qt, s, k in self.prefix)

    def __repr__(self) -> str:
        return f"Game({str(self)!r})"

    def __iter__(self):
        return iter(self.prefix)

    def __len__(self) -> int:
        return len(self.prefix)

    @property
    def horizon(self) -> int:
        return len(self.prefix) // 2

    def pos(self, side: str, k: int) -> int:
        """Position of ``u_k`` (side "u") or ``w_k`` (side "w") in the prefix."""
        qt = "E" if side == "u" else "A"
        try:
            return self.prefix.index((qt, side, k))
        except ValueError:
            raise SynthError(f"{side}{k} does not occur in {self}") from None


def _u(k: int) -> Quant:
    return ("E", "u", k)


def _w(k: int) -> Quant:
    return ("A", "w", k)


def order_preserving(H: int) -> Iterator[Game]:
    """All interleavings of ``σ_u`` and ``σ_w`` (the paper's set ``Q``): ``C(2H, H)`` games."""
    if H < 0:
        raise SynthError(f"H must be >= 0, got {H}")
    for upos in itertools.combinations(range(2 * H), H):
        pre: list[Quant] = []
        iu = iw = 0
        chosen = set(upos)
        for p in range(2 * H):
            if p in chosen:
                pre.append(_u(iu))
                iu += 1
            else:
                pre.append(_w(iw))
                iw += 1
        yield Game(tuple(pre))


def is_order_preserving(q_: Game) -> bool:
    us = [k for _, s, k in q_ if s == "u"]
    ws = [k for _, s, k in q_ if s == "w"]
    H = len(us)
    return us == list(range(H)) and ws == list(range(H))


def is_causal(q_: Game) -> bool:
    """``pos(q, u_k) < pos(q, w_k)`` for every ``k`` (the paper's set ``A``)."""
    return all(q_.pos("u", k) < q_.pos("w", k) for k in range(q_.horizon))


def dominant(H: int) -> Game:
    """``∃u0 .. ∃u_{H-1} ∀w0 .. ∀w_{H-1}`` (Eqn. DomGame)."""
    return Game(tuple(_u(k) for k in range(H)) + tuple(_w(k) for k in range(H)))


def fully_reactive(H: int) -> Game:
    """``∃u0 ∀w0 ∃u1 ∀w1 ..`` (Eqn. FullyReactive)."""
    return Game(tuple(x for k in range(H) for x in (_u(k), _w(k))))


def initial_game(H: int) -> Game:
    """The game of ``a_0``: ``∃u0 ∀w0 .. ∀w_{H-1} ∃u1 .. ∃u_{H-1}``."""
    return Game((_u(0),) + tuple(_w(k) for k in range(H)) + tuple(_u(k) for k in range(1, H)))


def extend(q_: Game, k: int) -> Game:
    """Move ``∃u_{k+1}`` to immediately after ``∃u_k``."""
    pre = [x for x in q_ if x != _u(k + 1)]
    if len(pre) == len(q_.prefix):
        raise SynthError(f"extend({q_}, {k}): u{k + 1} does not occur")
    i = pre.index(_u(k))
    return Game(tuple(pre[:i + 1]) + (_u(k + 1),) + tuple(pre[i + 1:]))


def reveal(q_: Game, k: int) -> Game:
    """Move every environment move of rounds ``< k`` that appears after ``∃u_k`` to immediately
    before ``∃u_k`` (keeping their order)."""
    i = q_.pos("u", k)
    late = [x for x in q_.prefix[i + 1:] if x[1] == "w" and x[2] < k]
    rest = [x for x in q_.prefix if x not in late]
    j = rest.index(_u(k))
    return Game(tuple(rest[:j]) + tuple(late) + tuple(rest[j:]))


def _unrevealed(q_: Game, k: int) -> bool:
    i = q_.pos("u", k)
    return any(s == "w" and j < k for _, s, j in q_.prefix[i + 1:])


BOTTOM = "⊥"
CAUSAL = "ℂ"


@dataclass(frozen=True, slots=True)
class Node:
    """A node of D: decision variable ``u_k`` and game ``q``, or a sink (``sink`` is ⊥ or ℂ)."""

    k: int | None
    game: Game | None
    sink: str | None = None

    def __str__(self) -> str:
        return self.sink if self.sink else f"(∃u{self.k}, {self.game})"

    @property
    def alpha(self) -> int:
        """The paper's measure: the number of ``σ_u`` letters in ``∃u_k s`` (0 at sinks)."""
        if self.sink:
            return 0
        i = self.game.pos("u", self.k)
        return sum(1 for _, s, _k in self.game.prefix[i:] if s == "u")


def initial_node(H: int) -> Node:
    if H < 1:
        raise SynthError(f"H must be >= 1, got {H}")
    return Node(0, initial_game(H))


def step(node: Node, label: bool) -> tuple[Node, str]:
    """The unique edge of D out of ``node`` with label ``label`` = ⟦node.game⟧: the next node
    and the rule's name."""
    if node.sink:
        raise SynthError(f"{node} is a sink: no edges leave it")
    q_, k = node.game, node.k
    if label:
        if is_causal(q_):
            return Node(None, None, CAUSAL), "PathToCont"
        return Node(k + 1, extend(q_, k)), "UpdateDom"
    if _unrevealed(q_, k):
        return Node(k, reveal(q_, k)), "UpdateReact"
    return Node(None, None, BOTTOM), "PathToBot"


@dataclass(frozen=True, slots=True)
class Transition:
    src: Node
    label: bool
    rule: str
    dst: Node


def walk(oracle: Callable[[Game], bool], H: int) -> list[Transition]:
    """Follow D from ``a_0``, asking ``oracle(q)`` for ⟦q⟧ at each node; the path to a sink.

    At most ``2H`` transitions (the paper's theorem); a longer path raises (it cannot happen).
    """
    node = initial_node(H)
    path: list[Transition] = []
    while not node.sink:
        label = bool(oracle(node.game))
        nxt, rule = step(node, label)
        path.append(Transition(node, label, rule, nxt))
        node = nxt
        if len(path) > 2 * H:
            raise AssertionError(f"walk exceeded 2H = {2 * H} transitions: {path}")
    return path


# =========================================================================== reactive synthesis


class _Unknown(Exception):
    """A sub-query timed out or the budget ran out."""


@dataclass
class _Ctx:
    problem: Problem
    eps: Fraction
    m: Fraction                      # margin of every sub-query
    exact: bool                      # every set finite: Boolean oracles, exact search
    budget: Budget
    method: str
    lu: list[Fraction]               # L of rho w.r.t. the block u_k (inf-norm)
    lw: list[list[Fraction]]         # L of rho w.r.t. the single coordinate w_{k,i}
    r_u: list[Fraction | None]       # exclusion radius around a failed u_k (None: everything)
    R_w: list[list[Fraction | None]]  # smallest cell width per coordinate (None: never split)
    options: dict
    res: SynthResult
    log: list[tuple[int, str, bool, str]] = field(default_factory=list)
    stages: int = 0
    level: int | None = None         # at most this many bisections per cell (None: no limit)
    blocked: bool = False            # a split was refused only because of ``level``

    def remaining(self) -> float | None:
        if self.budget.deadline is None:
            return None
        left = self.budget.deadline - time.perf_counter()
        if left <= 0:
            raise _Unknown("time budget exhausted")
        return left

    def sub_problem(self, fixed_u: Sequence[Sequence[Fraction]],
                    cells: Sequence[Sequence[Box | Choices]]) -> Problem:
        p = self.problem
        sb = dict(p.step_bounds)
        for t, row in enumerate(fixed_u):
            for n, v in zip(p.system.inputs, row, strict=True):
                sb[(n, t)] = Box(v, v)
        for t, cell in enumerate(cells):
            for n, s in zip(p.system.disturbances, cell, strict=True):
                sb[(n, t)] = s
        sub = p.replace(step_bounds=sb)
        sub.__dict__["lipschitz"] = p.lipschitz  # independent of the sets: reuse (cached_property)
        return sub

    def query(self, sub: Problem, game: str) -> SynthResult:
        from .cegis import solve

        opts = {"candidate": "all", **self.options}
        r = solve(sub, method=self.method, game=game, eps=self.m, timeout=self.remaining(),
                  worst_case_robustness=False, **opts)
        self.res.oracle_calls += r.oracle_calls
        self.res.iterations += 1
        if r.verdict == "unknown":
            raise _Unknown(f"a {game} sub-query gave up: {r.reason}")
        return r


def _block_lipschitz(problem: Problem) -> tuple[list[Fraction], list[list[Fraction]]]:
    """Exact Lipschitz constants of ``rho(phi)`` w.r.t. each block ``u_k`` (inf-norm: the
    1-norm of the gradient's block, maximized over the (predicate, step) reads) and w.r.t.
    each single coordinate ``w_{k,i}`` (the largest ``|gradient entry|``)."""
    sysm, H = problem.system, problem.horizon
    nu, nw = sysm.n_u, sysm.n_w
    lu = [Fraction(0)] * H
    lw = [[Fraction(0)] * nw for _ in range(H)]
    for p, steps in read_times(problem.formula).items():
        for s in steps:
            g = predicate_gradient(p, sysm, H, s)
            for k in range(H):
                lu[k] = max(lu[k], sum((abs(x) for x in g.g_u[k * nu:(k + 1) * nu]), Fraction(0)))
                for i in range(nw):
                    lw[k][i] = max(lw[k][i], abs(g.g_w[k * nw + i]))
    return lu, lw


def _is_finite(s) -> bool:
    return isinstance(s, Choices) or s.lo == s.hi


def solve_reactive(problem: Problem, eps=None, timeout: float | None = None, *,
                   cells: str = "complete", method: str | None = None,
                   deepen: bool = True, **options) -> SynthResult:
    """Synthesize a causal decision tree (the paper's Sec. 4) for ``problem``.

    Verdicts: "dominant" (a chain wins: ``tree`` is a chain and ``controls`` holds it),
    "reactive" (only a branching tree was found), "none" (see *Guarantees*), "unknown" (a
    sub-query or the budget ``timeout`` [s] ran out; the statistics so far are kept).

    Algorithm
    ---------
    A depth-first walk of D, one decision at a time: at stage ``k`` the past is a *prefix*,
    ``u_0..u_{k-1}`` fixed and ``w_0..w_{k-1}`` restricted to cells, i.e. the sub-problem
    ``problem.replace(step_bounds=...)``; the remaining game over ``u_k.., w_k..`` starts at
    its own ``a_0``:

    1. ``(u_k, ∃u_k ∀w_k..w_{H-1} ∃u_{k+1}..)`` -- the easier non-causal game prunes and
       proposes ``u_k``. A CEGIS loop: Z3 proposes ``u_k``; the *response game* ``∀w ∃u_{k+1}..
       phi`` with ``u_k`` fixed is answered as ``not (∃w ∀u_{k+1}.. not phi)``, an
       env-dominant query of :func:`synth.cegis.solve` (end of the paper's Sec. 3). A dominant
       ``w*`` for the environment refutes ``u_k`` exactly; it is generalized by requiring of
       later candidates ``∃u'_{k+1}..: rho(u_<k, u_k, u', w*) >= m`` (fresh copies ``u'`` per
       counterexample), which removes at least the open box of radius ``m / L_{u_k}`` around
       the refuted candidate. No candidate left: edge PathToBot, this prefix is lost.
    2. A surviving ``u_k``: edge UpdateDom. The extensions of the dominant fragment are taken
       in one query, ``∃u_k..u_{H-1} ∀w_k..``: a dominant continuation (a *chain*) ends the
       stage (PathToCont). So dominant stretches stay chains, and at stage 0 a dominant
       controller gives verdict "dominant".
    3. Otherwise edge UpdateReact, ``reveal``: the tree branches on ``w_k`` and stage ``k+1``
       is solved per cell with ``u_k`` fixed. Cells are split adaptively: the whole set is
       tried first, a cell is bisected (finite sets: their sorted list halved, down to single
       choices) only when its sub-game fails, down to the smallest width ``R_{k,i}``. When a
       cell of the smallest size fails, the candidate ``u_k`` fails and the box of radius
       ``r_k`` around it is removed (finite inputs: the point); back to step 1.
    4. At the last stage ``H-1`` only the dominant query is left (``w_{H-1}`` is never seen).

    Every sub-query uses the machinery of :mod:`synth.cegis` with margin ``m``: ``naive``
    (Alg. 1, exact Boolean) when every set is finite, else ``eps-cegis`` (Alg. 2/3).

    Cell sizes and eps-completeness
    -------------------------------
    Why cells of width ``R`` keep eps-completeness (one stage): if a continuation strategy has
    margin ``mu`` at a cell's centre ``c``, playing the same continuation for every ``w_k`` in
    the cell changes ``rho`` by at most ``L_{w_k,i} |w_{k,i} - c_i| <= L_{w_k,i} R / 2`` per
    coordinate (the Lipschitz constant w.r.t. the single coordinate being split, sound since
    the rest of the run is held fixed, and larger cells than the whole-sequence ``L_w``
    gives). With the paper's ``R_min = eps / L_{w_k,i}`` a margin ``eps`` at the centre keeps
    ``eps / 2 > 0`` on the whole cell. Likewise a removed candidate box of radius ``r`` costs
    ``L_{u_k} r``. These losses add up over the ``H - 1`` branching stages, so by default
    (``cells="complete"``) the budget is split: sub-queries use ``m = eps / 2`` and each
    stage may lose ``eps / (4 (H - 1))`` to the ``u_k`` box and as much to the cells, i.e.
    ``R_{k,i} = eps / (2 (H-1) n_w L_{w_k,i})`` and ``r_k = eps / (4 (H-1) L_{u_k})``.
    ``cells="paper"`` uses the paper's ``R_{k,i} = eps / L_{w_k,i}`` (fewer splits, weaker
    completeness). The margin a "none" is complete for is computed from the sizes actually
    used, ``m + sum_k (L_{u_k} r_k + sum_i L_{w_k,i} R_{k,i} / 2)``, and reported as
    ``SynthResult.eps``: it equals ``eps`` by default.

    Guarantees
    ----------
    * **Soundness (exact).** Every returned tree passes :meth:`DecisionTree.verify` (exact Z3:
      one query per leaf plus coverage of ``W`` at every node) before it is returned.
    * **"none", finite sets (exact).** All oracles are Boolean and the search exhausts every
      choice and every cell: no causal controller exists at all.
    * **"none", boxes (eps-approximate).** No causal strategy (``u_k`` any function of
      ``w_0..w_{k-1}``) has worst-case robustness ``>= SynthResult.eps``. By induction over the
      stages: a continuation with margin ``m + loss_k`` is never pruned (a refuting ``w*`` only
      removes inputs with robustness ``< m``), no removed box contains its ``u_k`` or a
      neighbour that would have worked, and on every smallest cell the centre's continuation
      keeps margin ``m + loss_{k+1}``; the last stage's eps-cegis is complete for ``m``. When
      the root's non-causal game already fails, the "none" holds even for controllers that
      know the future disturbances (with margin ``m``).
    * **Termination.** Candidates at a stage are pairwise ``min(m / L_{u_k}, r_k)`` apart and
      cells have a smallest width, so each stage asks finitely many sub-queries; each
      sub-query terminates (Thm. 1). The walk of D within a stage takes at most ``2(H - k)``
      transitions (checked on the pure D in the tests); the tree's branching is what the
      splitting needs, which is not bounded by ``2H`` oracle calls.
    * The tree is causal by construction: ``u_k`` is chosen before ``w_k`` is branched on.

    ``deepen`` (default True) runs the search with at most 1, 2, .. bisections per cell and
    stage, then without a limit: a coarse tree is found without first refining hopeless cells
    down to ``R_min``; a level that fails without refusing a split is final (so the
    guarantees above are unchanged). ``options`` go to every sub-query (e.g.
    ``adversary="opt"``); ``method`` overrides the sub-query method.
    """
    from .cegis import METHODS, margin_and_budget

    eps = margin_and_budget(problem, eps, timeout)
    if cells not in ("complete", "paper"):
        raise InputError(f"cells must be 'complete' or 'paper', got {cells!r}")
    for k in ("game", "worst_case_robustness"):
        if k in options:
            raise InputError(f"option {k!r} cannot be passed to solve_reactive")
    H, sysm = problem.horizon, problem.system
    nu, nw = sysm.n_u, sysm.n_w
    all_sets = [problem.set_at(n, t) for t in range(H)
                for n in (*sysm.inputs, *sysm.disturbances)]
    exact = all(_is_finite(s) for s in all_sets)
    if method is None:
        method = "naive" if exact else "eps-cegis"
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    budget = Budget(timeout)
    res = SynthResult(verdict="unknown", method=f"reactive/{method}", game="reactive",
                      lipschitz=float(problem.lipschitz.L_w))
    lu, lw = _block_lipschitz(problem)
    if H == 1:
        m = eps
        delta = Fraction(0)
    else:
        m = eps / 2
        delta = eps / (4 * (H - 1))
    r_u: list[Fraction | None] = []
    R_w: list[list[Fraction | None]] = []
    complete_for = m
    for k in range(H):
        r_u.append(None if lu[k] == 0 else delta / lu[k])
        row = []
        for i in range(nw):
            if lw[k][i] == 0:
                row.append(None)
            elif cells == "paper":
                row.append(eps / lw[k][i])
            else:
                row.append(2 * delta / (nw * lw[k][i]))
        R_w.append(row)
        if k < H - 1 and not exact:
            complete_for += delta + sum((lw[k][i] * R / 2 for i, R in enumerate(row)
                                         if R is not None), Fraction(0))
    res.eps = None if exact else float(complete_for)
    ctx = _Ctx(problem, eps, m, exact, budget, method, lu, lw, r_u, R_w, dict(options), res)
    try:
        # The paper's order (Sec. 4 opens with "Failing to find a dominant strategy"): one
        # dominant query first -- a winning open-loop controller is the chain, found without
        # the pruning games of the walk (measured: car following H = 6..10, 0.1-0.3 s
        # instead of 1.5-6 s).
        tree = None
        dom = ctx.query(problem, "dominant")
        if dom.verdict == "dominant":
            W = [[problem.set_at(n, k) for n in sysm.disturbances] for k in range(H)]
            tree = DecisionTree.chain(dom.controls_exact, W)
        # iterative deepening on the splitting resolution: a coarse tree is found without
        # first refining a hopeless cell down to R_min; a failure at a level where no split
        # was refused is final, and the last level has no limit (the complete search)
        level = 1 if deepen else None
        while tree is None:
            ctx.level, ctx.blocked = level, False
            tree, why = _stage(ctx, [], [], 0)
            if tree is not None or not ctx.blocked:
                break
            level = level + 1 if level < 12 else None
    except _Unknown as exc:
        res.verdict, res.reason = "unknown", f"{exc} (budget {timeout} s); {_stats(ctx)}"
        res.seconds = budget.elapsed()
        return res
    if tree is None:
        res.verdict = "none"
        claim = ("exactly (finite sets, Boolean oracles, exhaustive search)" if exact else
                 f"for margin {float(complete_for):g}: no causal strategy has worst-case "
                 f"robustness >= {float(complete_for):g}")
        res.reason = f"{why}; complete {claim}; {_stats(ctx)}"
        res.seconds = budget.elapsed()
        return res
    why_not: list[str] = []
    ms = budget.ms_left()
    if not tree.verify(problem, timeout_ms=ms, reason=why_not):
        if budget.expired():
            res.verdict, res.reason = "unknown", "time budget exhausted while verifying the tree"
            res.seconds = budget.elapsed()
            return res
        raise InternalError(f"a synthesized tree failed verification: {why_not}")
    res.tree = tree
    if tree.is_chain():
        from .cegis import verify_dominant

        res.verdict = "dominant"
        res.controls_exact = tree.chain_controls()
        if not verify_dominant(problem, res.controls_exact, "u", timeout_ms=budget.ms_left()):
            raise InternalError("a dominant chain failed its exact re-verification")
        res.controls = np.array([[float(v) for v in row] for row in res.controls_exact],
                                float).reshape(H, nu)
    else:
        res.verdict = "reactive"
    res.reason = (f"causal decision tree with {tree.size} nodes, {tree.leaves} leaves, verified "
                  f"exactly; {_stats(ctx)}")
    res.seconds = budget.elapsed()
    return res


def _stats(ctx: _Ctx) -> str:
    return f"{ctx.stages} stage sub-games, {len(ctx.res.counterexamples)} pruning counterexamples"


def _stage(ctx: _Ctx, fixed_u: list, cells: list, k: int):
    """Solve the remaining game from stage ``k`` under the prefix; (tree or None, reason)."""
    p = ctx.problem
    H, sysm = p.horizon, p.system
    ctx.stages += 1
    sub = ctx.sub_problem(fixed_u, cells)
    if k == H - 1:
        r = ctx.query(sub, "dominant")
        ctx.log.append((k, str(Game((_u(k), _w(k)))), r.verdict == "dominant", "last"))
        if r.verdict == "dominant":
            return DecisionTree(tuple(r.controls_exact[k])), ""
        return None, f"no u{k} wins the last step under the prefix"
    u_sets = [p.set_at(n, k) for n in sysm.inputs]
    u_vars = [z3.Real(f"s{ctx.stages}_u{k}_{n}") for n in sysm.inputs]
    cand = z3.Solver()
    cand.add(*_domain(u_vars, u_sets))
    later = [[p.set_at(n, t) for n in sysm.inputs] for t in range(k + 1, H)]
    n_cex = 0
    dominant_checked = False
    while True:
        ctx.remaining()
        ms = ctx.budget.ms_left()
        if ms is not None:
            cand.set("timeout", ms)
        ctx.res.oracle_calls += 1
        r = cand.check()
        if r == z3.unknown:
            raise _Unknown(f"candidate query gave up: {cand.reason_unknown()}")
        if r == z3.unsat:
            ctx.log.append((k, "a0", False, "PathToBot"))
            return None, (f"no u{k} survives the non-causal game ∃u{k} ∀w ∃u{k + 1}.. and the "
                          f"branching search (stage {k})" if k else
                          "no u0 survives the non-causal game ∃u0 ∀w0.. ∃u1.. and the "
                          "branching search")
        mdl = cand.model()
        a = tuple(value_of(mdl, v) for v in u_vars)
        # the response game with u_k = a fixed: ∀w ∃u_{k+1}.. phi, via env-dominant "none"
        env = ctx.query(ctx.sub_problem([*fixed_u, a], cells), "env-dominant")
        if env.verdict == "dominant":
            n_cex += 1
            w_star = env.controls_exact
            ctx.res.counterexamples.append(np.array([[float(x) for x in row] for row in w_star]))
            copies = [[z3.Real(f"s{ctx.stages}_c{n_cex}_u{t}_{n}") for n in sysm.inputs]
                      for t in range(k + 1, H)]
            for row, sets in zip(copies, later, strict=True):
                cand.add(*_domain(row, sets))
            U = [list(r_) for r_ in fixed_u] + [u_vars] + copies
            tr = sysm.symbolic_trace(list(p.x0), U, [list(r_) for r_ in w_star])
            cand.add(holds(p.formula, tr) if ctx.exact else at_least(p.formula, tr, ctx.m))
            continue
        ctx.log.append((k, "a0", True, "UpdateDom"))
        if not dominant_checked:
            dominant_checked = True
            d = ctx.query(sub, "dominant")
            if d.verdict == "dominant":
                ctx.log.append((k, "dominant", True, "PathToCont"))
                W = [[p.set_at(n, t) for n in sysm.disturbances] for t in range(H)]
                return DecisionTree.chain(d.controls_exact[k:], W[k:]), ""
            ctx.log.append((k, "dominant", False, "UpdateReact"))
        branches = _branch(ctx, [*fixed_u, a], cells, k)
        if branches is not None:
            return DecisionTree(a, tuple(branches)), ""
        # the candidate failed on a smallest cell: remove it (finite: the point) and go on
        cand.add(_outside(u_vars, u_sets, a, ctx.r_u[k]))


def _branch(ctx: _Ctx, fixed_u: list, cells: list, k: int):
    """Branches on ``w_k`` covering ``W_k`` with a subtree each, or None."""
    p = ctx.problem
    W_k = tuple(p.set_at(n, k) for n in p.system.disturbances)
    todo = [(W_k, 0)]
    done = []
    while todo:
        C, depth = todo.pop(0)
        child, _ = _stage(ctx, fixed_u, [*cells, C], k + 1)
        if child is not None:
            done.append(Branch(tuple(s.lo for s in C), tuple(s.hi for s in C), child))
            continue
        parts = _split(C, ctx.R_w[k])
        if parts is None:
            return None
        if ctx.level is not None and depth >= ctx.level:
            ctx.blocked = True
            return None
        todo[0:0] = [(c, depth + 1) for c in parts]
    done.sort(key=lambda b: b.lo)
    return done


def _split(C: tuple, R: Sequence[Fraction | None]):
    """Bisect a cell: a finite coordinate with several values first (its sorted list halved),
    else the box coordinate widest relative to its smallest width ``R_i``; None when no
    coordinate may be split further."""
    for i, s in enumerate(C):
        if isinstance(s, Choices) and len(s.values) > 1:
            h = len(s.values) // 2
            return [C[:i] + (Choices(s.values[:h]),) + C[i + 1:],
                    C[:i] + (Choices(s.values[h:]),) + C[i + 1:]]
    best, ratio = None, Fraction(1)
    for i, s in enumerate(C):
        if isinstance(s, Box) and R[i] is not None and s.width > R[i]:
            r = s.width / R[i]
            if r > ratio:
                best, ratio = i, r
    if best is None:
        return None
    s = C[best]
    mid = (s.lo + s.hi) / 2
    return [C[:best] + (Box(s.lo, mid),) + C[best + 1:],
            C[:best] + (Box(mid, s.hi),) + C[best + 1:]]


def _domain(vars_, sets) -> list:
    out = []
    for v, s in zip(vars_, sets, strict=True):
        if isinstance(s, Choices):
            out.append(z3.Or([v == q(c) for c in s.values]))
        else:
            out.extend([v >= q(s.lo), v <= q(s.hi)])
    return out


def _outside(vars_, sets, a, radius: Fraction | None):
    """Not in the open inf-norm box of ``radius`` around ``a`` (finite or fixed coordinates:
    not equal to ``a``; ``radius`` None: nothing is left)."""
    lits = []
    for v, s, c in zip(vars_, sets, a, strict=True):
        if _is_finite(s):
            lits.append(v != q(c))
        elif radius is None:
            continue
        else:
            lits.extend([v <= q(c - radius), v >= q(c + radius)])
    if radius is None and not all(_is_finite(s) for s in sets):
        return z3.BoolVal(False)
    return z3.Or(lits) if lits else z3.BoolVal(False)


__all__ = [
    "BOTTOM", "CAUSAL", "Game", "Node", "Transition", "dominant", "extend", "fully_reactive",
    "initial_game", "initial_node", "is_causal", "is_order_preserving", "order_preserving",
    "reveal", "solve_reactive", "step", "walk",
]
