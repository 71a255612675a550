"""An exact, independent check of a control sequence: :func:`verify` and :func:`satisfiable`.

What it guarantees
------------------
``verify(problem, controls)`` is True iff ``controls`` lies in the input sets at every step
(``Problem.set_at``, so ``step_bounds`` count) and, for *every* disturbance sequence ``w`` in
``W^H`` (per-step sets, ``step_bounds`` included; a :class:`~synth.systems.Choices` set is the
finite set it lists), the run from ``x0`` satisfies ``problem.formula`` at ``t = 0`` in the
Boolean semantics. That is the paper's "dominant" (``phi`` holds for every ``w`` in ``W``), and
the paper's Thm. "Soundness" -- a controller that is returned wins -- rests on this check.
``satisfiable(problem, controls, formula)`` asks the dual question: is there some ``w`` in
``W^H`` under which ``formula`` holds (a receding-horizon loop uses it to show that a window's
assumption is not vacuous given the executed past).
``verify_affine(problem, v, K)`` checks a causal strategy instead of a sequence: the inputs
are the exact affine forms ``u_k = v_k + K_k . (w_0 .. w_{k-1})`` of the disturbance
variables, ``u_k`` must lie in U for every ``w`` (extremes computed exactly) and ``phi`` must
hold for every ``w`` (the affine class of :mod:`synth.solvers.affine`, the paper's Sec. 4).

It is exact
-----------
Everything is a rational number, from the system matrices to the Z3 constants:

* a control given as a float is checked as the binary number it *is* (``Fraction(0.1)`` is
  3602879701896397/2**55, not 1/10), so the float ``5/6 == 0.8333333333333334`` is *not* the
  rational 5/6 and may lose a game that 5/6 wins. Give ``Fraction``s, ints or strings such as
  ``"5/6"`` for exact values. (This differs on purpose from :func:`synth.stl.to_fraction`,
  which reads floats by their shortest repr because that is what a user typed.)
* the system is unrolled in Python Fractions with the controls substituted: a state component
  that no free disturbance reaches is an exact constant, any other one is a variable defined
  by its exact one-step equation over the previous step's variables and the disturbance
  variables (a disturbance whose set at that step is one point is a constant, not a
  variable);
* each predicate instance becomes an exact affine constraint; one with no variable left is
  decided in Python; the rest reach Z3 only as exact rationals (SMT-LIB ``(/ n d)``), with
  ``>``/``<`` kept strict and ``>=``/``<=`` non-strict.

It shares no encoding with the search
-------------------------------------
Nothing here uses :mod:`synth.smt` (``holds``, ``robustness_term``, ``symbolic_trace``,
...), the search's :class:`synth.arena.Arena`, or
:meth:`~synth.systems.LinearSystem.affine`: the unrolling, the temporal operators over their
bounded windows and the set constraints are this module's own code, and every query runs in a
fresh solver. It reads only the AST (:mod:`synth.stl`), the exact matrices of the system
(``A_exact``, ``B_exact``, ``C_exact``, ``c_exact``) and the problem's sets. A bug in the
search's encoding therefore cannot hide itself here.

Reading a signal outside the run (a state after step ``H``, an input or disturbance at step
``H`` or later) raises :class:`~synth.errors.ProblemError`; an undecided solver call raises
:class:`~synth.errors.SolverTimeout`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from decimal import Decimal
from fractions import Fraction
from numbers import Integral, Rational
from typing import Any

import numpy as np
import z3

from .errors import (
    InputError,
    ProblemError,
    ProblemTypeError,
    ShapeError,
    SolverTimeout,
    SynthError,
)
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
)
from .systems import Box, Choices, single_value

__all__ = ["certify", "certify_affine", "satisfiable", "tree_shape_error", "verify",
           "verify_affine", "verify_affine_tree"]

# An affine form over the free disturbance variables: ({variable index: coefficient}, constant).
Affine = tuple[dict[int, Fraction], Fraction]
# A partially evaluated truth value: a Python bool (decided) or a Z3 Boolean expression.
Truth = bool | str  # a decided truth value, or an SMT-LIB Boolean term


def verify(problem, controls: Any, *, timeout_s: float | None = None) -> bool:
    """True iff ``controls`` is in U at every step and ``problem.formula`` holds at ``t = 0``
    for every disturbance sequence in ``W^H`` (exactly; see the module docstring).

    Parameters
    ----------
    problem : Problem
    controls : (H, n_u) -- nested lists/tuples or a numpy array (float or object dtype) of
        Fractions, ints, floats (their exact binary value) or strings such as ``"5/6"``
    timeout_s : float, optional
        Budget of the solver call in seconds (the exact unrolling itself is not bounded).

    Raises
    ------
    ShapeError
        ``controls`` does not have shape ``(H, n_u)``.
    ProblemError
        A control is not a finite number, or the formula reads a signal outside the run.
    SolverTimeout
        Z3 could not decide within ``timeout_s``.
    """
    return certify(problem, controls, timeout_s=timeout_s)[0]


def satisfiable(problem, controls: Any, formula: Formula | str, *,
                timeout_s: float | None = None) -> bool:
    """True iff some disturbance sequence in ``W^H`` (per-step sets and ``step_bounds`` of
    ``problem``) makes ``formula`` hold at ``t = 0`` on the run from ``x0`` under ``controls``.

    ``formula`` may read any signal of the system within the run (text is parsed). The
    controls are taken exactly as in :func:`verify`; since the question is about the
    disturbances only, controls outside U raise :class:`~synth.errors.ProblemError` rather than
    returning an answer about a run that cannot happen. Other errors as in :func:`verify`.
    """
    ms = _timeout_ms(timeout_s)
    if isinstance(formula, str):
        from .parser import parse

        formula = parse(formula)
    if not isinstance(formula, Formula):
        raise ProblemTypeError(f"formula must be an STL Formula or text, got "
                               f"{type(formula).__name__}")
    u = _controls(problem, controls)
    bad = _first_input_outside(problem, u)
    if bad is not None:
        raise ProblemError(f"controls are outside the input sets: {bad}")
    enc = _Encoder(problem, u)
    f = enc.at(formula, 0)
    if isinstance(f, bool):
        return f
    return _check(enc, f, ms, "satisfiable") == z3.sat


def certify(problem, controls: Any, assumption: Formula | None = None, *,
            timeout_s: float | None = None) -> tuple[bool, bool | None]:
    """``(verify(problem, controls), satisfiable(problem, controls, assumption))`` on one
    exact unrolling (the second is ``None`` without an assumption or when the first fails):
    what a receding-horizon certificate needs -- the plan wins, and not vacuously."""
    ms = _timeout_ms(timeout_s)
    u = _controls(problem, controls)
    if not _inputs_ok(problem, u):
        return False, None
    return _certify(_Encoder(problem, u), assumption, ms)


def certify_affine(problem, v: Any, K: Any, assumption: Formula | None = None, *,
                   timeout_s: float | None = None) -> tuple[bool, bool | None]:
    """``(verify_affine(problem, v, K), satisfiable)`` on one exact unrolling: the affine
    causal strategy wins (u in U and phi for every w in ``W^H``), and some disturbance
    sequence in ``W^H`` meets ``assumption`` on the strategy's run (``None`` without an
    assumption or when the strategy fails) -- a reactive receding-horizon certificate that
    does not hold vacuously. Arguments and errors as in :func:`verify_affine`."""
    ms = _timeout_ms(timeout_s)
    enc = _Encoder(problem, _controls(problem, v), _gains(problem, K))
    for t, row in enumerate(enc.inputs):
        for name, (lin, k0) in zip(problem.system.inputs, row, strict=True):
            if not _input_form_ok(enc, problem.set_at(name, t), lin, k0, ms):
                return False, None
    return _certify(enc, assumption, ms)


def _certify(enc: _Encoder, assumption: Formula | None, ms: int | None
             ) -> tuple[bool, bool | None]:
    problem = enc.problem
    solver = _solver(enc, ms)  # the sets and definitions once, each question in push/pop
    phi = enc.at(problem.formula, 0)
    # a decided phi is the answer: W^H is never empty (every set is)
    won = phi if isinstance(phi, bool) else \
        _check(enc, f"(not {phi})", ms, "verify", solver) == z3.unsat
    if not won or assumption is None:
        return won, None
    f = enc.at(assumption, 0)
    if isinstance(f, bool):
        return won, f
    # A witness first: every free disturbance at one point of its set (0 when the set holds
    # it, as for a lead that holds its speed) decides "satisfiable" by propagation alone
    # when the assumption holds there; otherwise the full question.
    point = [Fraction(0) if _member(st, Fraction(0)) else
             (st.values[0] if isinstance(st, Choices) else st.lo) for st in enc.sets]
    fixed = " ".join(f"(= {v} {_q(c)})" for v, c in zip(enc.vars, point, strict=False))
    if fixed and _check(enc, f"(and {f} {fixed})", ms, "satisfiable", solver) == z3.sat:
        return won, True
    return won, _check(enc, f, ms, "satisfiable", solver) == z3.sat


def verify_affine(problem, v: Any, K: Any, *, timeout_s: float | None = None) -> bool:
    """True iff the affine causal strategy ``u_k = v_k + sum_{j < k n_w} K_k[:, j] w_j`` (the
    disturbance values ``w_0 .. w_{k-1}`` flattened in time order, ``n_w`` per step) keeps
    ``u_k`` in U at every step for *every* ``w`` in ``W^H`` and makes ``problem.formula`` hold
    at ``t = 0`` for every ``w`` (exactly; the paper's Sec. 4 causal strategies, here in the
    affine class of ``synth.solvers.affine``).

    The same exact unrolling as :func:`verify`, with each input an exact affine form of the
    disturbance variables (not of the search's encoding). ``u in U for every w``: for a Box
    input set, the extremes of the affine form over ``W`` are computed exactly in Fractions
    (each free disturbance at its ``lo`` or ``hi`` by the sign of its coefficient -- exact for
    boxes and finite sets alike, whose extremes are elements); for a finite (Choices) input
    set a form that depends on a disturbance with an interval set fails, one over finite sets
    only is checked by Z3 (is there a ``w`` with ``u(w)`` not among the choices?).

    Parameters
    ----------
    v : (H, n_u) numbers, as ``controls`` of :func:`verify`
    K : H gain matrices, ``K[k]`` of shape ``(n_u, k * n_w)`` (``K[0]`` has no columns);
        numbers as for ``v``. Strict causality is the shape: ``u_k`` cannot read ``w_k``.
    timeout_s : budget of each solver call [s]

    Raises ShapeError for wrong shapes, ProblemError for non-numbers, SolverTimeout when Z3
    cannot decide.
    """
    return certify_affine(problem, v, K, timeout_s=timeout_s)[0]


def verify_affine_tree(problem, tree, *, timeout_s: float | None = None,
                       reason: list | None = None) -> bool:
    """True iff the decision tree ``tree`` (:class:`synth.trees.DecisionTree`, constant or
    affine nodes) wins ``problem`` for *every* disturbance sequence, checked exactly path by
    path (the trees of affine nodes of :mod:`synth.solvers.affine`, the paper's Sec. 4 causal
    strategies; a constant node is one with gain 0).

    What is checked, each part exactly:

    * shape: depth ``H``, ``n_u`` inputs per node, a node at step ``k`` has ``n_u`` gain rows
      of ``k n_w`` coefficients (or none: constant), cells of ``n_w`` coordinates, branches at
      every step but the last;
    * coverage: the closed cells of each node cover the node's set ``W_k`` (the product of
      the disturbance sets at step ``k``): no gap; overlaps (shared endpoints) are allowed.
      Decided by coordinate compression: every point or open interval between consecutive
      cell bounds is inside or outside each closed cell as a whole, so one representative
      each decides it;
    * for every root-to-leaf path, with each ``w_j`` (``j < H - 1``) ranging over its set
      intersected with the path's closed cell and ``w_{H-1}`` over its set: ``u_k = v_k +
      gain_k . (w_0 .. w_{k-1})`` lies in U for every such ``w`` (the affine form's extremes
      over the cell, as in :func:`verify_affine`), and ``problem.formula`` holds for every
      such ``w`` (one Z3 query per path, the same exact unrolling as :func:`verify`). A
      path whose cell misses the sets is vacuous (no disturbance follows it).

    Checking closed cells is sound whichever branch a shared boundary point takes: both
    neighbouring paths are checked there. Returns False on the first failure; ``reason``
    (a list), if given, receives its text. Raises SolverTimeout when Z3 cannot decide.
    """
    from .trees import DecisionTree

    if not isinstance(tree, DecisionTree):
        raise ProblemError(f"tree must be a synth.trees.DecisionTree, got {type(tree).__name__}")
    ms = _timeout_ms(timeout_s)
    sysm = problem.system
    W = [[problem.set_at(n, t) for n in sysm.disturbances] for t in range(problem.horizon)]
    why = _tree_shape_error(problem, tree, W)
    if why is None:
        for nodes, cells in _tree_paths(tree):
            why = _path_error(problem, nodes, cells, W, ms)
            if why is not None:
                break
    if why is None:
        return True
    if reason is not None:
        reason.append(why)
    return False


def tree_shape_error(problem, tree) -> str | None:
    """The first check of :func:`verify_affine_tree` alone: what is wrong with ``tree``'s
    shape (depth ``H``, ``n_u`` inputs and ``k n_w`` gains per row at step ``k``) or with the
    coverage of each node's ``W_k`` by its closed cells, or ``None`` (a caller that checks
    the paths itself, such as the receding-horizon loop, path by path on restricted
    windows)."""
    W = [[problem.set_at(n, t) for n in problem.system.disturbances]
         for t in range(problem.horizon)]
    return _tree_shape_error(problem, tree, W)


def _tree_shape_error(problem, tree, W) -> str | None:
    """What is wrong with the tree's shape or its coverage of each node's ``W_k``, or None.
    Coverage is decided by coordinate compression (:func:`_uncovered_point`)."""
    H, n_u, n_w = problem.horizon, problem.n_u, problem.n_w
    stack = [(tree, 0)]
    while stack:
        node, k = stack.pop()
        if len(node.u) != n_u:
            return f"a node at step {k} has {len(node.u)} inputs, expected {n_u}"
        if node.gain is not None and (len(node.gain) != n_u or
                                      any(len(r) != k * n_w for r in node.gain)):
            return (f"a node at step {k} has gain rows of lengths "
                    f"{[len(r) for r in node.gain]}, expected {n_u} rows of k n_w = "
                    f"{k * n_w}")
        if k == H - 1:
            if node.branches:
                return f"a node at step {H - 1} (the last step) has branches"
            continue
        if not node.branches:
            return f"a node at step {k} has no branches; the tree must have depth {H}"
        cells = [(b.lo, b.hi) for b in node.branches]
        if any(len(lo) != n_w for lo, _ in cells):
            return f"a cell at step {k} does not have n_w = {n_w} coordinates"
        gap = _uncovered_point(cells, W[k])
        if gap is not None:
            return (f"the cells of a node at step {k} do not cover W_{k}: w_{k} = "
                    f"{[str(x) for x in gap]} lies in no cell")
        stack.extend((b.child, k + 1) for b in node.branches)
    return None


def _path_cells(W, cells) -> list | None:
    """The disturbance sets of one path: each ``W_t`` (``t < H - 1``) intersected with the
    path's closed cell, ``W_{H-1}`` whole; None when no disturbance follows the path."""
    H = len(W)
    sets = []
    for t in range(H - 1):
        row = [_restrict(s, lo, hi) for s, lo, hi in zip(W[t], *cells[t], strict=True)]
        if any(r is None for r in row):
            return None
        sets.append(row)
    return sets + [W[H - 1]]


