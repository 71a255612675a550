"""The reactive tier (verdict "reactive"): the first move of a verified affine causal strategy
``u_k = v_k + K_k . w_<k`` over the window (Sec. 4's causal strategies in the affine class of
:mod:`synth.solvers.affine`). The loop applies only the first move; the rest of the strategy is the
proof that a causal continuation exists. Its candidates, cheapest first, sit at two places of
the tier order (:func:`mpc.tiers.order.tier_order`):

* :class:`FeedbackTier`, before the open-loop tier when the spec has a feedback law
  (``Spec.feedback``, its reactive goal: the platoon's): (1) the *continuation* of the last
  reactive step's strategy -- its rows one step later, the disturbance just observed folded
  into the offsets, and a last planned row playing the feedback law ``u = F x + f`` on the
  predicted state (the causal analogue of the shifted plan, one exact check); (2) the
  feedback law on every planned row (the reactive analogue of the safe plan);
* :class:`SearchTier`, after the open-loop tier: the registry's affine strategy solver
  (:func:`synth.solvers.affine.solve_affine`, eps-complete CEGIS over the strategy's parameters)
  within the step's call and time budget.

A strategy's numbers are rounded to multiples of ``2**-20`` (short denominators: the exact
check then takes ~20 ms instead of ~100 ms), its first move to the nearest float, and that
rounded strategy is what :func:`synth.exact.certify_affine` checks; only if the rounding breaks
it is the exact strategy with the float first move checked instead
(:func:`mpc.strategy.certify_strategy`). The certified strategy is the one continued at the
next step. With a terminal set robustly invariant under the feedback law, a certified reactive
step makes the continuation certifiable at the next step (proof: docs/design.md, section
'Recursive feasibility of the reactive tier').

With an objective (``step.problem.objective``, the spec's ``Spec.objective`` over the
window's planned steps) the reactive tiers *choose*: :class:`FeedbackTier` first asks
:func:`synth.linear.robust_affine` for the objective-best affine strategy over the whole
disturbance set (one HiGHS LP over ``(v, K)`` by LP duality, margin ``eps``; its optimum is no
worse than any affine strategy of worst-case robustness ``>= eps``, up to the LP's
tolerance) and certifies it exactly like any strategy; only when that finds nothing
certifiable (the window outside the LP's fragment, the LP infeasible, the floats failing the
exact check) are the continuation and the feedback law tried -- an infeasible LP means no
affine strategy has margin ``eps``, so they are then the incumbents that eps-CEGIS would
return too. :class:`SearchTier` passes them as warm starts (incumbents) to the objective's
affine search (:func:`synth.solvers.affine.solve_affine`: the same LP fast path, then optimal
eps-CEGIS in theta). Without an objective nothing changes.

Branching (``RHCConfig.reactive_depth = D >= 1``): when no affine chain is certified,
:class:`SearchTier` asks the same solver for trees of affine nodes of depth ``1 .. D`` (the
class ``T_d`` of :mod:`synth.solvers.affine_tree`, Sec. 4's causal strategies as trees,
split at the midpoints of the window's first ``d`` free disturbance coordinates: the current
step's first), each with ``max_calls`` oracle calls and what is left of the step's clock,
and stops at the first certified one. The executed steps have one-point cells, so the node of
the first planned step is unique and its move is applied (no disturbance of this step is
observed yet). The tree is certified path by path (:func:`mpc.strategy.certify_tree`) and
recorded with its ``depth``; the next step's continuation is the chain of the branch the
observed disturbance took (:meth:`mpc.strategy.Played.rows`), none when the subtree still
branches (the step then re-solves; every applied move has its own certificate, so that is
sound, only recursive feasibility is not claimed: docs/design.md, section 'Recursive
feasibility of branching strategies').

Choosing (objective and ``reactive_depth >= 1``): when the open-loop tier certified a plan,
the loop asks :meth:`SearchTier.rival` for one certified strategy -- :func:`branch_plans` (a
tree of ``T_1`` whose two paths are :func:`synth.linear.robust_plan` plans, one per half of
the current step's split coordinate), else :meth:`SearchTier.run` -- and applies the cheaper
of the two along the nominal run (docs/design.md, section "Choosing between a plan and a
strategy").

Z3's nested-quantifier query (:func:`synth.solvers.nested.nested_query`) would also prove
that a first move has a causal continuation, but it is several times slower on the platoon windows
(BENCHMARKS.md) and returns no strategy to continue, so the loop does not use it.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterable, Iterator

import numpy as np

import synth
from synth.exact import exact_value
from synth.linear import robust_affine, robust_plan
from synth.results import GameKind
from synth.solvers import registry
from synth.solvers.affine_tree import AffineEncoder
from synth.solvers.base import Offer
from synth.systems import Box, single_value

from ..records import Certificate, Decision
from ..strategy import (
    Played,
    Rejected,
    certify_strategy,
    certify_tree,
    chain_rows,
    continuation,
    fixed_rows,
    strategy_json,
    tree_depth,
    tree_json,
    tree_plan,
    with_feedback,
)
from .base import Candidate, Failed, Failure, Outcome, Step, Won

ROUNDING_SLACK = 2.0**-13

#: A strategy to check: what it is, its label in the record's text, and ``(v, K)``.
Attempt = tuple[Candidate, str, tuple[list, list]]


class FeedbackTier:
    """The continuation and the feedback law (module docstring)."""

    decision = Decision.REACTIVE

    def run(self, step: Step) -> Outcome:
        attempts = self.attempts(step)
        if step.problem.objective is not None:
            attempts = itertools.chain(optimal_attempt(step), attempts)
        return certify_attempts(step, attempts)

    def attempts(self, step: Step) -> Iterator[Attempt]:
        sysm, spec, w, h = step.system, step.spec, step.window, step.history
        k, N, tail = step.k, step.problem.horizon, step.plans.tail
        cont = continuation(sysm, step.memory.played, k - w.hp, k, N, h.us, h.ws, tail,
                            w.x_start, w.past_w, spec.feedback)
        if cont is not None:
            yield Candidate.CONTINUED, "continued the last strategy", cont
        v, K = fixed_rows(sysm, w.past_u, N, tail)
        yield (Candidate.FEEDBACK, "the feedback law",
               with_feedback(sysm, spec.feedback, v, K, w.x_start, w.past_w))


def optimal_attempt(step: Step) -> Iterator[Attempt]:
    """The objective-best affine strategy of the window by :func:`synth.linear.robust_affine`
    (one LP; nothing when the window is outside its fragment or the LP is infeasible)."""
    step.calls += 1
    # slack 2**-13 (~1e-4) on every row: the strategy rounded to multiples of 2**-20 (the
    # certificate's short denominators, mpc.strategy.certify_strategy) then still passes
    got = robust_affine(step.problem, step.config.eps, slack=ROUNDING_SLACK)
    if got is not None:
        yield Candidate.OPTIMAL_STRATEGY, "the objective-best affine strategy", got


class SearchTier:
    """The affine strategy solver within what is left of the step's budget: the affine
    chains (``T_0``) first, then trees of affine nodes of depth ``1 .. reactive_depth`` while
    the clock lasts and nothing shallower was certified (module docstring, "Branching")."""

    decision = Decision.REACTIVE

    def __init__(self, max_depth: int = 0) -> None:
        self.solver = registry.for_game(GameKind.AFFINE, "affine")  # the affine strategies
        self.max_depth = max_depth

    def run(self, step: Step) -> Outcome:
        failures: list[Failed] = []
        for out in self._depths(step):
            failures += out.failures
            if out.won is not None:
                return Outcome(tuple(failures), out.won)
        return Outcome(tuple(failures))

    def rival(self, step: Step, warm: list) -> Outcome:
        """The reactive candidate the loop weighs against a certified open-loop plan by the
        objective (:meth:`mpc.loop.RecedingHorizon.act`; docs/design.md, section 'Choosing
        between a plan and a strategy'): the branch plans (:func:`branch_plans`, two LPs
        and one exact check, warm-started from the full-window rows ``warm``), else
        :meth:`run`'s first certified strategy within what is left of the step's clock."""
        first = branch_plans(step, warm)
        if first.won is not None:
            return first
        rest = self.run(step)
        return Outcome(first.failures + rest.failures, rest.won)

    def _depths(self, step: Step) -> Iterator[Outcome]:
        """The outcome of each depth in turn, while the clock lasts and the window has a
        coordinate left to split."""
        for depth in range(self.max_depth + 1):
            if step.left() <= 0:
                what = "no time left" if depth == 0 else f"no time left for depth {depth}"
                yield Outcome((Failed(self.decision, Failure.TIME, what,
                                      label=_label(depth) if depth else ""),))
                return
            if depth > splittable(step.problem):
                return  # no coordinate left to split: T_depth is T_(depth-1)
            yield self._solve(step, depth)

    def _solve(self, step: Step, depth: int) -> Outcome:
        cfg = step.config
        # a winning strategy is all the step needs (the open-loop tier has its own solver)
        options = self.solver.options_from(Offer(max_calls=cfg.max_calls, winner_only=True))
        options = dataclasses.replace(options, depth=depth)
        if step.problem.objective is not None and step.spec.feedback is not None:
            # the continuation and the feedback law warm-start the objective's search
            hints = tuple((v, K) for _, _, (v, K) in FeedbackTier().attempts(step))
            options = dataclasses.replace(options, hints=hints)
        res = self.solver.solve(step.problem, GameKind.AFFINE, cfg.eps, timeout_s=step.left(),
                                options=options)
        step.calls += res.oracle_calls
        label = _label(depth)
        if res.tree is None:
            return Outcome((Failed(self.decision, Failure.of_result(res),
                                   f"{res.verdict} ({res.reason})",
                                   label=label if depth else ""),))
        if res.tree.is_chain():
            attempt = (Candidate.AFFINE, f"affine strategy, {res.verdict}",
                       chain_rows(res.tree, step.system.n_w))
            return certify_attempts(step, [attempt])
        return certify_tree_attempt(step, res.tree, f"{label}, {res.verdict}")


def _label(depth: int) -> str:
    return "affine strategy" if depth == 0 else f"tree of affine nodes of depth {depth}"


def splittable(problem) -> int:
    """The coordinates a tree of :mod:`synth.solvers.affine_tree` can split in ``problem``:
    free interval disturbance coordinates of steps ``0 .. H-2`` (the deepest useful depth)."""
    n = 0
    for t in range(problem.horizon - 1):
        for name in problem.system.disturbances:
            s = problem.set_at(name, t)
            n += isinstance(s, Box) and single_value(s) is None
    return n


def branch_plans(step: Step, warm: list) -> Outcome:
    """A tree of ``T_1`` made of two open-loop plans: one first move, then, on each closed
    half of the current step's first free interval disturbance coordinate (the split of
    :class:`synth.solvers.affine_tree.AffineEncoder` at depth 1, at its midpoint), a plan
    for the rest of the window -- "go if the target-lane car did not close the gap, else
    abort" when that coordinate is its acceleration. The nominal half (the first listed
    closed cell holding the objective's nominal value, the branch the tree takes when that
    value is observed) gets :func:`synth.linear.robust_plan`'s objective-best plan over the
    window restricted to it, from each of the rows ``warm`` (full-window rows, cheapest
    first) while the clock lasts, as exact rows; its first move, rounded to the applied
    float, is fixed in the other half, which gets ``robust_plan``'s plan from "that move,
    then the safe maneuver", else from the nominal half's plan (going on there too), else
    that maneuver itself. Candidates only: the tree is
    certified path by path (:func:`certify_tree_attempt`), and its cost is recomputed
    exactly along the nominal run by the caller (:func:`mpc.strategy.nominal_cost`)."""
    label = "branch plans"
    problem, hp, H = step.problem, step.window.hp, step.config.horizon
    sysm = step.system

    def fail(detail: str) -> Outcome:
        return Outcome((Failed(Decision.REACTIVE, Failure.NOTHING, detail,
                               candidate=Candidate.BRANCH_PLANS, label=label),))

    if problem.objective is None or splittable(problem) < 1:
        return fail("no disturbance coordinate to branch on")
    enc = AffineEncoder(problem, 1)
    j = enc.split[0]
    if j // sysm.n_w != hp:
        return fail("the current step has no free interval disturbance to branch on")
    name, mid = sysm.disturbances[j % sysm.n_w], enc.mid[j]
    cell = problem.set_at(name, hp)
    nominal = problem.objective.nominal_disturbances(problem)
    first = 0 if nominal[hp][j % sysm.n_w] <= mid else 1  # lower half listed first
    halves = (Box(cell.lo, mid), Box(mid, cell.hi))
    objective = problem.objective  # priced at the whole problem's nominal values
    if name not in dict(objective.nominal):
        objective = dataclasses.replace(
            objective, nominal=(*objective.nominal, (name, nominal[hp][j % sysm.n_w])))

    def half(b: int, fixed=None):
        bounds = {**problem.step_bounds, (name, hp): halves[b]}
        bounds.update(fixed or {})
        out = problem.replace(step_bounds=bounds, objective=objective)
        if objective.nominal_disturbances(out) != nominal:
            out = out.replace(objective=problem.objective)  # (a proposal only)
        return out

    nominal_half, best = half(first), None
    for rows in warm:
        if step.left() <= 0:
            if best is None:
                return Outcome((Failed(Decision.REACTIVE, Failure.TIME, "no time left",
                                       candidate=Candidate.BRANCH_PLANS, label=label),))
            break
        step.calls += 1
        plan = robust_plan(nominal_half, rows)
        if plan is not None:
            cost = problem.objective.evaluate(problem, plan)
            if best is None or cost < best[0]:
                best = (cost, plan)
    if best is None:
        return fail("no warm start gives a plan for the nominal half (synth.linear."
                    "robust_plan)")
    go = [list(r) for r in best[1]]
    u0 = step.plans.clip(np.array([[float(c) for c in go[hp]]]))[0]
    go[hp] = [exact_value(float(c)) for c in u0]
    fixed = {(n, hp): Box(c, c) for n, c in zip(sysm.inputs, go[hp], strict=True)}
    abort = [list(r) for r in step.full(step.plans.then_safe(step.x, u0, H))]
    other_half, rests = half(1 - first, fixed), []
    for rows in (abort, go):  # abort, or go on in the other half too
        if step.left() <= 0:
            break
        step.calls += 1
        plan = robust_plan(other_half, rows)
        if plan is not None:
            rests.append(plan)
            break
    failures: list[Failed] = []
    for rest in rests + [abort]:
        if step.left() <= 0:  # the step's clock: no exact check started after it ran out
            failures.append(Failed(Decision.REACTIVE, Failure.TIME, "no time left",
                                   candidate=Candidate.BRANCH_PLANS, label=label))
            break
        rows = {first: go, 1 - first: [list(r) for r in rest]}
        v = [{node: list(rows[node[0] if node else first][t]) for node in enc.nodes[t]}
             for t in range(enc.H)]
        K = [{node: [{} for _ in sysm.inputs] for node in enc.nodes[t]} for t in range(enc.H)]
        out = certify_tree_attempt(step, enc.tree(v, K), label,
                                   candidate=Candidate.BRANCH_PLANS)
        failures += out.failures
        if out.won is not None:
            return Outcome(tuple(failures), out.won)
    return Outcome(tuple(failures))


def certify_tree_attempt(step: Step, tree, label: str,
                         candidate: Candidate = Candidate.AFFINE) -> Outcome:
    """A tree of affine nodes from the search, its first move the applied float, certified
    path by path (:func:`mpc.strategy.certify_tree`; one oracle call)."""
    w = step.window
    step.calls += 1
    try:
        got = certify_tree(step.problem, step.assumption, tree, w.past_w, step.system.n_u,
                           step.plans.clip, step.verify_timeout)
    except synth.SolverTimeout as exc:
        return Outcome((Failed(Decision.REACTIVE, Failure.of_stop(exc.stop),
                               f"exact check timed out ({exc})", candidate=candidate,
                               label=label),))
    if isinstance(got, Rejected):
        return Outcome((Failed(Decision.REACTIVE, got.failure, got.detail,
                               candidate=candidate, label=label),))
    tree, sat = got
    cert = Certificate.of(w.x_start, w.past_u, w.past_w, controls=None,
                          assumption_satisfiable=sat, strategy={"tree": tree_json(tree)},
                          depth=tree_depth(tree))
    plan = tree_plan(tree, w.past_w, step.config.horizon)
    return Outcome((), Won(candidate, plan[0].copy(), plan, cert, note=label,
                           played=Played(step.k - w.hp, None, None, tree=tree)))


def certify_attempts(step: Step, attempts: Iterable[Attempt]) -> Outcome:
    """The first attempt whose strategy passes the exact check (one oracle call each), and
    the failures before it."""
    failures = []
    w, cfg = step.window, step.config
    for candidate, label, (v, K) in attempts:
        step.calls += 1
        try:
            got = certify_strategy(step.problem, step.assumption, v, K, w.past_w,
                                   step.system.n_u, step.plans.clip, step.verify_timeout)
        except synth.SolverTimeout as exc:
            failures.append(Failed(Decision.REACTIVE, Failure.of_stop(exc.stop),
                                   f"exact check timed out ({exc})", candidate=candidate,
                                   label=label))
            continue
        if isinstance(got, Rejected):
            failures.append(Failed(Decision.REACTIVE, got.failure, got.detail,
                                   candidate=candidate, label=label))
            continue
        (v, K), sat = got
        cert = Certificate.of(w.x_start, w.past_u, w.past_w, controls=None,
                              assumption_satisfiable=sat, strategy=strategy_json(v, K),
                              depth=0)
        plan = np.array([[float(c) for c in row] for row in v[w.hp:w.hp + cfg.horizon]])
        return Outcome(tuple(failures), Won(candidate, plan[0].copy(), plan, cert, note=label,
                                            played=Played(step.k - w.hp, v, K)))
    return Outcome(tuple(failures))


__all__ = ["FeedbackTier", "SearchTier", "branch_plans", "certify_attempts", "certify_tree_attempt",
           "splittable"]
