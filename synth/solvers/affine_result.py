"""What the affine solvers return: :class:`AffineStrategy`, a
:class:`~synth.results.SynthResult` with the strategy's exact fields (``v``, ``K``, the tree of
affine nodes) and the constants of its bounds (Lemma 1, Thm. 1)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from fractions import Fraction
from typing import Any

import numpy as np

from ..errors import InputError
from ..exact import exact_value
from ..results import SynthResult, Verdict
from ..trees import Branch, DecisionTree, json_num


@dataclass
class AffineStrategy(SynthResult):
    """The outcome of :func:`synth.solvers.affine.solve_affine` (and ``solve_affine_tree``).

    ``v[k]`` (n_u exact Fractions) and ``K[k]`` (n_u rows of ``k * n_w`` Fractions) define
    ``u_k = v_k + K_k . (w_0 .. w_{k-1})`` when ``verdict`` is "dominant" or "reactive" at depth
    0 (else ``None``; a tree of depth > 0 is ``tree``); ``verified`` says the exact check
    (:func:`synth.exact.verify_affine`, :func:`synth.exact.verify_affine_tree`) passed.
    ``lipschitz_theta`` is ``L_theta = L_u (1 + M)`` (``lipschitz`` as a float),
    ``packing_number`` the ``N`` of the affine stage and ``oracle_call_bound`` the bound on
    ``oracle_calls`` (Thm. 1). ``eps_exact`` is the margin exactly (``eps`` its float);
    ``counterexamples_exact`` the refuting disturbance sequences found, flat in time order
    (``counterexamples`` the same as ``H x n_w`` float arrays). For a "dominant" verdict
    ``controls_exact``/``controls`` hold the plan ``v``.
    """

    verdict: Verdict = Verdict.UNKNOWN
    method: str = "affine-cegis"
    game: str = "affine"
    eps_exact: Fraction = Fraction(0)
    horizon: int = 0
    n_u: int = 0
    n_w: int = 0
    depth: int = 0
    v: tuple[tuple[Fraction, ...], ...] | None = None
    K: tuple[tuple[tuple[Fraction, ...], ...], ...] | None = None
    verified: bool = False
    lipschitz_u: Fraction | None = None
    lipschitz_theta: Fraction | None = None
    packing_number: int | None = None
    counterexamples_exact: list[tuple[Fraction, ...]] = field(default_factory=list)
    open_loop_excluded: bool | None = None
    w_lo: tuple[tuple[Fraction, ...], ...] = ()
    w_hi: tuple[tuple[Fraction, ...], ...] = ()

    def __post_init__(self) -> None:
        self.verdict = Verdict(self.verdict)
        if self.eps is None:
            self.eps = float(self.eps_exact)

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

    def add_counterexamples(self, ws: Sequence[Sequence[Fraction]]) -> None:
        """Record refuting disturbance sequences (flat, time-major), exactly and as floats."""
        H, n_w = self.horizon, self.n_w
        for w in ws:
            self.counterexamples_exact.append(tuple(w))
            self.counterexamples.append(np.array([float(x) for x in w], float).reshape(H, n_w))

    def set_plan(self, v: tuple[tuple[Fraction, ...], ...]) -> None:
        """An open-loop plan won: ``controls_exact`` and ``controls`` hold it."""
        self.controls_exact = v
        self.controls = np.array([[float(x) for x in row] for row in v],
                                 float).reshape(self.horizon, self.n_u)

    def policy(self, w_seen: Any, step: int | None = None) -> tuple[Fraction, ...]:
        """``u_k`` for the disturbances seen so far: ``k`` rows of ``n_w`` values (or their
        ``k * n_w`` values flattened in time order); ``k = 0`` for the first move (a system
        without disturbances needs ``step = k``). Exact: floats are taken at their binary
        value."""
        if not self.found:
            raise InputError(f"verdict {str(self.verdict)!r}: there is no strategy to play")
        w = [exact_value(x) for x in _flat(w_seen)]
        k = self._step_of(len(w), step)
        if self.v is None or self.K is None:  # a tree of affine nodes
            return self.tree.policy([w[t * self.n_w:(t + 1) * self.n_w] for t in range(k)])
        return tuple(self.v[k][i] + sum((g * x for g, x in zip(self.K[k][i], w, strict=True)),
                                        Fraction(0)) for i in range(self.n_u))

    def _step_of(self, n_values: int, step: int | None) -> int:
        """The step ``k`` of a move after ``n_values`` disturbance values, checked."""
        if (self.n_w and n_values % self.n_w) or (not self.n_w and n_values):
            raise InputError(f"w_seen must hold k rows of n_w = {self.n_w} values, got "
                             f"{n_values} values")
        k = n_values // self.n_w if self.n_w else (step or 0)
        if step is not None and step != k:
            raise InputError(f"step {step} does not match the {k} steps of w_seen")
        if k >= self.horizon:
            raise InputError(f"w_seen has {k} steps but the strategy has moves for steps "
                             f"0..{self.horizon - 1} only")
        return k

    def to_json(self) -> dict:
        """The issue's tree format (:meth:`synth.trees.DecisionTree.to_json`): a node is
        ``{"u": v, "gain": rows, "branches": [{"lo": .., "hi": .., "child": node}]}`` and
        plays ``u + gain . w_seen`` (one gain row per input, one coefficient per value of
        ``w_0 .. w_{k-1}`` flattened in time order); nodes at the last step have no branches.
        At depth 0 it is a chain (one branch per node, the whole of ``W_k``). Numbers are
        ints, exact floats, or ``"n/d"`` strings. The verdict and statistics ride along at
        the top (``"verdict"``, ``"tree"``: ``None`` without a strategy; ``"objective"``: the
        strategy's exact nominal cost as a rational string, ``None`` without an objective).
        :meth:`result` gives the :class:`~synth.results.SynthResult` view (its ``to_json`` keys)."""
        tree = None
        if self.tree is not None:
            tree = self.tree.to_json()
        elif self.v is not None and self.K is not None:
            tree = self.chain().to_json()
        return {"verdict": str(self.verdict), "eps": json_num(self.eps_exact),
                "verified": self.verified, "depth": self.depth, "tree": tree,
                "iterations": self.iterations, "oracle_calls": self.oracle_calls,
                "oracle_call_bound": json_bound(self.oracle_call_bound),
                "seconds": self.seconds, "reason": self.reason,
                "objective": None if self.objective is None else str(self.objective)}

    def result(self) -> SynthResult:
        """This outcome as a plain :class:`~synth.results.SynthResult` (what
        ``synth.solve(game="affine")`` returns and ``rhsim solve --json`` prints)."""
        return SynthResult(**{f.name: getattr(self, f.name) for f in fields(SynthResult)})

    def chain(self) -> DecisionTree:
        """``(v, K)`` as a chain of affine nodes (one branch per node, cell ``W_k``)."""
        if self.v is None or self.K is None:
            raise InputError(f"verdict {str(self.verdict)!r}: there is no (v, K) to build a "
                             f"chain of")
        node = None
        for k in reversed(range(self.horizon)):
            br = () if node is None else (Branch(self.w_lo[k], self.w_hi[k], node),)
            node = DecisionTree(self.v[k], br, self.K[k])
        return node


def _flat(w_seen: Any) -> list:
    """``w_seen`` (rows of values, or values) as one flat list."""
    flat = []
    for x in (w_seen if w_seen is not None else []):
        if isinstance(x, (Sequence, np.ndarray)) and not isinstance(x, (str, bytes)):
            flat.extend(x)
        else:
            flat.append(x)
    return flat


def json_bound(bound: int | None):
    """An int below 10**15, a float above (rounded; the bound stays a bound only as an order
    of magnitude), or the text ``"1e+N"`` beyond the float range."""
    if bound is None or bound < 10**15:
        return bound
    if bound < 10**300:
        return float(bound)
    return f"1e+{len(str(bound)) - 1}"