def _path_error(problem, nodes, cells, W, ms: int | None) -> str | None:
    """Does the path's affine law keep ``u`` in U and win for every ``w`` of its cells (the
    exact unrolling of :func:`verify`, one Z3 query)? What fails, or None."""
    n_u, n_w = problem.n_u, problem.n_w
    sets = _path_cells(W, cells)
    if sets is None:
        return None  # vacuous: no disturbance reaches this path
    u = [list(n.u) for n in nodes]
    gain = [[list(r) for r in n.gain] if n.gain is not None else
            [[Fraction(0)] * (t * n_w) for _ in range(n_u)]
            for t, n in enumerate(nodes)]
    enc = _Encoder(problem, u, gain, w_sets=sets)
    where = "; ".join(f"w_{t} in {[f'[{a}, {b}]' for a, b in zip(*c, strict=True)]}"
                      for t, c in enumerate(cells)) or "the whole of W"
    for t, row in enumerate(enc.inputs):
        for name, (lin, k0) in zip(problem.system.inputs, row, strict=True):
            if not _input_form_ok(enc, problem.set_at(name, t), lin, k0, ms):
                return (f"input {name} at step {t} leaves its set "
                        f"{problem.set_at(name, t)} on the path {where}")
    phi = enc.at(problem.formula, 0)
    if phi is True:
        return None
    if phi is False or _check(enc, f"(not {phi})", ms, "verify_affine_tree") == z3.sat:
        return f"the formula fails for some w on the path {where}"
    return None


