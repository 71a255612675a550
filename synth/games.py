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
:func:`synth.solvers.reactive.solve_reactive` builds a causal decision tree stage by stage
(see its docstring). This module is the game graph alone: data and logic, no Z3.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from .errors import SynthError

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


def exists_u(k: int) -> Quant:
    return ("E", "u", k)


def forall_w(k: int) -> Quant:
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
                pre.append(exists_u(iu))
                iu += 1
            else:
                pre.append(forall_w(iw))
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
    return Game(tuple(exists_u(k) for k in range(H)) + tuple(forall_w(k) for k in range(H)))


def fully_reactive(H: int) -> Game:
    """``∃u0 ∀w0 ∃u1 ∀w1 ..`` (Eqn. FullyReactive)."""
    return Game(tuple(x for k in range(H) for x in (exists_u(k), forall_w(k))))


def k_reactive(H: int, k: int) -> Game:
    """The game with ``k`` revealed stages (the knob of :class:`~synth.solvers.reactive.
    ReactiveOptions`): ``∃u0 ∀w0 .. ∃u_{k-1} ∀w_{k-1} ∃u_k .. ∃u_{H-1} ∀w_k .. ∀w_{H-1}``, i.e.
    ``u_j`` sees ``w_0..w_{j-1}`` for ``j <= k`` and the stages ``>= k`` are one dominant
    block. ``k = 0`` is :func:`dominant`, ``k = H - 1`` is :func:`fully_reactive`."""
    if not 0 <= k <= max(H - 1, 0):
        raise SynthError(f"k must be in 0..{max(H - 1, 0)} for H = {H}, got {k}")
    return Game(tuple(x for j in range(k) for x in (exists_u(j), forall_w(j)))
                + tuple(exists_u(j) for j in range(k, H)) + tuple(forall_w(j) for j in range(k, H)))


def revealed(q_: Game) -> int:
    """The number of revealed stages of ``q``: environment moves that precede the last
    decision ``∃u_{H-1}`` (0 for :func:`dominant`, ``k`` for :func:`k_reactive`, ``H`` for
    :func:`initial_game`)."""
    H = q_.horizon
    if H == 0:
        return 0
    last = q_.pos("u", H - 1)
    return sum(1 for _, s, _k in q_.prefix[:last] if s == "w")


def initial_game(H: int) -> Game:
    """The game of ``a_0``: ``∃u0 ∀w0 .. ∀w_{H-1} ∃u1 .. ∃u_{H-1}``."""
    return Game((exists_u(0),) + tuple(forall_w(k) for k in range(H))
                + tuple(exists_u(k) for k in range(1, H)))


def extend(q_: Game, k: int) -> Game:
    """Move ``∃u_{k+1}`` to immediately after ``∃u_k``."""
    pre = [x for x in q_ if x != exists_u(k + 1)]
    if len(pre) == len(q_.prefix):
        raise SynthError(f"extend({q_}, {k}): u{k + 1} does not occur")
    i = pre.index(exists_u(k))
    return Game(tuple(pre[:i + 1]) + (exists_u(k + 1),) + tuple(pre[i + 1:]))


def reveal(q_: Game, k: int) -> Game:
    """Move every environment move of rounds ``< k`` that appears after ``∃u_k`` to immediately
    before ``∃u_k`` (keeping their order)."""
    i = q_.pos("u", k)
    late = [x for x in q_.prefix[i + 1:] if x[1] == "w" and x[2] < k]
    rest = [x for x in q_.prefix if x not in late]
    j = rest.index(exists_u(k))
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


def transitions(H: int) -> list[Transition]:
    """Every edge of D reachable from ``a_0`` (both labels at every node), in breadth-first
    order: the graph the paper draws for small ``H`` (``2^H - 1`` non-sink nodes)."""
    out: list[Transition] = []
    seen: set[Node] = set()
    todo = [initial_node(H)]
    while todo:
        node = todo.pop(0)
        if node.sink or node in seen:
            continue
        seen.add(node)
        for label in (True, False):
            nxt, rule = step(node, label)
            out.append(Transition(node, label, rule, nxt))
            todo.append(nxt)
    return out


__all__ = [
    "BOTTOM", "CAUSAL", "Game", "Node", "Transition", "dominant", "extend", "fully_reactive",
    "initial_game", "initial_node", "is_causal", "is_order_preserving", "k_reactive",
    "order_preserving", "reveal", "revealed", "step", "transitions", "walk",
]
