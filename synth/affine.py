"""Compact causal strategies: affine laws of the disturbances already seen, and trees of such
laws of a fixed depth (issue 11, first bullet), synthesized with the paper's eps-complete CEGIS
(Alg. 2 with Alg. 3's boxes) in parameter space.

The class
---------
An *affine causal strategy* plays, at step ``k``,

.. math:: u_k = v_k + \\sum_{j < k n_w} K_{k,j} \\, w_j

where ``w_0 .. w_{k-1}`` are flattened in time order (``n_w`` values per step): ``u_k``
depends only on the past, so the strategy is causal in the sense of the paper's Sec. 4
(reactive hierarchy), and a constant node (``K_k = 0``) is the paper's open-loop controller.
``theta = (v, K)``; the class ``A`` is every ``theta`` whose inputs stay in U for every ``w``
in ``W^H``, normalized in two ways: a gain on a disturbance whose set at that step is one
point is 0 (its constant contribution belongs to ``v``: this keeps ``theta``'s set bounded
and loses no strategy, as a function of ``w``), and an input whose set is finite
(``Choices``) has a zero gain row. The second loses nothing when the disturbances it could
read have interval sets (a non-constant affine law over an interval takes infinitely many
values) but is a restriction when they are finite too (``u_1 = w_0`` with both in ``{-1,
1}`` is excluded): the class ``A`` -- and every statement below -- is the normalized one.

Trees of affine nodes of depth d: the class ``T_d``
-------------------------------------------------
The partition is fixed per depth, so the class is well defined and the search stays linear.
The *splittable coordinates* are the free interval disturbance coordinates ``w_j`` of steps
``0 .. H-2`` (flattened index ``j = t n_w + i``, in time order; ``w_{H-1}`` is read by no
input, a finite or one-point set is never split). Depth ``d`` splits the first ``d`` of them
at their midpoints ``m_j`` into ``[lo_j, m_j)`` (bit 0) and ``[m_j, hi_j]`` (bit 1). A node
at step ``k`` is keyed by the bits of the split coordinates before step ``k`` (so there are
``2^{s_k}`` nodes at step ``k``, ``s_k`` of them seen, and ``2^d`` paths); it plays

.. math:: u_k = v + \\mathrm{gain} \\cdot (w_0 .. w_{k-1})

with the same gain coordinates (and normalization) as the affine class, and branches on
``w_k`` into the halves of its split coordinates (the other coordinates keep their whole
set). ``T_0`` is the affine class ``A``; ``d <= MAX_DEPTH = 6`` and ``d <=`` the number of
splittable coordinates (InputError otherwise). ``u in U`` is required for every ``w`` in each
node's cell (the affine form bounded over the cell: its centre and half-widths, not W's).
A tree's worst-case robustness is ``min_p min_{w in cl(C_p)} rho(phi, u_p(theta, w), w)``
over the paths ``p`` and the *closed* cells ``cl(C_p)``; along a path ``u`` is affine in ``w``
and ``rho`` is continuous, so this is the infimum over the half-open cells too (the
convention at a midpoint does not matter), and the tree JSON lists closed cells (shared
endpoints; :meth:`synth.trees.DecisionTree.policy` takes the first listed branch).

For a fixed counterexample ``w*`` and a path ``p`` whose closed cell holds it, only the
nodes on ``p`` act, so the guard ``rho(phi, u_p(theta, w*), w*) >= eps`` is linear in theta
(every node's parameters jointly, exactly as below); for fixed theta the verifier "exists
``w`` in ``cl(C_p)``: not phi" is linear in ``w``, one query per path. The search below is
the same loop for every ``d``: nodes, their cells and the paths are the only differences.

The search: Alg. 2 with Alg. 3's boxes, in theta-space
--------------------------------------------------------
For fixed counterexamples ``w*`` the candidate query

    ``rho(phi, u(theta, w*), w*) >= eps`` for every stored ``w*``  and  ``u(theta, w) in U``
    for every ``w in W``

is linear in ``theta`` (with disjunctions from min/max): ``u(theta, w*)`` is affine in
``theta``; for a box ``U = [lo, hi]`` and box hull ``W_j = c_j +- r_j`` the extremes of
``v_k + K_k . w`` over ``W`` are ``v_k + K_k . c +- |K_k| . r``, linearized with auxiliary
variables ``a >= K``, ``a >= -K`` (``a = |K|`` is a witness, so the linearization is exact,
not just sound; the extremes of an affine form over a finite set are at its ``lo``/``hi``,
so the hull is exact there too). Every stored counterexample stays in the query (candidate
"all" of the paper's Alg. 2: the query stays linear in theta however many there are). For
fixed ``theta`` the verifier "exists ``w in W``: not ``phi(u(theta, w), w)``" is linear in
``w``. A refuted candidate ``theta_m`` (``rho(theta_m, w*_m) <= 0``) is the centre of a box of
radius ``eps / L_theta`` (Alg. 3's box, Lemma 2) on which ``rho(., w*_m) < eps``; the guard
``rho(theta, w*_m) >= eps`` excludes that box already, so the boxes need no constraints of
their own.

Heuristics that keep the guarantees (every model they return satisfies the query):

* candidates (``candidate="probe"``, default): from the third round on, after a model with
  margin ``m >= eps`` up to ``_PROBES`` more queries ask for margin ``2m``, then bisect (the
  first rounds usually win outright); ``"margin"`` asks Z3's Optimize for the largest margin
  (fewer rounds, ~10x dearer queries); ``"any"`` takes the first model;
* the verifier: the proof is asked first of :func:`synth.exact.verify_affine` itself (one
  call; so every accepted strategy has passed the independent exact check); if it fails,
  counterexamples are taken among the vertices of ``W`` (small numbers keep later queries
  cheap), up to ``batch`` per round, and only if no vertex refutes from all of ``W``;
* the first counterexamples (no oracle call): a seeded random point of ``W``, the two corners
  (every coordinate at ``lo``, at ``hi``) and the one-step impulses (one corner with the
  disturbances of a single step at the other bound) -- the usual worst cases of linear
  dynamics; on the pursuit family they leave one round in most runs;
* stages: the affine stage first; when its winner has a gain ``!= 0``, the open-loop stage
  (the same solver under the assumption ``K = 0`` and, for a tree, one ``v`` per step, so
  every guard is reused) decides whether
  a plan of margin ``eps`` exists and replaces the strategy by it if so.

Lipschitz bound in theta (infinity norm)
----------------------------------------
Let ``L_u`` be the sound infinity-norm Lipschitz constant of ``rho`` in the flattened inputs
(:mod:`synth.lipschitz`). For ``theta, theta'`` with ``||theta - theta'||_inf <= delta`` and a
fixed ``w``,

.. math:: |\\Delta u_k| \\le |\\Delta v_k| + \\sum_j |\\Delta K_{k,j}| |w_j|
          \\le \\delta \\, (1 + \\sum_{j \\in G_k} |w_j|),

``G_k`` the gain coordinates of row ``k`` (free disturbances before step ``k``). Hence
``|rho(theta, w) - rho(theta', w)| <= L_u (1 + S(w)) delta`` with ``S(w) = max_k sum_{G_k}
|w_j|``, and over all of ``W``: ``L_theta = L_u (1 + M)``, ``M = max_k sum_{j in G_k}
max_{W_j} |w|``. It grows with the size of W (and with its distance from 0).

For a tree of ``T_d`` and a fixed ``w``, only the parameters of the nodes on ``w``'s path
``p`` act, so the same bound holds with ``theta`` restricted to ``p``: ``|rho(theta, w) -
rho(theta', w)| <= L_u (1 + S(w)) ||theta|_p - theta'|_p||_inf <= L_theta ||theta -
theta'||_inf``, with the same ``L_theta = L_u (1 + M)`` (``M`` over a path's cells is at most
``M`` over W, and one half of each split contains the endpoint of largest ``|w_j|``).

Theta's set, the packing number and the oracle-call bound (Lemma 1, Thm. 1)
---------------------------------------------------------------------------
``u in U`` for every ``w`` bounds ``K``: ``sum_j |K_{k,j}| (w_hi_j - w_lo_j) <= u_hi -
u_lo``, so ``|K_{k,j}| <= B_j = (u_hi - u_lo) / (w_hi_j - w_lo_j)``, and ``v_k + K_k . c in
U`` gives ``v_k in [u_lo - S_c, u_hi + S_c]``, ``S_c = sum_j B_j |c_j|``; in ``T_d`` the
same per node, with ``w_hi_j - w_lo_j`` and ``c_j`` the node's cell's width and centre (a
split halves the width: ``B_j`` doubles). Candidates are pairwise at least ``R_min = eps /
L_theta`` apart (Lemma 2's box argument, in theta): a later candidate ``theta_n`` has
``rho_p(theta_n, w*_m) >= eps`` while ``rho_p(theta_m, w*_m) <= 0`` on the path ``p`` the
counterexample refuted. So there are at most ``N`` candidates, ``N`` the packing number of
that bounding box (per coordinate of width ``d``: ``floor(d / R_min) + 1`` half-open cells,
at most the number of choices of a finite set). A round costs at most ``c = 2 + P +
max(batch + n_p, 2 n_p)`` oracle calls for ``n_p = 2^d`` paths (``3 + P + batch`` at depth
0): the candidate query and ``P`` probes (``P = _PROBES`` for "probe", else 0), the exact
check, then vertex queries over the paths' cells (``k <= batch`` counterexamples and at most
one unsat query per path) or, when no vertex refutes, at most one unsat vertex query and one
query over the whole closed cell per path. The last round costs 1 (unsat) or is such a round
with a winner, itself one of the ``N``: at most ``c N + 1`` calls per stage. The open-loop
stage has its own ``N_V`` (``v`` in U, ``L_u``), so ``oracle_call_bound = (c N + 1) + (c N_V
+ 1)``. The bound is true and astronomically large (``N`` is exponential in the ``H n_u +
n_u n_w H (H - 1) / 2`` dimensions of theta, times up to ``2^d`` nodes per step in ``T_d``);
the search stops far earlier in practice.

What is guaranteed
------------------
* **Soundness** (Thm. "Soundness"): every returned strategy passed
  :func:`synth.exact.verify_affine` (depth 0) or :func:`synth.exact.verify_affine_tree`
  (every path, every closed cell, coverage of each node's set) -- exact checks sharing no
  encoding with this search: ``u_k`` in U and ``phi`` hold for every ``w`` in ``W^H``. A
  failure raises InternalError.
* **eps-completeness relative to the affine class** (Lemma 2, Thm. "eps-Completeness"):
  verdict "none" means no ``theta`` in ``A`` has worst-case robustness ``>= eps``. Such a
  ``theta`` satisfies every candidate query (its inputs are in U for every ``w``, exactly as
  encoded, and ``rho(theta, w*) >= eps`` for every ``w*`` in ``W``), so an unsat candidate
  query rules it out. Nothing is claimed about non-affine causal strategies (trees of affine
  nodes are the next step of issue 11): "none" is "no affine causal strategy wins with margin
  eps", not "no causal strategy wins".
* **eps-completeness relative to ``T_d``** (the same argument, Lemma 2 and Thm.
  "eps-Completeness"): verdict "none" at depth ``d`` means no tree of ``T_d`` (with the fixed
  partition above) has worst-case robustness ``>= eps``. Such a tree keeps every node's
  input in U over the node's closed cell (exactly the encoded constraint) and has ``rho_p >=
  eps`` at every point of every path's closed cell, so it satisfies every guard, whichever
  path's closed cell a counterexample was found in. Nothing is claimed about other
  partitions or deeper trees.
* **Termination** (Lemma 1, Thm. 1): at most ``oracle_call_bound`` oracle calls.
* Verdicts: "dominant" (``K = 0`` suffices: an affine winner whose gains are all 0, or the
  open-loop stage's plan), "reactive" (a winner with ``K != 0``; ``open_loop_excluded`` is
  True when the open-loop stage proved that no plan has margin ``eps``, None if the budget ran
  out first), "none", "unknown" (time or call budget, partial statistics kept).

:func:`nested_query` is the baseline: Z3's nested-quantifier yes/no query ``exists u_0
forall w_0 exists u_1 ... rho >= eps`` (no strategy comes back).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np
import z3

from .errors import InputError, InputTypeError, InternalError, SolverTimeout
from .exact import exact_value
from .problem import Problem
from .results import Stop, SynthResult, Verdict
from .smt import at_least, holds, q, value_of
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
    to_fraction,
)
from .systems import Box, Choices, single_value
from .trees import Branch, DecisionTree, json_num

__all__ = ["MAX_DEPTH", "AffineOptions", "AffineStrategy", "nested_query", "solve_affine",
           "solve_affine_game", "solve_affine_tree"]

Num = Fraction | z3.ArithRef


# --------------------------------------------------------------------------- result


@dataclass
class AffineStrategy:
    """The outcome of :func:`solve_affine`.

    ``v[k]`` (n_u exact Fractions) and ``K[k]`` (n_u rows of ``k * n_w`` Fractions) define
    ``u_k = v_k + K_k . (w_0 .. w_{k-1})`` when ``verdict`` is "dominant" or "reactive" (else
    ``None``); ``verified`` says the exact check :func:`synth.exact.verify_affine` passed.
    ``lipschitz_theta`` is ``L_theta = L_u (1 + M)``, ``packing_number`` the ``N`` of the affine
    stage and ``oracle_call_bound`` the bound on ``oracle_calls`` (module docstring).
    """

    verdict: str
    eps: Fraction
    horizon: int
    n_u: int
    n_w: int
    v: tuple[tuple[Fraction, ...], ...] | None = None
    K: tuple[tuple[tuple[Fraction, ...], ...], ...] | None = None
    verified: bool = False
    iterations: int = 0
    oracle_calls: int = 0
    oracle_call_bound: int | None = None
    seconds: float = 0.0
    lipschitz_u: Fraction | None = None
    lipschitz_theta: Fraction | None = None
    packing_number: int | None = None
    counterexamples: list[tuple[Fraction, ...]] = field(default_factory=list)
    reason: str = ""
    stop: Stop = Stop.DECIDED
    open_loop_excluded: bool | None = None
    w_lo: tuple[tuple[Fraction, ...], ...] = ()
    w_hi: tuple[tuple[Fraction, ...], ...] = ()
    depth: int = 0
    tree: DecisionTree | None = None

    @property
    def found(self) -> bool:
        return self.tree is not None or self.v is not None

    @property
    def reactive(self) -> bool:
        """True iff the strategy reacts: some gain is non-zero (depth 0), or the tree is not
        one open-loop plan (depth > 0: then ``v``/``K`` are ``None``)."""
        if self.K is not None:
            return any(g for Kk in self.K for row in Kk for g in row)
        return self.tree is not None

    def policy(self, w_seen: Any, step: int | None = None) -> tuple[Fraction, ...]:
        """``u_k`` for the disturbances seen so far: ``k`` rows of ``n_w`` values (or their
        ``k * n_w`` values flattened in time order); ``k = 0`` for the first move (a system
        without disturbances needs ``step = k``). Exact: floats are taken at their binary
        value."""
        if not self.found:
            raise InputError(f"verdict {self.verdict!r}: there is no strategy to play")
        flat = []
        for x in (w_seen if w_seen is not None else []):
            if isinstance(x, (Sequence, np.ndarray)) and not isinstance(x, (str, bytes)):
                flat.extend(x)
            else:
                flat.append(x)
        if (self.n_w and len(flat) % self.n_w) or (not self.n_w and flat):
            raise InputError(f"w_seen must hold k rows of n_w = {self.n_w} values, got "
                             f"{len(flat)} values")
        k = len(flat) // self.n_w if self.n_w else (step or 0)
        if step is not None and step != k:
            raise InputError(f"step {step} does not match the {k} steps of w_seen")
        if k >= self.horizon:
            raise InputError(f"w_seen has {k} steps but the strategy has moves for steps "
                             f"0..{self.horizon - 1} only")
        w = [exact_value(x) for x in flat]
        if self.v is None or self.K is None:  # a tree of affine nodes
            return self.tree.policy([w[t * self.n_w:(t + 1) * self.n_w] for t in range(k)])
        return tuple(self.v[k][i] + sum((g * x for g, x in zip(self.K[k][i], w, strict=True)),
                                        Fraction(0)) for i in range(self.n_u))

    def to_json(self) -> dict:
        """The issue's tree format (:meth:`synth.trees.DecisionTree.to_json`): a node is
        ``{"u": v, "gain": rows, "branches": [{"lo": .., "hi": .., "child": node}]}`` and
        plays ``u + gain . w_seen`` (one gain row per input, one coefficient per value of
        ``w_0 .. w_{k-1}`` flattened in time order); nodes at the last step have no branches.
        At depth 0 it is a chain (one branch per node, the whole of ``W_k``). Numbers are
        ints, exact floats, or ``"n/d"`` strings. The verdict and statistics ride along at
        the top (``"verdict"``, ``"tree"``: ``None`` without a strategy)."""
        tree = None
        if self.tree is not None:
            tree = self.tree.to_json()
        elif self.v is not None and self.K is not None:
            tree = self.chain().to_json()
        bound = self.oracle_call_bound
        return {"verdict": self.verdict, "eps": json_num(self.eps), "verified": self.verified,
                "depth": self.depth, "tree": tree, "iterations": self.iterations,
                "oracle_calls": self.oracle_calls,
                "oracle_call_bound": _json_bound(bound),
                "seconds": self.seconds, "reason": self.reason}

    def chain(self) -> DecisionTree:
        """``(v, K)`` as a chain of affine nodes (one branch per node, cell ``W_k``)."""
        if self.v is None or self.K is None:
            raise InputError(f"verdict {self.verdict!r}: there is no (v, K) to build a chain of")
        node = None
        for k in reversed(range(self.horizon)):
            br = () if node is None else (Branch(self.w_lo[k], self.w_hi[k], node),)
            node = DecisionTree(self.v[k], br, self.K[k])
        return node


def _json_bound(bound: int | None):
    """An int below 10**15, a float above (rounded; the bound stays a bound only as an order
    of magnitude), or the text ``"1e+N"`` beyond the float range."""
    if bound is None or bound < 10**15:
        return bound
    if bound < 10**300:
        return float(bound)
    return f"1e+{len(str(bound)) - 1}"


# --------------------------------------------------------------------------- encoding


_QCACHE: dict[Fraction, z3.ArithRef] = {}
_QCTX: list = [None]  # the context the cache belongs to (a new default context clears it)


def _q(f: Fraction) -> z3.ArithRef:
    """:func:`synth.smt.q`, cached for the current default Z3 context (the encodings repeat
    few constants); ``synth.smt.fresh_context`` starts a new cache, so no old context is
    kept alive."""
    ctx = z3.main_ctx()
    if _QCTX[0] is not ctx or len(_QCACHE) > 50000:
        _QCACHE.clear()
        _QCTX[0] = ctx
    hit = _QCACHE.get(f)
    if hit is None:
        hit = _QCACHE[f] = q(f)
    return hit


def _value(m: z3.ModelRef, x: z3.ArithRef) -> Fraction:
    """:func:`synth.smt.value_of` for a variable, through the C API (one evaluation and one
    numeral string per value; the exact rational, never a decimal approximation)."""
    ctx = m.ctx
    out = (z3.Ast * 1)()
    if z3.z3core.Z3_model_eval(ctx.ref(), m.model, x.as_ast(), True, out):
        a = out[0]
        if z3.z3core.Z3_get_ast_kind(ctx.ref(), a) == z3.Z3_NUMERAL_AST:
            return Fraction(z3.z3core.Z3_get_numeral_string(ctx.ref(), a))
    return value_of(m, x)


# Real-sorted terms are built through Z3's C API directly: the Python wrappers' operator
# coercions (sort checks per argument) cost more than the solver on these small queries.
_core = z3.z3core


def _mk(fn, args: Sequence[z3.ExprRef], wrap=z3.ArithRef):
    ctx = args[0].ctx
    arr = (z3.Ast * len(args))()
    for i, a in enumerate(args):
        arr[i] = a.as_ast()
    return wrap(fn(ctx.ref(), len(args), arr), ctx)


def _mul(c: Fraction, x: Num) -> Num:
    if isinstance(x, Fraction):
        return c * x
    if c == 1:
        return x
    return _mk(_core.Z3_mk_mul, [_q(c), x])


def _sum(xs: Sequence[Num]) -> Num:
    const = Fraction(0)
    terms = []
    for x in xs:
        if isinstance(x, Fraction):
            const += x
        else:
            terms.append(x)
    if not terms:
        return const
    if const:
        terms.append(_q(const))
    return terms[0] if len(terms) == 1 else _mk(_core.Z3_mk_add, terms)


def _ge_term(a: z3.ArithRef, b: z3.ArithRef) -> z3.BoolRef:
    return z3.BoolRef(_core.Z3_mk_ge(a.ctx.ref(), a.as_ast(), b.as_ast()), a.ctx)


def _bool(xs: list[z3.BoolRef], conj: bool) -> z3.BoolRef:
    if not xs:
        return z3.BoolVal(conj)
    if len(xs) == 1:
        return xs[0]
    return _mk(_core.Z3_mk_and if conj else _core.Z3_mk_or, xs, z3.BoolRef)


def _trace(problem: Problem, u: list[list[Num]], w: list[list[Num]]) -> dict[str, list[Num]]:
    """The symbolic trace ``x_{t+1} = A x_t + B u_t + C w_t + c`` (exact matrices), every
    entry a Fraction or a linear Z3 term (this module's own unrolling)."""
    sysm = problem.system
    A, B, C, c = sysm.A_exact, sysm.B_exact, sysm.C_exact, sysm.c_exact
    x: list[list[Num]] = [[Fraction(v) for v in problem.x0]]
    for t in range(problem.horizon):
        prev = x[-1]
        nxt = []
        for r in range(len(sysm.states)):
            parts: list[Num] = [c[r]]
            parts += [_mul(a, p) for a, p in zip(A[r], prev, strict=True) if a]
            parts += [_mul(b, p) for b, p in zip(B[r], u[t], strict=True) if b]
            parts += [_mul(g, p) for g, p in zip(C[r], w[t], strict=True) if g]
            nxt.append(_sum(parts))
        x.append(nxt)
    tr: dict[str, list[Num]] = {}
    for i, n in enumerate(sysm.states):
        tr[n] = [x[t][i] for t in range(problem.horizon + 1)]
    for i, n in enumerate(sysm.inputs):
        tr[n] = [u[t][i] for t in range(problem.horizon)]
    for i, n in enumerate(sysm.disturbances):
        tr[n] = [w[t][i] for t in range(problem.horizon)]
    return tr


def _in_set(x: z3.ArithRef, s) -> list[z3.BoolRef]:
    """:func:`synth.smt.in_set` for one variable, with this module's cached constants (the
    term identities steer Z3's search; keep them as the benchmarks measured)."""
    if isinstance(s, Choices):
        return [z3.Or([x == _q(c) for c in s.values])]
    return [x >= _q(s.lo), x <= _q(s.hi)]


class _Game:
    """The sets of ``problem`` per step, theta's coordinates and the encodings of the two
    oracles (candidate query in theta, verifier in w), for the trees of affine nodes of
    ``depth`` bisection levels (``depth = 0``: one node per step, the affine class).

    Nodes are keyed by the bits of the split coordinates already seen (``()`` at the root and
    everywhere when ``depth = 0``); a path is the tuple of all ``depth`` bits; bit ``1``
    means the upper half ``[mid, hi]``."""

    def __init__(self, problem: Problem, depth: int = 0):
        self.problem = problem
        sysm = problem.system
        H = self.H = problem.horizon
        self.n_u, self.n_w = problem.n_u, problem.n_w
        self.U = [[problem.set_at(n, t) for n in sysm.inputs] for t in range(H)]
        self.W = [problem.set_at(n, t) for t in range(H) for n in sysm.disturbances]
        self.w_point = [single_value(s) for s in self.W]
        # gain coordinates of row (t, i): free disturbances before step t, Box input set
        self.gains: list[list[list[int]]] = []
        for t in range(H):
            rows = []
            for i in range(self.n_u):
                s = self.U[t][i]
                if isinstance(s, Choices) or single_value(s) is not None:
                    rows.append([])
                else:
                    rows.append([j for j in range(t * self.n_w) if self.w_point[j] is None])
            self.gains.append(rows)
        self.has_gains = any(g for rows in self.gains for g in rows)
        self._verifiers: dict[str, tuple] = {}
        # the fixed partition: the first ``depth`` splittable coordinates in time order
        self.splittable = [j for j in range((H - 1) * self.n_w)
                           if self.w_point[j] is None and isinstance(self.W[j], Box)]
        self.depth = depth
        self.split = self.splittable[:depth]
        self.split_index = {j: b for b, j in enumerate(self.split)}
        self.mid = {j: (self.W[j].lo + self.W[j].hi) / 2 for j in self.split}
        # nodes of step t: every prefix of bits of the split coordinates before step t
        self.seen_bits = [sum(1 for j in self.split if j < t * self.n_w) for t in range(H)]
        self.nodes = [list(itertools.product((0, 1), repeat=self.seen_bits[t]))
                      for t in range(H)]
        self.paths = list(itertools.product((0, 1), repeat=len(self.split)))

    def cell(self, node: tuple[int, ...], j: int) -> tuple[Fraction, Fraction]:
        """The closed range of ``w_j`` on the cell of ``node`` (a prefix or a path)."""
        s = self.W[j]
        b = self.split_index.get(j)
        if b is None or b >= len(node):
            return s.lo, s.hi
        return (self.mid[j], s.hi) if node[b] else (s.lo, self.mid[j])

    def path_of(self, w: Sequence[Fraction]) -> tuple[int, ...]:
        """The path a disturbance sequence takes: ``[lo, mid)`` is bit 0, ``[mid, hi]`` bit 1."""
        return tuple(int(w[j] >= self.mid[j]) for j in self.split)

    def node_at(self, path: tuple[int, ...], t: int) -> tuple[int, ...]:
        return path[:self.seen_bits[t]]

    # ------------------------------------------------------------ constants of the bound

    def max_abs_w(self, j: int) -> Fraction:
        s = self.W[j]
        return max(abs(s.lo), abs(s.hi))

    def lipschitz_theta(self, L_u: Fraction, affine: bool) -> Fraction:
        """``L_u (1 + M)``, ``M = max_k sum_{j in G_k} max |w_j|`` (module docstring)."""
        if not affine:
            return L_u
        M = max((sum((self.max_abs_w(j) for j in g), Fraction(0))
                 for rows in self.gains for g in rows), default=Fraction(0))
        return L_u * (1 + M)

    def packing_number(self, L_theta: Fraction, eps: Fraction, affine: bool) -> int:
        """Points pairwise ``R_min = eps / L_theta`` apart in theta's bounding box (every node
        of the tree; the open-loop stage has one node per step)."""
        if L_theta == 0:
            return 1
        R = eps / L_theta
        n = 1
        for t in range(self.H):
            for node in (self.nodes[t] if affine else [()]):
                for i in range(self.n_u):
                    s = self.U[t][i]
                    wu = s.hi - s.lo
                    g = self.gains[t][i] if affine else []
                    S_c = Fraction(0)
                    for j in g:
                        lo, hi = self.cell(node, j)
                        Bj = wu / (hi - lo)
                        S_c += Bj * abs((lo + hi) / 2)
                        n *= math.floor(2 * Bj / R) + 1
                    cells = math.floor((wu + 2 * S_c) / R) + 1
                    if isinstance(s, Choices):
                        cells = min(cells, len(s.values))
                    n *= cells
        return n

    # ------------------------------------------------------------ candidate query

    def candidate_solver(self, affine: bool, seed: int, optimize: bool):
        """theta's variables (per step, a dict node -> the node's ``v`` row / gain dicts) and
        a solver holding ``u(theta, w) in U for every w`` in each node's cell (an ``Optimize``
        when the candidate heuristic maximizes the margin)."""
        if optimize:
            s = z3.Optimize()
        else:
            s = z3.SolverFor("QF_LRA")
            s.set("random_seed", seed)
        v: list[dict[tuple, list[z3.ArithRef]]] = []
        K: list[dict[tuple, list[dict[int, z3.ArithRef]]]] = []
        for t in range(self.H):
            vt, Kt = {}, {}
            for node in self.nodes[t]:
                tag = "" if not node else "!p" + "".join(map(str, node))
                vrow = [z3.Real(f"v!{t}!{i}{tag}") for i in range(self.n_u)]
                rows = []
                for i in range(self.n_u):
                    us = self.U[t][i]
                    kv = {j: z3.Real(f"K!{t}!{i}!{j}{tag}") for j in self.gains[t][i]} \
                        if affine else {}
                    rows.append(kv)
                    if isinstance(us, Choices) or not kv:
                        s.add(*_in_set(vrow[i], us))
                        continue
                    mid: list[Num] = [vrow[i]]
                    spread: list[Num] = []
                    for j, kj in kv.items():
                        a = z3.Real(f"a!{t}!{i}!{j}{tag}")
                        s.add(a >= kj, a >= -kj)
                        lo, hi = self.cell(node, j)
                        mid.append(_mul((lo + hi) / 2, kj))
                        spread.append(_mul((hi - lo) / 2, a))
                    m, r = _sum(mid), _sum(spread)
                    s.add(m + r <= _q(us.hi), m - r >= _q(us.lo))
                vt[node], Kt[node] = vrow, rows
            v.append(vt)
            K.append(Kt)
        return s, v, K

    def u_of(self, v, K, w: Sequence[Num], path: tuple[int, ...]) -> list[list[Num]]:
        """``u_k = v_k + K_k . w_<k`` of the nodes on ``path``, for theta symbolic (w numbers)
        or numbers (w symbolic)."""
        out = []
        for t in range(self.H):
            node = self.node_at(path, t)
            row = []
            for i in range(self.n_u):
                parts: list[Num] = [v[t][node][i]]
                for j, kj in K[t][node][i].items():
                    if isinstance(kj, Fraction):
                        if kj:
                            parts.append(_mul(kj, w[j]))
                    else:
                        if isinstance(w[j], Fraction):
                            if w[j]:
                                parts.append(_mul(w[j], kj))
                        else:
                            parts.append(kj * w[j])
                row.append(_sum(parts))
            out.append(row)
        return out

    def open_loop(self, v, K) -> bool:
        """Is theta (numbers) an open-loop plan: every gain 0 and one ``v`` per step?"""
        gains = any(g for Kt in K for rows in Kt.values() for kv in rows for g in kv.values())
        return not gains and all(len({tuple(r) for r in vt.values()}) == 1 for vt in v)

    def tree(self, v, K) -> DecisionTree:
        """theta (numbers) as a :class:`~synth.trees.DecisionTree` of affine nodes: each node
        plays ``v + gain . w_seen`` (dense gain rows over ``w_0 .. w_{k-1}``) and branches on
        ``w_k`` into the closed halves of its split coordinates (lower half first; the other
        coordinates take their whole set)."""
        n_w = self.n_w

        def build(t: int, node: tuple[int, ...]) -> DecisionTree:
            gain = tuple(tuple(K[t][node][i].get(j, Fraction(0)) for j in range(t * n_w))
                         for i in range(self.n_u))
            branches = []
            if t < self.H - 1:
                coords = range(t * n_w, (t + 1) * n_w)
                here = [j for j in coords if j in self.split_index]
                for bits in itertools.product((0, 1), repeat=len(here)):
                    cell = dict(zip(here, bits, strict=True))
                    lo, hi = [], []
                    for j in coords:
                        if j in cell:
                            a, b = ((self.mid[j], self.W[j].hi) if cell[j] else
                                    (self.W[j].lo, self.mid[j]))
                        else:
                            a, b = self.W[j].lo, self.W[j].hi
                        lo.append(a)
                        hi.append(b)
                    branches.append(Branch(tuple(lo), tuple(hi), build(t + 1, node + bits)))
            return DecisionTree(tuple(v[t][node]), tuple(branches), gain)

        return build(0, ())

    def rows(self, flat: Sequence[Num]) -> list[list[Num]]:
        return [list(flat[t * self.n_w:(t + 1) * self.n_w]) for t in range(self.H)]

    # ------------------------------------------------------------ verifier

    def refute(self, v, K, budget: _Budget, batch: int = 1
               ) -> list[tuple[list[Fraction], tuple[int, ...]]]:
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
        from .exact import verify_affine, verify_affine_tree

        ms = budget.charge()
        tmo = None if ms is None else ms / 1000
        if self.depth == 0:
            vd = tuple(tuple(vt[()]) for vt in v)
            ok = verify_affine(self.problem, vd, _dense(self, K), timeout_s=tmo)
        else:
            ok = verify_affine_tree(self.problem, self.tree(v, K), timeout_s=tmo)
        if ok:
            return []
        out: list[tuple[list[Fraction], tuple[int, ...]]] = []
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
            else:
                x = z3.Real(f"w!{j}")
                ws = self.W[j]
                if vertices and isinstance(ws, Box) and j not in self.split_index:
                    s.add(z3.Or(x == _q(ws.lo), x == _q(ws.hi)))
                else:
                    s.add(*_in_set(x, ws))
                wv.append(x)
        uv = [[z3.Real(f"u!{t}!{i}") for i in range(self.n_u)] for t in range(self.H)]
        s.add(z3.Not(holds(self.problem.formula, _trace(self.problem, uv, self.rows(wv)))))
        self._verifiers[key] = (s, uv, wv)
        return s, uv, wv

    def _refute(self, v, K, budget: _Budget, vertices: bool, batch: int,
                path: tuple[int, ...] = ()) -> list[list[Fraction]]:
        s, uv, wv = self._verifier(vertices)
        s.push()
        out: list[list[Fraction]] = []
        try:
            eqs = []
            for row, law in zip(uv, self.u_of(v, K, wv, path), strict=True):
                for x, e in zip(row, law, strict=True):
                    e = _q(e) if isinstance(e, Fraction) else e
                    eqs.append(z3.BoolRef(_core.Z3_mk_eq(x.ctx.ref(), x.as_ast(), e.as_ast()),
                                          x.ctx))
            for j in self.split:
                lo, hi = self.cell(path, j)
                x = wv[j]
                if vertices:
                    eqs.append(z3.Or(x == _q(lo), x == _q(hi)))
                else:
                    eqs += [x >= _q(lo), x <= _q(hi)]
            s.add(_bool(eqs, True))
            while len(out) < batch:
                ms = budget.charge()
                s.set("timeout", ms if ms is not None else 4294967295)
                r = s.check()
                if r == z3.unknown:
                    raise SolverTimeout.from_z3(f"affine verifier: {s.reason_unknown()}",
                                                s.reason_unknown())
                if r == z3.unsat:
                    break
                m = s.model()
                w = [x if isinstance(x, Fraction) else _value(m, x) for x in wv]
                out.append(w)
                free = [x != _q(val) for x, val in zip(wv, w, strict=True)
                        if not isinstance(x, Fraction)]
                if not free:
                    break
                s.add(_bool(free, False))
            return out
        finally:
            s.pop()


def _pred_ge(p: Pred, tr: dict, t: int, m, k: int, memo: dict) -> z3.BoolRef:
    """``k (S + c0) >= m`` for the predicate ``S + c0 = sum c_i s_i(t) - const`` (``S`` its
    symbolic part) and ``k = +-1``: for a number ``m``, ``S >= m - c0`` (``k = 1``) or ``S <=
    -m - c0``; for a variable, ``S - m >= -c0`` or ``S + m <= -c0``."""
    terms: list[z3.ArithRef] = []
    c0 = -p.const
    for n, c in p.terms:
        x = tr[n][t]
        if isinstance(x, Fraction):
            c0 += c * x
        else:
            terms.append(_mul(c, x))
    if isinstance(m, Fraction):
        if not terms:
            return z3.BoolVal(k * c0 >= m)
        rhs = k * m - c0
    else:
        if k > 0:
            neg = memo.get("neg-margin")
            if neg is None:
                neg = memo["neg-margin"] = z3.ArithRef(
                    _core.Z3_mk_unary_minus(m.ctx.ref(), m.as_ast()), m.ctx)
            terms.append(neg)
        else:
            terms.append(m)
        rhs = -c0
    lhs = terms[0] if len(terms) == 1 else _mk(_core.Z3_mk_add, terms)
    mk = _core.Z3_mk_ge if k > 0 else _core.Z3_mk_le
    return z3.BoolRef(mk(lhs.ctx.ref(), lhs.as_ast(), _q(rhs).as_ast()), lhs.ctx)


class _Budget:
    def __init__(self, seconds: float | None, max_calls: int | None):
        self.t0 = time.perf_counter()
        self.seconds, self.max_calls = seconds, max_calls
        self.calls = 0

    def ms(self) -> int | None:
        if self.seconds is None:
            return None
        left = self.seconds - (time.perf_counter() - self.t0)
        if left <= 0:
            raise SolverTimeout(f"time budget of {self.seconds} s used up")
        return max(1, math.ceil(left * 1000))

    def charge(self) -> int | None:
        if self.max_calls is not None and self.calls >= self.max_calls:
            raise SolverTimeout(f"oracle-call limit {self.max_calls} reached", stop="calls")
        self.calls += 1
        return self.ms()


def _ge(phi: Formula, tr: dict, t: int, m: z3.ArithRef | Fraction, sense: int,
        memo: dict) -> z3.BoolRef:
    """``sense * rho(phi, t) >= m`` for a Z3 variable or a number ``m`` (the guards of the
    candidate query; ``tests/test_affine.py`` checks them against :func:`synth.smt.at_least`
    and the numeric robustness). min/max commute with thresholds, negation flips ``sense``;
    a predicate ``k (S + c0) >= m`` (``S`` its symbolic terms) becomes one comparison of
    ``S`` (plus ``-+m`` for a variable ``m``) with a constant."""
    key = (id(phi), t, sense)
    hit = memo.get(key)
    if hit is not None:
        return hit[1]

    def rec(f, k, sg=sense):
        return _ge(f, tr, k, m, sg, memo)

    def both(xs, conj):
        return _bool(list(xs), conj)

    if isinstance(phi, BoolConst):
        out = z3.BoolVal(phi.value == (sense > 0))
    elif isinstance(phi, Pred):
        out = _pred_ge(phi, tr, t, m, sense * phi.sign, memo)
    elif isinstance(phi, Not):
        out = rec(phi.arg, t, -sense)
    elif isinstance(phi, (And, Or)):
        out = both((rec(c, t) for c in phi.args), isinstance(phi, And) == (sense > 0))
    elif isinstance(phi, Implies):
        out = both([rec(phi.lhs, t, -sense), rec(phi.rhs, t)], sense < 0)
    elif isinstance(phi, (Always, Eventually)):
        out = both((rec(phi.arg, k) for k in range(t + phi.a, t + phi.b + 1)),
                   isinstance(phi, Always) == (sense > 0))
    elif isinstance(phi, Until):
        opts = [both([rec(phi.rhs, k)] + [rec(phi.lhs, j) for j in range(t, k)], sense > 0)
                for k in range(t + phi.a, t + phi.b + 1)]
        out = both(opts, sense < 0)
    else:
        raise InputError(f"unknown formula node {type(phi).__name__}")
    memo[key] = (phi, out)
    return out


def _check_args(problem, eps, timeout_s, max_calls) -> Fraction:
    if not isinstance(problem, Problem):
        raise InputError(f"problem must be a synth.Problem, got {type(problem).__name__}")
    if eps is None:
        eps = problem.eps if problem.eps is not None else Fraction(1, 10)
    eps_f = to_fraction(eps)
    if eps_f <= 0:
        raise InputError(f"eps must be > 0, got {eps}")
    if timeout_s is not None and (isinstance(timeout_s, bool) or not isinstance(
            timeout_s, (int, float)) or not math.isfinite(timeout_s) or timeout_s <= 0):
        raise InputError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
    if max_calls is not None and (isinstance(max_calls, bool) or not isinstance(max_calls, int)
                                  or max_calls < 1):
        raise InputError(f"max_calls must be an integer >= 1, got {max_calls!r}")
    return eps_f


_EXTREMES = True
_STEPS = True


def _initial_counterexamples(game: _Game, seed: int) -> list[list[Fraction]]:
    """The counterexamples the search starts from (no oracle call): a seeded random point of
    ``W`` (each coordinate at lo, mid or hi; a random choice of a finite set), with
    ``_EXTREMES`` the two corners with every coordinate at lo and at hi, with ``_STEPS`` the
    ``2 H`` one-step impulses (a corner with step ``t``'s disturbances at the other bound).
    Any points of ``W`` keep the guarantees: their guards hold for every winning theta."""
    rng = np.random.default_rng(seed)
    out = []
    for s, p in zip(game.W, game.w_point, strict=True):
        if p is not None:
            out.append(p)
        elif isinstance(s, Choices):
            out.append(s.values[int(rng.integers(len(s.values)))])
        else:
            out.append([s.lo, (s.lo + s.hi) / 2, s.hi][int(rng.integers(3))])
    first = [out]
    if _EXTREMES:
        for side in ("lo", "hi"):
            corner = [p if p is not None else getattr(s, side)
                      for s, p in zip(game.W, game.w_point, strict=True)]
            if corner not in first:
                first.append(corner)
    if _STEPS:
        n_w = game.n_w
        for t in range(game.H):
            for side, other in (("lo", "hi"), ("hi", "lo")):
                w = [p if p is not None else getattr(s, other if j // n_w == t else side)
                     for j, (s, p) in enumerate(zip(game.W, game.w_point, strict=True))]
                if w not in first:
                    first.append(w)
    return first


# --------------------------------------------------------------------------- search


MAX_DEPTH = 6  # at most 2**6 = 64 paths: the verifier and the tree grow as 2**depth


def solve_affine(problem: Problem, eps=None, *, timeout_s: float | None = None,
                 max_calls: int | None = None, seed: int = 0,
                 candidate: str = "probe", batch: int = 1,
                 open_loop_stage: bool = True) -> AffineStrategy:
    """Synthesize an affine causal strategy ``u_k = v_k + K_k . w_<k`` for ``problem`` with
    eps-complete CEGIS in theta-space (Alg. 2 with Alg. 3's boxes; see the module docstring
    for the Lipschitz bound ``L_theta``, the packing number and what is guaranteed). The
    depth-0 case of :func:`solve_affine_tree` (one shared loop).

    Two stages share one solver and their counterexamples: the affine class ("dominant" if
    the winner's gains are all 0), then, for a winner with a gain, open loop (``K = 0``: a
    plan found there makes the verdict "dominant", none makes it "reactive"). "none" means no
    affine causal strategy has worst-case robustness ``>= eps`` (eps-completeness relative to
    the affine class, Lemma 2). "unknown": ``timeout_s`` (whole call) or ``max_calls``
    (oracle calls) ran out. The returned strategy passed :func:`synth.exact.verify_affine`;
    ``seed`` picks the first counterexample and Z3's seed. ``candidate`` ("probe", "margin",
    "any") and ``batch`` (vertex counterexamples per round) are the heuristics of the module
    docstring; none of them changes what is guaranteed. ``open_loop_stage=False`` skips the
    second stage (a caller that only needs a winning strategy, such as the receding-horizon
    loop, whose open-loop tier has its own solver): a winner with a gain is then "reactive"
    with ``open_loop_excluded`` None (not asked).
    """
    return _solve(problem, eps, 0, timeout_s, max_calls, seed, candidate, batch,
                  open_loop_stage)


def solve_affine_tree(problem: Problem, depth: int = 1, eps=None, *,
                      timeout_s: float | None = None, max_calls: int | None = None,
                      seed: int = 0, candidate: str = "probe", batch: int = 1,
                      open_loop_stage: bool = True) -> AffineStrategy:
    """Synthesize a tree of affine nodes of ``depth`` bisection levels (the class ``T_d`` of
    the module docstring) with the same eps-complete CEGIS in theta-space (Alg. 2 with Alg.
    3's boxes, Lemma 1/2, Thm. 1): theta is every node's ``(v, gain)``.

    The partition is fixed: the first ``depth`` free interval disturbance coordinates in
    time order (of steps ``0 .. H-2``: ``w_{H-1}`` is read by no input) are split at their
    midpoints. ``depth = 0`` is :func:`solve_affine`'s class (and its result, with ``v`` and
    ``K``). The result's ``tree`` is the strategy (a :class:`~synth.trees.DecisionTree`
    with ``gain`` on its nodes); it passed :func:`synth.exact.verify_affine_tree`. Verdicts:
    "dominant" (an open-loop plan: one ``v`` per step, no gain; ``v``/``K`` are set too),
    "reactive", "none" (no tree of ``T_d`` has worst-case robustness ``>= eps``), "unknown".

    Raises InputError for a depth that is not an integer in ``0 .. min(MAX_DEPTH, n)``,
    ``n`` the number of splittable coordinates of ``problem``. ``open_loop_stage`` as in
    :func:`solve_affine`.
    """
    return _solve(problem, eps, depth, timeout_s, max_calls, seed, candidate, batch,
                  open_loop_stage)


def check_depth(depth) -> int:
    """``depth`` checked against ``MAX_DEPTH``; InputError says what is wrong and what is
    expected (the problem's own cap, its number of splittable coordinates, is checked when
    the game is built)."""
    if isinstance(depth, bool) or not isinstance(depth, int):
        raise InputError(f"depth must be an integer in 0..{MAX_DEPTH} (bisection levels), got "
                         f"{depth!r}")
    if depth < 0:
        raise InputError(f"depth must be >= 0 (0: one affine node per step), got {depth}")
    if depth > MAX_DEPTH:
        raise InputError(f"depth {depth} is too large: at most {MAX_DEPTH} bisection levels "
                         f"(2**{MAX_DEPTH} = {2 ** MAX_DEPTH} paths) are supported")
    return depth


@dataclass(frozen=True, kw_only=True)
class AffineOptions:
    """The tuning of ``synth.solve(game="affine")`` (:func:`solve_affine_game`).

    depth : int
        Bisection levels of the tree of affine nodes, ``0 .. MAX_DEPTH`` (0: the affine causal
        strategies of :func:`solve_affine`); also at most the problem's splittable
        coordinates (checked by the solve).
    candidate : {"probe", "margin", "any"}
        The candidate heuristic (module docstring); none changes what is guaranteed.
    batch : int
        Vertex counterexamples per round (>= 1).
    max_calls : int, optional
        Oracle-call budget (verdict "unknown" when it runs out).
    """

    depth: int = 0
    candidate: str = "probe"
    batch: int = 1
    max_calls: int | None = None

    def __post_init__(self) -> None:
        check_depth(self.depth)
        if self.candidate not in ("margin", "probe", "any"):
            raise InputError(f"candidate must be 'margin', 'probe' or 'any', got "
                             f"{self.candidate!r}")
        if isinstance(self.batch, bool) or not isinstance(self.batch, int) or self.batch < 1:
            raise InputError(f"batch must be an integer >= 1, got {self.batch!r}")
        if self.max_calls is not None and (isinstance(self.max_calls, bool) or not isinstance(
                self.max_calls, int) or self.max_calls < 1):
            raise InputError(f"max_calls must be an integer >= 1, got {self.max_calls!r}")


def solve_affine_game(problem: Problem, eps=None, *, timeout_s: float | None = None,
                      options: AffineOptions | None = None, seed: int = 0) -> SynthResult:
    """``synth.solve(problem, game="affine", options=AffineOptions(depth=d))``:
    :func:`solve_affine_tree` as a :class:`~synth.results.SynthResult` like the other games.

    ``tree`` is the strategy (a :class:`~synth.trees.DecisionTree` whose nodes carry
    ``gain``; a chain for "dominant", when ``controls_exact``/``controls`` hold the plan),
    checked exactly by :func:`synth.exact.verify_affine_tree` (Thm. "Soundness"); "none" is
    eps-complete relative to the class ``T_d`` (Lemma 2, Thm. "eps-Completeness"; module
    docstring); ``oracle_call_bound`` is Thm. 1's bound for this class; ``lipschitz`` is
    ``L_theta``. ``counterexamples`` are the refuting disturbance sequences found (``H x
    n_w`` arrays).
    """
    from .exact import verify

    options = AffineOptions() if options is None else options
    if not isinstance(options, AffineOptions):
        raise InputTypeError(f"game 'affine' takes options of type AffineOptions, got "
                             f"{type(options).__name__}")
    r = solve_affine_tree(problem, options.depth, eps, timeout_s=timeout_s,
                          max_calls=options.max_calls, seed=seed,
                          candidate=options.candidate, batch=options.batch)
    H, n_w = r.horizon, r.n_w
    out = SynthResult(verdict=Verdict(r.verdict), method="affine-cegis", game="affine",
                      iterations=r.iterations, oracle_calls=r.oracle_calls,
                      seconds=r.seconds, oracle_call_bound=r.oracle_call_bound,
                      eps=float(r.eps), reason=r.reason, tree=r.tree,
                      lipschitz=None if r.lipschitz_theta is None else float(r.lipschitz_theta))
    out.counterexamples = [np.array([[float(x) for x in w[t * n_w:(t + 1) * n_w]]
                                     for t in range(H)], float).reshape(H, n_w)
                           for w in r.counterexamples]
    if r.verdict == "dominant" and r.v is not None:
        out.controls_exact = r.v
        out.controls = np.array([[float(x) for x in row] for row in r.v],
                                float).reshape(H, r.n_u)
        if all(Fraction(float(x)) == x for row in r.v for x in row):
            out.float_certified = True
        else:
            try:
                out.float_certified = verify(problem, out.controls, timeout_s=timeout_s)
            except SolverTimeout:
                out.float_certified = None
    return out


def _solve(problem: Problem, eps, depth: int, timeout_s, max_calls, seed: int,
           candidate: str, batch: int, open_loop_stage: bool = True) -> AffineStrategy:
    eps = _check_args(problem, eps, timeout_s, max_calls)
    if candidate not in ("margin", "probe", "any"):
        raise InputError(f"candidate must be 'margin', 'probe' or 'any', got {candidate!r}")
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise InputError(f"batch must be an integer >= 1, got {batch!r}")
    check_depth(depth)
    game = _Game(problem, depth)
    if depth > len(game.splittable):
        raise InputError(f"depth {depth} is too large for this problem: it has "
                         f"{len(game.splittable)} splittable disturbance coordinate(s) (free "
                         f"intervals at steps 0..H-2, H = {game.H}); expected depth <= "
                         f"{len(game.splittable)}")
    budget = _Budget(timeout_s, max_calls)
    H, n_w = game.H, game.n_w
    res = AffineStrategy("unknown", eps, H, game.n_u, n_w,
                         w_lo=tuple(tuple(s.lo for s in game.W[t * n_w:(t + 1) * n_w])
                                    for t in range(H)),
                         w_hi=tuple(tuple(s.hi for s in game.W[t * n_w:(t + 1) * n_w])
                                    for t in range(H)), depth=depth)
    L_u = problem.lipschitz.L_u_exact
    res.lipschitz_u = L_u
    reacts = game.has_gains or depth > 0
    stages = [True, False] if reacts else [False]
    P = _PROBES if candidate == "probe" else 0
    n_paths = len(game.paths)
    per_round = 2 + P + max(batch + n_paths, 2 * n_paths)
    L_by = {a: game.lipschitz_theta(L_u, a) for a in stages}
    N_by = {a: game.packing_number(L_by[a], eps, a) for a in stages}
    res.lipschitz_theta = L_by[stages[0]]
    res.packing_number = N_by[stages[0]]
    res.oracle_call_bound = sum(per_round * N_by[a] + 1 for a in stages)
    counter = [(w, game.path_of(w)) for w in _initial_counterexamples(game, seed)]
    n_first = len(counter)
    found = None
    res.verdict = ""
    search = _Search(game, eps, seed, candidate)
    try:
        found = _cegis(search, not stages[0], counter, budget, res, batch)
    except SolverTimeout as exc:
        res.verdict, res.reason, res.stop = "unknown", f"budget: {exc}", Stop(exc.stop)
    if found is not None and not game.open_loop(*found) and open_loop_stage:
        # Is reaction needed? The open-loop stage, seeded with every counterexample so far
        # (usually unsat at once); a plan it finds replaces the reactive strategy.
        try:
            plan = _cegis(search, True, counter, budget, res, batch)
            res.open_loop_excluded = plan is None
            if plan is not None:
                found = plan
        except SolverTimeout:
            res.open_loop_excluded = None
    res.oracle_calls = budget.calls
    res.counterexamples = [tuple(w) for w, _ in counter[n_first:]]
    res.seconds = time.perf_counter() - budget.t0
    if res.verdict == "unknown":
        return res
    what = ("affine causal strategy" if depth == 0 else
            f"tree of affine nodes of depth {depth} (splits at the midpoints of "
            f"{', '.join(_coord_name(problem, j) for j in game.split)})")
    if found is None:
        res.verdict = "none"
        cls = what if reacts else ("open-loop plan (no gain coordinates: every "
                                   "disturbance before the last input is fixed)")
        res.reason = (f"the candidate query is unsat after {len(counter)} counterexample(s): no "
                      f"{cls} has worst-case robustness >= eps = {eps} (Lemma 2)")
        return res
    v, K = found
    res.tree = game.tree(v, K)
    res.verified = True  # the last round's proof is synth.exact's check (_Game.refute)
    plan = game.open_loop(v, K)
    if plan or depth == 0:
        first = [next(iter(vt)) for vt in v]
        res.v = tuple(tuple(vt[n]) for vt, n in zip(v, first, strict=True))
        res.K = _dense(game, [{(): Kt[n]} for Kt, n in zip(K, first, strict=True)])
    res.verdict = "dominant" if plan else "reactive"
    if plan:
        res.tree = res.chain()
        if depth > 0:
            # the chain plays the verified tree's function; it is returned, so check it too
            from .exact import verify_affine_tree

            if not verify_affine_tree(problem, res.tree):
                raise InternalError(f"solve_affine_tree: the open-loop plan {res.v} passed as "
                                    f"a tree but fails as a chain (a bug)")
        res.reason = "an open-loop plan wins (K = 0)"
    elif res.open_loop_excluded:
        res.reason = (f"no open-loop plan has worst-case robustness >= eps; a reactive {what} "
                      f"wins")
    elif not open_loop_stage:
        res.reason = f"a reactive {what} wins (open-loop plans not asked: open_loop_stage=False)"
    else:
        res.reason = (f"a reactive {what} wins; the budget ran out before open-loop plans of "
                      f"margin eps were excluded")
    return res


def _coord_name(problem: Problem, j: int) -> str:
    n_w = problem.n_w
    return f"{problem.system.disturbances[j % n_w]}_{j // n_w}"


def _dense(game: _Game, K) -> tuple[tuple[tuple[Fraction, ...], ...], ...]:
    """The gain dicts of the root path's nodes as H matrices of shape (n_u, k n_w)."""
    return tuple(tuple(tuple(K[t][()][i].get(j, Fraction(0)) for j in range(t * game.n_w))
                       for i in range(game.n_u)) for t in range(game.H))


_MARGIN_CAP = Fraction(10**6)


class _Search:
    """The candidate solver of one solve, shared by both stages: theta's variables (every
    node's ``v`` and gains), ``u in U for every w`` of each node's cell, and one guard per
    counterexample (each encoded once, on the path it refuted). The open-loop stage asks the
    same solver under the assumption "every gain 0 and one ``v`` per step", so its guards
    are the first stage's."""

    def __init__(self, game: _Game, eps: Fraction, seed: int, candidate: str):
        self.game, self.eps, self.candidate = game, eps, candidate
        optimize = candidate == "margin"
        self.cand, self.v, self.K = game.candidate_solver(True, seed, optimize)
        self.margin = None
        if candidate in ("margin", "probe"):
            self.margin = z3.Real("margin!")
            self.cand.add(self.margin >= _q(eps), self.margin <= _q(_MARGIN_CAP))
            if optimize:
                self.cand.maximize(self.margin)
        zero = [k == 0 for Kt in self.K for rows in Kt.values() for kv in rows
                for k in kv.values()]
        for vt in self.v:
            rows = list(vt.values())
            zero += [x == y for r in rows[1:] for x, y in zip(rows[0], r, strict=True)]
        self.open_loop = z3.Bool("open-loop!")
        if zero:
            self.cand.add(z3.Implies(self.open_loop, z3.And(zero)))
        self.encoded = 0
        self.memo: dict = {}  # only "neg-margin" is shared across guards

    def encode(self, counter: list[tuple[list[Fraction], tuple[int, ...]]]) -> None:
        game, problem = self.game, self.game.problem
        for w, path in counter[self.encoded:]:
            tr = _trace(problem, game.u_of(self.v, self.K, w, path), game.rows(w))
            # with a margin variable (>= eps) the guard rho >= eps is implied
            m = self.margin if self.margin is not None else self.eps
            memo = {k: v for k, v in self.memo.items()}  # a fresh memo per trace
            self.cand.add(_ge(problem.formula, tr, 0, m, 1, memo))
            if "neg-margin" in memo:
                self.memo["neg-margin"] = memo["neg-margin"]
        self.encoded = len(counter)


def _cegis(search: _Search, open_loop: bool, counter: list, budget: _Budget,
           res: AffineStrategy, batch: int):
    """Alg. 2 in theta-space for one stage (``open_loop``: gains fixed at 0, one ``v`` per
    step); appends the counterexamples it finds (with their paths) to ``counter`` (shared
    with the other stage) and returns ``(v, K)`` exact (per step, dicts keyed by node), or
    None when the candidate query is unsat."""
    game, cand = search.game, search.cand
    assume = [search.open_loop] if open_loop else []
    while True:
        search.encode(counter)
        if _cand_check(cand, budget, *assume) == z3.unsat:
            return None
        m = cand.model()
        if search.candidate == "probe" and res.iterations >= _PROBE_FROM:
            # only once the search needs several rounds (the first candidates often win
            # outright: probing them would be wasted)
            m = _probe(cand, search.margin, m, budget, assume)
        v_val = [{n: [_value(m, x) for x in row] for n, row in vt.items()} for vt in search.v]
        K_val = [{n: [{j: Fraction(0) if open_loop else _value(m, x) for j, x in kv.items()}
                      for kv in rows] for n, rows in Kt.items()} for Kt in search.K]
        res.iterations += 1
        ws = game.refute(v_val, K_val, budget, batch)
        if not ws:
            return v_val, K_val
        counter.extend(ws)


def _cand_check(cand, budget: _Budget, *assumptions):
    ms = budget.charge()
    cand.set("timeout", ms if ms is not None else 4294967295)
    r = cand.check(*assumptions)
    if r == z3.unknown:
        raise SolverTimeout.from_z3(f"candidate query: {cand.reason_unknown()}",
                                    cand.reason_unknown())
    return r


_PROBES = 2
_PROBE_FROM = 2  # probing starts at this round (0-based)


def _probe(cand, margin, model, budget: _Budget, assume: list):
    """Raise the candidate's margin with at most ``_PROBES`` more queries (doubling, then
    bisection on sat/unsat): a cheap stand-in for maximizing it (the incremental solver is
    ~10x faster per query than Z3's Optimize here). Any model returned satisfies the
    candidate query, so the packing argument is unchanged."""
    lo = _value(model, margin)
    hi = None
    for n in range(_PROBES):
        t = lo * 2 if hi is None else (lo + hi) / 2
        b = z3.Bool(f"probe!{budget.calls}!{n}")
        cand.add(z3.Implies(b, margin >= _q(t)))
        if _cand_check(cand, budget, b, *assume) == z3.sat:
            model, lo = cand.model(), max(t, _value(cand.model(), margin))
        else:
            hi = t
    return model


# --------------------------------------------------------------------------- baseline


def nested_query(problem: Problem, eps=None, timeout_s: float | None = None) -> bool | None:
    """Z3's nested-quantifier yes/no query ``exists u_0 forall w_0 exists u_1 forall w_1 ...
    rho(phi) >= eps`` in one formula (``eps = 0``: the Boolean ``phi``): True iff a causal
    strategy (any, not only affine) wins with margin ``eps``, the paper's Sec. 4 question
    asked directly of Z3; no strategy comes back. None when Z3 gives up or ``timeout_s``
    runs out. ``eps=None`` takes the problem's eps (else 1/10)."""
    if eps is None:
        eps = problem.eps if problem.eps is not None else Fraction(1, 10)
    eps = to_fraction(eps)
    if eps < 0:
        raise InputError(f"eps must be >= 0, got {eps}")
    game = _Game(problem)
    H, n_u, n_w = game.H, game.n_u, game.n_w
    u: list[list[Num]] = []
    udom: list[list[z3.BoolRef]] = []
    for t in range(H):
        row, dom = [], []
        for i in range(n_u):
            p = single_value(game.U[t][i])
            if p is not None:
                row.append(p)
            else:
                x = z3.Real(f"nu!{t}!{i}")
                row.append(x)
                dom += _in_set(x, game.U[t][i])
        u.append(row)
        udom.append(dom)
    w: list[Num] = []
    for j, p in enumerate(game.w_point):
        w.append(p if p is not None else z3.Real(f"nw!{j}"))
    tr = _trace(problem, u, game.rows(w))
    body = holds(problem.formula, tr) if eps == 0 else at_least(problem.formula, tr, eps)
    for t in reversed(range(H)):
        wv = [x for x in w[t * n_w:(t + 1) * n_w] if not isinstance(x, Fraction)]
        if wv:
            wdom = [c for j in range(t * n_w, (t + 1) * n_w) if game.w_point[j] is None
                    for c in _in_set(w[j], game.W[j])]
            body = z3.ForAll(wv, z3.Implies(z3.And(wdom), body))
        uv = [x for x in u[t] if not isinstance(x, Fraction)]
        if uv and t > 0:
            body = z3.Exists(uv, z3.And(*udom[t], body))
        elif t == 0:
            body = z3.And(*udom[0], body) if udom[0] else body
    s = z3.Solver()
    if timeout_s is not None:
        s.set("timeout", max(1, math.ceil(timeout_s * 1000)))
    s.add(body)
    r = s.check()
    return None if r == z3.unknown else r == z3.sat