def _tree_paths(tree):
    """Every root-to-leaf path as (nodes, cells): the ``H`` nodes and the ``H - 1`` cells
    ``(lo, hi)`` taken."""
    if not tree.branches:
        yield [tree], []
        return
    for b in tree.branches:
        for nodes, cells in _tree_paths(b.child):
            yield [tree, *nodes], [(b.lo, b.hi), *cells]


def _restrict(s, lo: Fraction, hi: Fraction):
    """The set ``s`` intersected with ``[lo, hi]``; None when empty."""
    if isinstance(s, Choices):
        vals = [v for v in s.values if lo <= v <= hi]
        return Choices(tuple(vals)) if vals else None
    if not isinstance(s, Box):
        raise SynthError(f"unknown signal set {type(s).__name__}")
    a, b = max(s.lo, lo), min(s.hi, hi)
    return Box(a, b) if a <= b else None


def _uncovered_point(cells, sets) -> tuple[Fraction, ...] | None:
    """A point of the product of ``sets`` in none of the closed ``cells``, or None.

    Coordinate compression: per coordinate the candidate points are the set's own values
    (finite set) or the interval's ends, every cell bound inside it and the midpoints between
    consecutive ones; each such point represents a point or an open interval that lies
    wholly inside or wholly outside every closed cell, so checking them decides coverage."""
    import itertools

    reps = []
    for i, s in enumerate(sets):
        if isinstance(s, Choices):
            reps.append(list(s.values))
            continue
        cuts = {s.lo, s.hi}
        for lo, hi in cells:
            cuts.update(x for x in (lo[i], hi[i]) if s.lo < x < s.hi)
        cuts = sorted(cuts)
        reps.append(cuts + [(a + b) / 2 for a, b in zip(cuts[:-1], cuts[1:], strict=True)])
    for p in itertools.product(*reps):
        if not any(all(lo[i] <= p[i] <= hi[i] for i in range(len(p))) for lo, hi in cells):
            return p
    return None


