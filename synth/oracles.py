"""The oracles of the synthesizers and the exact checks of their answers.

* :class:`Adversary` -- the counterexample oracle (the paper's FindSat, Sec. 2.2 "Satisfaction
  and Optimization Oracles"): a refuting opponent sequence for a fixed controller sequence, or
  ``None`` when that sequence is dominant (exact: the sequence is rational);
* :func:`worst_case` -- the worst-case robustness of a controller sequence (Z3 ``Optimize``);
* :func:`worst_disturbance` -- the most refuting opponent sequence (the optimization oracle of
  Raman et al.), by bisection over satisfaction queries;
* :func:`verify_dominant` -- the independent exact re-check of a dominant answer (soundness);
* :func:`verify_tree` -- the exact check of a causal decision tree (Sec. 4).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from fractions import Fraction

import numpy as np
import z3

from .arena import Arena, Budget, Session, check, exact_seq, round_down, set_dominant
from .errors import SolverTimeout, SynthError
from .problem import Problem
from .results import SynthResult
from .smt import Threshold, at_least, holds, in_set, q, robustness_term, value_of
from .stl import to_fraction
from .systems import Box, Choices
from .trees import (
    Branch,
    DecisionTree,
    cell_text,
    fmt_num,
    structural_fault,
    uncovered_text,
)

# Default time limits of the stand-alone oracles [ms] (a solve passes its budget's time left).
WORST_CASE_TIMEOUT_MS = 20000
WORST_DISTURBANCE_TIMEOUT_MS = 5000
# worst_disturbance bisects the robustness level down to this width.
WORST_DISTURBANCE_TOL = 1e-3
# Extra room [robustness units] below the Lipschitz estimate of the lowest level, so the first
# bisection interval surely contains the minimum.
_BISECTION_SLACK = 1.0
# Z3's largest timeout (unsigned 32 bits of ms): "no limit" for a reused solver whose timeout
# an earlier query set.
Z3_NO_TIMEOUT_MS = 2**32 - 1


class Adversary:
    """Counterexample oracle (the paper's FindSat): any opponent sequence ``w`` with ``not
    phi(u, w)`` for a controller sequence ``u``, or ``None`` when ``u`` is dominant -- an exact
    check, since ``u`` is given as rationals. (The maximally refuting ``w`` of Raman et al.'s
    optimization oracle was measured slower everywhere as a counterexample source; it remains
    as :func:`worst_disturbance` for the closed-loop adversary.)
    """

    def __init__(self, arena: Arena, shared: bool = True, trace=None):
        """``shared``: use the arena's session solver (bound per query) when it has one;
        ``trace``: the symbolic trace over the controller's and the opponent's variables,
        when the caller already built it (eps-cegis shares it with its guards)."""
        self.arena = arena
        a = arena
        self.bind = a.bind if (shared and a.session is not None) else []
        if shared and a.session is not None:
            self.solver = a.session.adversary   # shared, bound per query
        else:
            self.solver = z3.Solver()
            self.solver.add(*in_set(a.adv_flat, a.adv_sets))
            self.solver.add(*in_set(a.ctrl_flat, a.ctrl_sets))
            if trace is None:
                trace = a.sym_trace(a.ctrl_flat, a.adv_flat)
            self.solver.add(z3.Not(holds(a.phi, trace)))

    def __call__(self, ctrl: Sequence[Fraction], budget: Budget,
                 res: SynthResult | None = None) -> list[Fraction] | None:
        """With ``res``, the query is charged to the budget and counted in
        ``res.oracle_calls``."""
        a = self.arena
        fix = [v == q(c) for v, c in zip(a.ctrl_flat, ctrl, strict=True)] + self.bind
        if res is not None:
            budget.charge(res)
            res.oracle_calls += 1
        self.solver.push()
        try:
            self.solver.add(*fix)
            if check(self.solver, budget) == z3.unsat:
                return None
            m = self.solver.model()
            return [value_of(m, v) for v in a.adv_flat]
        finally:
            self.solver.pop()


def _robustness_optimizer(arena: Arena, ctrl, timeout_ms: int | None):
    """A Z3 ``Optimize`` over the opponent's set with the robustness term of ``ctrl``:
    ``(opt, term, trace)``, or ``None`` when robustness is +-inf (no term)."""
    opt = z3.Optimize()
    if timeout_ms is not None:
        opt.set("timeout", timeout_ms)
    opt.add(*in_set(arena.adv_flat, arena.adv_sets))
    trace = arena.sym_trace(list(ctrl), arena.adv_flat)
    try:
        return opt, robustness_term(arena.phi, trace), trace
    except SynthError:
        return None


def worst_case(arena: Arena, ctrl: Sequence[Fraction],
               timeout_ms: int | None = WORST_CASE_TIMEOUT_MS):
    """``min over the adversary's set of rho(ctrl, .)``, by Z3 ``Optimize`` (exact), or
    ``None`` when the optimizer gives no answer in time. ``inf`` for a constant-true spec."""
    built = _robustness_optimizer(arena, ctrl, timeout_ms)
    if built is None:
        return math.inf if _const_truth(arena, ctrl) else -math.inf
    opt, term, _ = built
    h = opt.minimize(term)
    if opt.check() != z3.sat:
        return None
    v = opt.lower(h)
    if z3.is_int_value(v):  # Optimize reports an integral optimum as an Int numeral
        return float(v.as_long())
    if not z3.is_rational_value(v):
        return None
    return float(v.as_fraction())


def worst_disturbance(problem: Problem, controls,
                      timeout_ms: int | None = WORST_DISTURBANCE_TIMEOUT_MS,
                      tol: float = WORST_DISTURBANCE_TOL):
    """The opponent sequence that most lowers the robustness of ``controls`` (H x n_u) --
    the optimization oracle of Raman et al. (Sec. 3, "Notes on Optimizations").

    Computed by bisection on the robustness level ``r`` with satisfaction queries "some
    ``w`` gives ``rho <= r``" on one encoding with a symbolic threshold (measured ~10x faster
    than Z3 ``Optimize`` on the robustness term), to within ``tol``; the search interval
    starts from a numeric value and the Lipschitz bound ``L_w``. Among the sequences at the
    final level it returns one with the smallest first move (the move a receding-horizon
    adversary applies), so the answer does not depend on which model Z3 meets first.

    Returns ``(w, rho)`` with ``w`` an (H, n_w) float array and ``rho`` its robustness, or
    ``(None, None)`` when a query gives no answer in time.
    """
    arena = Arena(problem, "u")
    ctrl = exact_seq(arena, controls, arena.ctrl_sets, "controls")
    if not arena.adv_flat:
        return np.zeros((problem.horizon, 0)), arena.rho(ctrl, [])
    level = z3.Real("worst!level")
    s = z3.Solver()
    if timeout_ms is not None:
        s.set("timeout", timeout_ms)
    s.add(*in_set(arena.adv_flat, arena.adv_sets))
    # rho <= level  <=>  not (rho > level)
    s.add(z3.Not(at_least(arena.phi, arena.sym_trace(ctrl, arena.adv_flat), Threshold(level),
                          strict=True)))
    w_mid = [Fraction(0) if st.contains(0) else st.lo for st in arena.adv_sets]
    hi = arena.rho(ctrl, w_mid)
    if not math.isfinite(hi):
        return None, None
    lo = hi - float(problem.lipschitz.L_w) * max(
        (float(st.hi - st.lo) for st in arena.adv_sets), default=0.0) - _BISECTION_SLACK
    best = None

    def feasible(r: float, first=None):
        s.push()
        try:
            s.add(level == q(round_down(r)))
            if first is not None:
                s.add(arena.adv_flat[0] == q(first))
            out = s.check()
            if out == z3.unknown:
                raise SolverTimeout.from_z3(s.reason_unknown(), s.reason_unknown())
            return [value_of(s.model(), v) for v in arena.adv_flat] if out == z3.sat else None
        finally:
            s.pop()

    try:
        best = feasible(hi)
        while hi - lo > tol:
            mid = (lo + hi) / 2
            found = feasible(mid)
            if found is None:
                lo = mid
            else:
                best, hi = found, mid
        first = arena.adv_sets[0]
        for v in (first.values if isinstance(first, Choices) else (first.lo, first.hi)):
            found = feasible(hi, v)
            if found is not None:
                best = found
                break
    except SolverTimeout:
        return None, None
    if best is None:
        return None, None
    w = np.array([float(x) for x in best]).reshape(problem.horizon, problem.n_w)
    return w, arena.rho(ctrl, best)


def _const_truth(arena, ctrl) -> bool:
    s = z3.Solver()
    s.add(z3.Not(holds(arena.phi, arena.sym_trace(list(ctrl), arena.adv_flat))))
    return s.check() == z3.unsat


def verify_dominant(problem: Problem, controls: Sequence[Sequence[Fraction]],
                    controller: str = "u", timeout_ms: int | None = None,
                    session: Session | None = None) -> bool:
    """An independent exact check, in a solver the search never used, that ``controls`` (H
    rows of rationals) win against every opponent sequence: ``not phi`` (or ``phi`` for the
    environment) is unsatisfiable. With a ``session`` its encoding of ``not phi`` is reused
    (bound to this problem) in the session's own verifier solver, otherwise ``not phi`` is
    encoded with the controls substituted.
    Raises :class:`~synth.errors.SolverTimeout` when Z3 cannot decide within ``timeout_ms``."""
    arena = Arena(problem, controller, session)
    flat = [to_fraction(c) for row in controls for c in row]
    for c, st in zip(flat, arena.ctrl_sets, strict=True):
        if not st.contains(c):
            return False
    if session is not None:
        s = session.verifier
        s.push()
        try:
            s.set("timeout", timeout_ms if timeout_ms is not None else Z3_NO_TIMEOUT_MS)
            s.add(*arena.bind, *[v == q(c) for v, c in zip(arena.ctrl_flat, flat, strict=True)])
            r = s.check()
            why = s.reason_unknown() if r == z3.unknown else ""
        finally:
            s.pop()
    else:
        s = z3.Solver()
        if timeout_ms is not None:
            s.set("timeout", timeout_ms)
        s.add(*in_set(arena.adv_flat, arena.adv_sets))
        s.add(z3.Not(holds(arena.phi, arena.sym_trace(flat, arena.adv_flat))))
        r = s.check()
        why = s.reason_unknown() if r == z3.unknown else ""
    if r == z3.unknown:
        raise SolverTimeout(f"verification undecided: {why}")
    return r == z3.unsat


def refute(arena: Arena, adv: Adversary, u, budget: Budget, res: SynthResult):
    """One counterexample query for the baselines: the refuting ``w`` (recorded), or
    ``None`` after marking ``u`` dominant."""
    res.oracle_calls += 1
    w = adv(u, budget)  # one query
    if w is None:
        set_dominant(arena, res, u)
        return None
    res.counterexamples.append(np.array([float(x) for x in w]))
    return w


def verify_tree(tree: DecisionTree, problem: Problem, timeout_ms: int | None = None,
                reason: list | None = None) -> bool:
    """Exact, independent check that ``tree`` wins ``problem``.

    * the checks without a solver (:func:`synth.trees.structural_fault`): shape, inputs in
      ``U``, coverage of ``W_k`` by the cells where sorting decides it;
    * coverage of multi-dimensional ``W_k``: one Z3 query "a ``w`` in ``W_k`` outside every
      cell";
    * winning: for each root-to-leaf path, Z3 proves ``not phi`` unsatisfiable with the
      path's inputs and ``w_j`` in ``W_j`` intersected with the path's cell (``j < H-1``),
      ``w_{H-1}`` in ``W_{H-1}``: one query per leaf.

    Returns False on any failure (the first reason is appended to ``reason`` if given).
    """

    def fail(msg: str) -> bool:
        if reason is not None:
            reason.append(msg)
        return False

    fault, pending = structural_fault(tree, problem)
    if fault is not None:
        return fail(fault)
    for k, branches, sets in pending:
        if not _covers(branches, sets, timeout_ms):
            return fail(uncovered_text(k, branches, sets))
    arena = Arena(problem, "u")
    s = z3.Solver()
    if timeout_ms is not None:
        s.set("timeout", timeout_ms)
    s.add(*in_set(arena.adv_flat, arena.adv_sets))
    w_vars = arena.w_vars
    for us, cells in tree.paths():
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
                path = " / ".join(cell_text(lo, hi) for lo, hi in cells)
                what = "a refuting w exists" if r == z3.sat else "Z3 gave up"
                return fail(f"leaf with u = {[[fmt_num(v) for v in row] for row in us]} "
                            f"(cells {path}): {what}")
        finally:
            s.pop()
    return True


def _covers(branches: Sequence[Branch], sets: Sequence[Box | Choices],
            timeout_ms: int | None) -> bool:
    """Whether the union of the closed cells contains the product of ``sets`` (Z3)."""
    ws = [z3.Real(f"cover_w{i}") for i in range(len(sets))]
    slv = z3.Solver()
    if timeout_ms is not None:
        slv.set("timeout", timeout_ms)
    slv.add(*in_set(ws, sets))
    for b in branches:
        slv.add(z3.Or([z3.Or(v < q(a), v > q(c)) for v, a, c in zip(ws, b.lo, b.hi, strict=True)]))
    return slv.check() == z3.unsat


__all__ = ["Adversary", "refute", "verify_dominant", "verify_tree", "worst_case",
           "worst_disturbance"]