def _gains(problem, K: Any) -> list[list[list[Fraction]]]:
    """``K`` as H exact matrices, ``K[k]`` with n_u rows of ``k * n_w`` entries."""
    H, n_u, n_w = problem.horizon, problem.n_u, problem.n_w
    if isinstance(K, (str, bytes)) or not isinstance(K, (Sequence, np.ndarray)) or len(K) != H:
        raise ShapeError(f"expected H = {H} gain matrices K[k] of shape (n_u, k * n_w), got "
                         f"{_shape_of(K)}")
    out = []
    for k, Kk in enumerate(K):
        rows = Kk.tolist() if isinstance(Kk, np.ndarray) else Kk
        if isinstance(rows, (str, bytes)) or not isinstance(rows, Sequence) \
                or len(rows) != n_u or any(
                    isinstance(r, (str, bytes)) or not isinstance(r, (Sequence, np.ndarray))
                    or len(r) != k * n_w for r in rows):
            raise ShapeError(f"K[{k}] must have shape (n_u, k * n_w) = ({n_u}, {k * n_w}), got "
                             f"{_shape_of(Kk)}")
        out.append([[exact_value(g, f"K[{k}][{i}][{j}]") for j, g in enumerate(r)]
                    for i, r in enumerate(rows)])
    return out


def _input_form_ok(enc: _Encoder, s, lin: dict[int, Fraction], k0: Fraction,
                   ms: int | None) -> bool:
    """Is ``k0 + sum lin[i] * w_i`` in ``s`` for every disturbance value (exactly)?"""
    if not lin:
        return _member(s, k0)
    if isinstance(s, Box):
        lo = hi = k0
        for i, g in lin.items():
            ws = enc.sets[i]
            lo += g * (ws.lo if g > 0 else ws.hi)
            hi += g * (ws.hi if g > 0 else ws.lo)
        return s.lo <= lo and hi <= s.hi
    if not isinstance(s, Choices):
        raise SynthError(f"unknown signal set {type(s).__name__}")
    if any(not isinstance(enc.sets[i], Choices) for i in lin):
        return False  # a non-constant affine function of an interval takes infinitely many values
    solver = z3.Solver()
    if ms is not None:
        solver.set("timeout", ms)
    form = _affine_term(lin, k0, enc.vars)
    asserts = ["(or " + " ".join(f"(= {enc.vars[i]} {_q(c)})" for c in enc.sets[i].values) + ")"
               for i in lin]
    asserts.append("(and " + " ".join(f"(not (= {form} {_q(c)}))" for c in s.values) + ")")
    solver.add(*_parse(enc, asserts))
    r = solver.check()
    if r == z3.unknown:
        raise SolverTimeout(f"synth.exact.verify_affine: Z3 could not decide the input-set "
                            f"query ({solver.reason_unknown()})")
    return r == z3.unsat


# --------------------------------------------------------------------------- inputs


def _timeout_ms(timeout_s: float | None) -> int | None:
    if timeout_s is None:
        return None
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) \
            or not math.isfinite(timeout_s) or timeout_s <= 0:
        raise ProblemError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
    return max(1, math.ceil(timeout_s * 1000))


def exact_value(v: Any, where: str = "value") -> Fraction:
    """``v`` as the exact rational it denotes: a float as its binary value (not its decimal
    repr, unlike :func:`synth.stl.to_fraction`), an int, a Fraction, a string such as
    ``"5/6"``. Raises ProblemError naming ``where`` for a non-number."""
    if isinstance(v, (bool, np.bool_)):
        raise ProblemError(f"{where} must be a number, got the bool {v!r}")
    if isinstance(v, Fraction):
        return v
    if isinstance(v, (Integral, np.integer)):
        return Fraction(int(v))
    if isinstance(v, Rational):
        return Fraction(int(v.numerator), int(v.denominator))
    if isinstance(v, (float, np.floating)):
        x = float(v)  # every numpy float (float16/32/64) is exactly a Python float
        if not math.isfinite(x):
            raise ProblemError(f"{where} must be a finite number, got {v!r}")
        return Fraction(x)
    if isinstance(v, Decimal):
        if not v.is_finite():
            raise ProblemError(f"{where} must be a finite number, got {v!r}")
        return Fraction(v)
    if isinstance(v, str):
        from .stl import _check_number_text

        try:
            _check_number_text(v)  # no billion-digit integers ("1e999999999")
            return Fraction(v.strip())
        except InputError as exc:
            raise ProblemError(f"{where} must be a number: {exc}") from None
        except (ValueError, ZeroDivisionError) as exc:
            raise ProblemError(f"{where} must be a number, got the string {v!r}") from exc
    raise ProblemError(f"{where} must be a number (Fraction, int, float or a string such as "
                       f"'5/6'), got {type(v).__name__} {v!r}")


def _shape_of(x: Any) -> str:
    """A readable description of the shape of nested sequences, for error messages."""
    if isinstance(x, np.ndarray):
        return str(tuple(x.shape))
    if isinstance(x, (str, bytes)) or not isinstance(x, Sequence):
        return f"a scalar {type(x).__name__}"
    rows = list(x)
    if not rows:
        return "(0,)"
    lens = []
    for r in rows:
        if isinstance(r, np.ndarray):
            lens.append(r.shape[0] if r.ndim == 1 else None)
        elif isinstance(r, Sequence) and not isinstance(r, (str, bytes)):
            lens.append(len(r))
        else:
            lens.append(None)
    if all(n is None for n in lens):
        return f"({len(rows)},)"
    if len(set(lens)) == 1:
        return f"({len(rows)}, {lens[0]})"
    return f"{len(rows)} ragged rows of lengths {lens}"


def _controls(problem, controls: Any) -> list[list[Fraction]]:
    """``controls`` as H rows of n_u exact Fractions; ShapeError names expected and got."""
    H, n_u = problem.horizon, problem.n_u
    want = f"expected controls of shape (H, n_u) = ({H}, {n_u})"
    if controls is None and n_u == 0:
        return [[] for _ in range(H)]
    if isinstance(controls, np.ndarray):
        if controls.ndim != 2 or controls.shape != (H, n_u):
            raise ShapeError(f"{want}, got an array of shape {tuple(controls.shape)}")
        rows = controls.tolist()  # float64 -> Python float, exactly; object -> the objects
    else:
        if isinstance(controls, (str, bytes)) or not isinstance(controls, Sequence):
            raise ShapeError(f"{want}, got {_shape_of(controls)}")
        rows = []
        for r in controls:
            if isinstance(r, np.ndarray):
                if r.ndim != 1:
                    raise ShapeError(f"{want}, got {_shape_of(controls)}")
                r = r.tolist()
            if isinstance(r, (str, bytes)) or not isinstance(r, Sequence):
                raise ShapeError(f"{want}, got {_shape_of(controls)}")
            rows.append(list(r))
        if len(rows) != H or any(len(r) != n_u for r in rows):
            raise ShapeError(f"{want}, got {_shape_of(controls)}")
    return [[exact_value(v, f"controls[{t}][{i}]") for i, v in enumerate(r)]
            for t, r in enumerate(rows)]


def _member(s, v: Fraction) -> bool:
    if isinstance(s, Choices):
        return v in s.values
    if isinstance(s, Box):
        return s.lo <= v <= s.hi
    raise SynthError(f"unknown signal set {type(s).__name__}")


def _first_input_outside(problem, u: list[list[Fraction]]) -> str | None:
    for t, row in enumerate(u):
        for name, v in zip(problem.system.inputs, row, strict=True):
            s = problem.set_at(name, t)
            if not _member(s, v):
                return f"{name} = {v} at step {t} is not in {s}"
    return None


def _inputs_ok(problem, u: list[list[Fraction]]) -> bool:
    return _first_input_outside(problem, u) is None


# --------------------------------------------------------------------------- encoding


def _q(f: Fraction) -> str:
    """An exact rational as an SMT-LIB real term."""
    n, d = abs(f.numerator), f.denominator
    t = f"{n}.0" if d == 1 else f"(/ {n}.0 {d}.0)"
    return f"(- {t})" if f < 0 else t


def _add(acc: dict[int, Fraction], form: dict[int, Fraction], k: Fraction) -> None:
    """``acc += k * form`` in place, dropping zeros."""
    for i, c in form.items():
        v = acc.get(i, Fraction(0)) + k * c
        if v:
            acc[i] = v
        else:
            acc.pop(i, None)


class _Encoder:
    """The run of ``problem`` under fixed controls, unrolled exactly, and the recursive
    encoding of formulas over it (memoized per (node, step))."""

    def __init__(self, problem, u: list[list[Fraction]],
                 gain: list[list[list[Fraction]]] | None = None, w_sets: list | None = None):
        """``u[t][i]`` is the input's constant; with ``gain``, input ``i`` at step ``t`` is the
        affine form ``u[t][i] + sum_j gain[t][i][j] * w_j`` of the disturbance values ``w_0 ..
        w_{t-1}`` flattened in time order (``t * n_w`` coefficients: strictly causal).
        ``w_sets[t][i]`` replaces the set of disturbance ``i`` at step ``t`` (a path's cell
        intersected with it, :func:`verify_affine_tree`)."""
        sysm = problem.system
        H = self.H = problem.horizon
        self.problem = problem
        self.kind: dict[str, str] = {}
        for kind, names in (("state", sysm.states), ("input", sysm.inputs),
                            ("disturbance", sysm.disturbances)):
            for n in names:
                self.kind[n] = kind
        self.vars: list[str] = []  # SMT-LIB symbols: disturbances first, then states
        self.sets: list = []
        w = self._disturbances(w_sets)
        uf = self.inputs = self._inputs(u, gain, [f for row in w for f in row])
        self.defs: list[str] = []
        x = self._states(uf, w)
        self.signal: dict[str, list[Affine]] = {}
        for i, n in enumerate(sysm.states):
            self.signal[n] = [x[t][i] for t in range(H + 1)]
        for i, n in enumerate(sysm.inputs):
            self.signal[n] = [uf[t][i] for t in range(H)]
        for i, n in enumerate(sysm.disturbances):
            self.signal[n] = [w[t][i] for t in range(H)]
        self._memo: dict[tuple[int, int], Truth] = {}
        self._keep: list[Formula] = []  # keeps memoized nodes alive so their ids stay unique

    def _disturbances(self, w_sets) -> list[list[Affine]]:
        """One free variable per (name, step) whose set has more than one point, a constant
        otherwise."""
        problem = self.problem
        w: list[list[Affine]] = []
        for t in range(self.H):
            row = []
            for i_w, n in enumerate(problem.system.disturbances):
                s = problem.set_at(n, t) if w_sets is None else w_sets[t][i_w]
                p = single_value(s)
                if p is not None:
                    row.append(({}, p))
                else:
                    k = len(self.vars)
                    self.vars.append(f"w{k}")
                    self.sets.append(s)
                    row.append(({k: Fraction(1)}, Fraction(0)))
            w.append(row)
        return w

    def _inputs(self, u, gain, w_flat: list[Affine]) -> list[list[Affine]]:
        """The inputs: exact constants, or affine forms of the disturbances already seen."""
        n_w = len(self.problem.system.disturbances)
        uf: list[list[Affine]] = []
        for t in range(self.H):
            row = []
            for i in range(len(self.problem.system.inputs)):
                lin: dict[int, Fraction] = {}
                const = u[t][i]
                if gain is not None:
                    for g, (form, k0) in zip(gain[t][i], w_flat[:t * n_w], strict=True):
                        if g:
                            _add(lin, form, g)
                            const += g * k0
                row.append((lin, const))
            uf.append(row)
        return uf

    def _states(self, uf: list[list[Affine]], w: list[list[Affine]]) -> list[list[Affine]]:
        """``x_{t+1} = A x_t + B u_t + C w_t + c`` in exact affine forms over the *previous*
        step: a state component that depends on a disturbance gets a variable of its own,
        defined by its one-step equation (``self.defs``), so every form has at most nnz(A
        row) + nnz(C row) terms and the encoding is O(H * nnz) (a dense unrolled form has
        O(H) terms per component: O(H^2) per predicate, measured 5x slower on a 40-step car
        window); components free of disturbances stay exact constants."""
        sysm = self.problem.system
        A, B, C, c = sysm.A_exact, sysm.B_exact, sysm.C_exact, sysm.c_exact
        x: list[list[Affine]] = [[({}, Fraction(v)) for v in self.problem.x0]]
        for t in range(self.H):
            prev = x[-1]
            nxt = []
            for r in range(len(sysm.states)):
                lin: dict[int, Fraction] = {}
                const = c[r]
                for M, parts in ((A[r], prev), (B[r], uf[t]), (C[r], w[t])):
                    for a, (form, k0) in zip(M, parts, strict=True):
                        if a:
                            _add(lin, form, a)
                            const += a * k0
                if lin:
                    k = len(self.vars)
                    self.vars.append(f"x{k}")
                    self.defs.append(f"(= {self.vars[k]} "
                                     f"{_affine_term(lin, const, self.vars)})")
                    nxt.append(({k: Fraction(1)}, Fraction(0)))
                else:
                    nxt.append(({}, const))
            x.append(nxt)
        return x

    # ---------------------------------------------------------------- signals

    def read(self, name: str, t: int) -> Affine:
        kind = self.kind.get(name)
        if kind is None:
            sysm = self.problem.system
            raise ProblemError(f"the formula reads unknown signal {name!r}; states are "
                               f"{list(sysm.states)}, inputs {list(sysm.inputs)}, "
                               f"disturbances {list(sysm.disturbances)}")
        trace = self.signal[name]
        if not 0 <= t < len(trace):
            H = self.H
            what = (f"states exist at steps 0..{H}" if kind == "state" else
                    f"{kind}s exist only at steps 0..{H - 1}")
            raise ProblemError(f"the formula reads {kind} {name!r} at step {t}, outside the "
                               f"run of horizon H = {H}: {what}")
        return trace[t]

    def pred(self, p: Pred, t: int) -> Truth:
        lin: dict[int, Fraction] = {}
        const = Fraction(0)
        for name, coef in p.terms:
            form, k0 = self.read(name, t)
            _add(lin, form, coef)
            const += coef * k0
        rhs = p.const - const  # sum(lin) op rhs
        if not lin:
            return _compare(Fraction(0), p.op, rhs)
        return _compare(_affine_term(lin, Fraction(0), self.vars), p.op, _q(rhs))

    # ---------------------------------------------------------------- formulas

    def at(self, f: Formula, t: int) -> Truth:
        """The truth of ``f`` at step ``t`` (every read is checked: no short-circuit)."""
        key = (id(f), t)
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        out = self._at(f, t)
        self._memo[key] = out
        self._keep.append(f)
        return out

    def _at(self, f: Formula, t: int) -> Truth:
        if isinstance(f, BoolConst):
            return bool(f.value)
        if isinstance(f, Pred):
            return self.pred(f, t)
        if isinstance(f, Not):
            return _not(self.at(f.arg, t))
        if isinstance(f, And):
            return _all([self.at(c, t) for c in f.args])
        if isinstance(f, Or):
            return _any([self.at(c, t) for c in f.args])
        if isinstance(f, Implies):
            return _any([_not(self.at(f.lhs, t)), self.at(f.rhs, t)])
        if isinstance(f, Always):
            return _all([self.at(f.arg, s) for s in range(t + f.a, t + f.b + 1)])
        if isinstance(f, Eventually):
            return _any([self.at(f.arg, s) for s in range(t + f.a, t + f.b + 1)])
        if isinstance(f, Until):
            # some s in t+a..t+b where rhs holds and lhs held at every step t..s-1
            lhs = [self.at(f.lhs, s) for s in range(t, t + f.b)]
            return _any([_all([self.at(f.rhs, s)] + lhs[:s - t])
                         for s in range(t + f.a, t + f.b + 1)])
        raise SynthError(f"unknown formula node {type(f).__name__}")

    # ---------------------------------------------------------------- sets

    def domain(self) -> list[str]:
        """The disturbance sets and the definitions of the state variables."""
        out = list(self.defs)
        for v, s in zip(self.vars[:len(self.sets)], self.sets, strict=True):
            if isinstance(s, Choices):
                out.append("(or " + " ".join(f"(= {v} {_q(c)})" for c in s.values) + ")")
            else:
                out.append(f"(>= {v} {_q(s.lo)})")
                out.append(f"(<= {v} {_q(s.hi)})")
        return out


def _affine_term(lin: dict[int, Fraction], const: Fraction, vars_) -> str:
    """``sum_i lin[i] * vars_[i] + const`` as an SMT-LIB term (exact coefficients)."""
    terms = [vars_[i] if c == 1 else f"(* {_q(c)} {vars_[i]})" for i, c in sorted(lin.items())]
    if const:
        terms.append(_q(const))
    return terms[0] if len(terms) == 1 else "(+ " + " ".join(terms) + ")"


def _compare(lhs, op: str, rhs) -> Truth:
    """``lhs op rhs``: decided for two numbers, an SMT-LIB atom for a term ``lhs``."""
    if op not in (">=", ">", "<=", "<"):
        raise SynthError(f"unknown comparison {op!r}")
    if isinstance(lhs, str):
        return f"({op} {lhs} {rhs})"
    if op == ">=":
        r = lhs >= rhs
    elif op == ">":
        r = lhs > rhs
    elif op == "<=":
        r = lhs <= rhs
    elif op == "<":
        r = lhs < rhs
    else:
        raise SynthError(f"unknown comparison {op!r}")
    return bool(r) if isinstance(r, bool) else r


def _not(a: Truth) -> Truth:
    return (not a) if isinstance(a, bool) else f"(not {a})"


def _all(xs: list[Truth]) -> Truth:
    rest = []
    for x in xs:
        if x is False:
            return False
        if x is not True:
            rest.append(x)
    if not rest:
        return True
    return rest[0] if len(rest) == 1 else "(and " + " ".join(rest) + ")"


def _any(xs: list[Truth]) -> Truth:
    rest = []
    for x in xs:
        if x is True:
            return True
        if x is not False:
            rest.append(x)
    if not rest:
        return False
    return rest[0] if len(rest) == 1 else "(or " + " ".join(rest) + ")"


def _solver(enc: _Encoder, ms: int | None):
    """A fresh solver holding the disturbance sets and the state definitions."""
    boxes_only = all(isinstance(s, Box) for s in enc.sets)
    s = z3.SolverFor("QF_LRA") if boxes_only else z3.Solver()
    if ms is not None:
        s.set("timeout", ms)
    s.add(*_parse(enc, enc.domain()))
    return s


def _parse(enc: _Encoder, asserts: list[str]):
    """SMT-LIB assertions over the encoder's variables as Z3 terms: one parse in Z3's C
    parser (measured 3x faster than building the same terms through the Python API on a
    50-step car window)."""
    decls = "".join(f"(declare-fun {v} () Real)" for v in enc.vars)
    return z3.parse_smt2_string(decls + "".join(f"(assert {a})" for a in asserts))


def _check(enc: _Encoder, goal: str, ms: int | None, what: str, solver=None):
    s = _solver(enc, ms) if solver is None else solver
    s.push()
    try:
        s.add(*_parse(enc, [goal]))
        r = s.check()
        if r == z3.unknown:
            budget = "no time limit" if ms is None else f"a budget of {ms} ms"
            raise SolverTimeout(f"synth.exact.{what}: Z3 could not decide the query within "
                                f"{budget} ({s.reason_unknown()})")
    finally:
        s.pop()
    return r
