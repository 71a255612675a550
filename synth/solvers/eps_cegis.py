"""eps-cegis: the paper's Alg. 2 (ModifiedCEGIS) with WithoutRefuted (Alg. 3).

Each counterexample ``w*`` removes infinity-norm boxes of radius ``(eps + |rho(u, w*)|) / L_u``
around inputs it refutes (the radius of the proof of Lemma 2; docs/design.md). Sound,
eps-complete, terminating:

* **Soundness** (Thm. "Soundness"): verdict "dominant" means ``phi`` holds for every ``w`` in
  ``W``; the returned controls (exact rationals, ``controls_exact``) pass an independent exact
  Z3 check first (:func:`synth.oracles.verify_dominant`, unless the caller checks them itself).
* **eps-completeness** (Thm. "eps-Completeness", Lemma 2): "none" only when no controller has
  worst-case robustness ``>= eps``: every removed box lies where ``rho(., w*) < eps`` for a
  counterexample ``w*`` found. Box radii come from the exact robustness (Fractions), so this
  holds at any scale of the numbers.
* **Termination** (Lemma 1, Thm. 1): every candidate gets a box of radius at least ``R_min =
  eps / L_u`` and later candidates lie outside all boxes, so candidates are pairwise ``R_min``
  apart in the bounded ``U^H``: at most ``N_U`` of them, the packing number;
  ``SynthResult.oracle_call_bound`` states the resulting bound on oracle calls, plus a few
  calls per hint (see :func:`eps_cegis`).
* **Optimality** (optimal eps-CEGIS, issue 18): with an objective ``J``
  (:mod:`synth.objective`), the candidate oracle is a minimization (Z3 ``Optimize``, exact in
  linear real arithmetic) of ``J`` over the same constraints. A "dominant" answer then has
  ``J(u) <= OPT_eps``, the least cost of a controller with worst-case robustness ``>= eps``;
  soundness, eps-completeness and the oracle-call bound are unchanged. Proof: docs/design.md,
  section "Optimal eps-CEGIS".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import z3

from ..arena import Arena, Budget, Session
from ..arena import candidate_solver as _candidate_solver
from ..arena import check as _check
from ..arena import exact_seq as _exact_seq
from ..arena import initial_counterexample as _initial_counterexample
from ..arena import model_ctrl as _model_ctrl
from ..arena import set_dominant as _set_dominant
from ..errors import InputError, SynthError
from ..oracles import Adversary
from ..results import SolveOptions, SynthResult, Verdict
from ..smt import at_least, in_set, q
from ..systems import Choices
from ..validate import check_options_int, check_options_seq

CANDIDATE_MODES = ("all", "latest", "none")
_SCREEN_MARGIN = 1e-6  # float robustness above this is taken as "not refuted" (see the loop)


@dataclass(frozen=True, kw_only=True)
class EpsCegisOptions(SolveOptions):
    """The tuning of eps-cegis. Every choice keeps soundness, eps-completeness and the
    termination bound.

    candidate : {"all", "latest", "none"}
        Which counterexamples the candidate query must beat with margin eps: "all" (the
        default; Raman et al.'s memory), "latest" (Alg. 2 line 6), "none" (the boxes alone).
        "latest" can prove "none" only by covering U with boxes, exponential in H * n_u (a
        game z3-direct refutes in 0.02 s ran into every timeout); ``scripts/bench/games.py``
        measures "all" as the faster default (BENCHMARKS.md).
    hints : sequence of (H, n) arrays
        Controller sequences tried as the first candidates, in order (a receding-horizon loop
        passes its preferred and its previous plan). Refuted hints get boxes like any
        candidate, so the guarantees are unchanged.
    warm : sequence of (H, m) arrays
        Opponent sequences used as the first counterexamples instead of a sample of W (any
        element of W is a sound counterexample).
    max_calls : int, optional
        A deterministic budget: at most this many oracle calls, then "unknown".
    session : Session, optional
        Encodings shared with earlier problems of the same structure
        (:func:`synth.arena.structure_key`), as a receding-horizon loop uses.
    reverify, worst_case_robustness : see :class:`synth.results.SolveOptions`.
    """

    candidate: str = "all"
    hints: Sequence = ()
    warm: Sequence = ()
    max_calls: int | None = None
    session: Session | None = None

    def __post_init__(self) -> None:
        if self.candidate not in CANDIDATE_MODES:
            raise InputError(f"candidate must be {' or '.join(map(repr, CANDIDATE_MODES))}, "
                             f"got {self.candidate!r}")
        if self.max_calls is not None:
            check_options_int("max_calls", self.max_calls)
        check_options_seq("hints", self.hints)
        check_options_seq("warm", self.warm)


def solve_eps_cegis(arena: Arena, eps: Fraction, budget: Budget, res: SynthResult,
                    options: EpsCegisOptions, seed: int) -> None:
    """Run :func:`_eps_cegis` with ``options``."""
    o = options
    _eps_cegis(arena, eps, budget, res, candidate=o.candidate, seed=seed, hints=o.hints,
               warm=o.warm)


class _Lazy:
    """A solver built on first use: constraints added before that are kept until then (a hint
    that wins never pays for the candidate solver's encoding)."""

    def __init__(self, build):
        self._build, self._solver, self._pending = build, None, []

    def add(self, *constraints) -> None:
        if self._solver is None:
            self._pending.extend(constraints)
        else:
            self._solver.add(*constraints)

    def __getattr__(self, name):
        if self._solver is None:
            self._solver = self._build()
            self._solver.add(*self._pending)
        return getattr(self._solver, name)


def _optimizing_solver(arena: Arena, objective):
    """The candidate solver of optimal eps-CEGIS: the inputs' sets, the objective's terms
    over the nominal run (``|l| <= t``, :meth:`~synth.objective.Objective.encode_nominal`)
    and ``minimize J``; guards and boxes are added as to the plain candidate solver."""
    opt = z3.Optimize()
    opt.add(*in_set(arena.ctrl_flat, arena.ctrl_sets))
    cost, side = objective.encode_nominal(arena.problem, arena.u_vars)
    opt.add(*side)
    opt.minimize(cost)
    return opt


def _snap_to_corner(arena: Arena, u, w: list[Fraction]) -> list[Fraction]:
    """A counterexample that refutes ``u`` at least as much as ``w``: each box coordinate of
    ``w`` is moved in turn to the bound of its set that lowers the (float) robustness, and
    the result is kept only if its *exact* robustness is ``<= rho(u, w)`` (so it refutes
    ``u``, ``rho <= 0``, and its box is at least as large). Any element of W is a sound
    counterexample; this one removes more inputs per guard and box."""
    best = list(w)
    r_best = arena.rho(u, best)
    if not math.isfinite(r_best):
        return w
    for i, st in enumerate(arena.adv_sets):
        if isinstance(st, Choices) or st.lo == st.hi:
            continue
        for v in (st.lo, st.hi):
            if v == best[i]:
                continue
            trial = best[:i] + [v] + best[i + 1:]
            r = arena.rho(u, trial)
            if r < r_best:
                best, r_best = trial, r
    if best == w or arena.rho_exact(u, best) > arena.rho_exact(u, w):
        return w
    return best


def _eps_cegis(arena: Arena, eps: Fraction, budget: Budget, res: SynthResult, *,
               candidate: str, seed: int, hints: Sequence = (), warm: Sequence = ()) -> None:
    """Alg. 2 with WithoutRefuted (Alg. 3); see :func:`solve` for the options.

    Soundness: "dominant" only after the adversary (an exact Z3 query) finds no refutation of
    the candidate, re-verified independently by :func:`_finish_dominant`. eps-completeness
    (Lemma 2): every removed box is centered at an input ``u`` refuted (up to eps) by a stored
    counterexample ``w`` and has the radius :meth:`Arena.radius` of the *exact* ``rho(u, w)``,
    so every input in it has ``rho(., w) < eps``; a candidate query asks for an input outside
    every box (and, per ``candidate``, with ``rho >= eps`` against stored counterexamples), so
    "none" leaves out no input of worst-case robustness ``>= eps``. With ``candidate="all"``
    (the default) an unsat candidate query proves "none" directly: a controller ``u`` with
    worst-case robustness ``>= eps`` has ``rho(u, w*_j) >= eps`` for every stored ``w*_j``
    (all lie in W), so it satisfies every guard, and it lies in no removed box (each box has
    ``rho(., w) < eps`` for its own ``w`` in W); it would be a model.

    Counterexamples are pushed towards corners of W (:func:`_snap_to_corner`): the oracle's
    ``w`` is replaced by one whose *exact* robustness against the candidate is no larger, so
    it still refutes the candidate and its box is no smaller; soundness, eps-completeness and
    the bound below are unchanged (the snapping is evaluated exactly, outside Z3, and makes
    no oracle call). Measured on 150 random games of ``scripts/bench/games.py``: half the
    oracle calls of the oracle's own ``w``.

    Oracle-call bound (Lemma 1, Thm. 1, plus the hints). Call a box a *packing box* when its
    center was returned by the candidate solver: such a center lies outside every earlier box,
    and every box has radius ``>= R_min = radius(0, eps)`` (its exact ``rho`` is ``<= 0``: a
    lazy box needs it, an adversary's ``w`` refutes ``u``), so packing-box centers are pairwise
    ``R_min`` apart: at most ``N_U`` (:meth:`Arena.packing_number`). A hint may lie inside
    earlier boxes, so its box is outside the argument; hints are counted separately. A
    candidate round costs 1 candidate query + at most 1 adversary query and leaves one packing
    box; a hint costs at most 1 adversary query; the last round costs 1 (an unsat candidate
    query) or 2 (a dominant candidate, which is itself ``R_min`` from every packing-box
    center, so there are at most ``N_U - 1`` boxes then). Hence ``oracle_calls <= 2 N_U + 1 +
    len(hints)``; this is ``res.oracle_call_bound``.

    Optimal eps-CEGIS: with an objective ``J`` the candidate query minimizes ``J`` over the
    same guards and boxes (:func:`_optimizing_solver`) and a winning hint is only an
    incumbent, returned when the query's optimum is no cheaper or the query is infeasible.
    A "dominant" answer then has ``J(u) <= OPT_eps``, the least cost of a controller of
    worst-case robustness ``>= eps``: such a controller satisfies every guard and lies in no
    box (the argument above), so it is feasible for every candidate query. "none" and the
    bound are unchanged (the packing argument does not depend on which feasible point a query
    returns). Proof: docs/design.md, section "Optimal eps-CEGIS".

    (WithoutRefuted is run lazily: a box only around each refuted candidate, from the stored
    counterexamples before the oracle is asked. Running Alg. 3 to completion per
    counterexample, an optimizing adversary and box growth were measured slower everywhere
    and were removed; BENCHMARKS.md, "Synthesis".)
    """
    if candidate not in CANDIDATE_MODES:
        raise SynthError(f"candidate must be one of {', '.join(map(repr, CANDIDATE_MODES))}, "
                         f"got {candidate!r}")
    n_u = arena.packing_number(eps)
    per_box, per_hint = 2, 1  # a candidate query + an adversary query; an adversary query
    res.oracle_call_bound = per_box * n_u + 1 + per_hint * len(hints)
    # With a session, hints are checked by its shared solver (no encoding per solve); the
    # search's candidates by an encoding of this problem with its numbers folded in, built
    # on first use (measured: the shared solver, whose x0 and past are variables, is 2-80x
    # slower on the hard queries of a search).
    shared = Adversary(arena) if arena.session is not None else None
    own: list[Adversary] = []
    full: list = []  # the trace over symbolic u and w, built once when first needed

    def full_trace():
        if not full:
            full.append(arena.sym_trace(arena.ctrl_flat, arena.adv_flat))
        return full[0]

    def adv(u, from_hint):
        if shared is not None and from_hint:
            return shared(u, budget, res)
        if not own:
            own.append(Adversary(arena, shared=False, trace=full_trace()))
        return own[0](u, budget, res)

    # With an objective (of the system's inputs only: not for env-dominant) the candidate
    # query minimizes it (optimal eps-CEGIS); a winning hint is then only an incumbent that
    # ends the search when no candidate is cheaper (docs/design.md, "Optimal eps-CEGIS").
    objective = arena.problem.objective if arena.controller == "u" else None
    cand = _Lazy(lambda: _optimizing_solver(arena, objective) if objective is not None
                 else _candidate_solver(arena))  # built when a candidate is first asked for
    incumbent: list = []  # [(u, J(u))]: the cheapest dominant hint so far

    def cost(u):
        return objective.evaluate(arena.problem, u)

    def win(u, why: str = "") -> None:
        _set_dominant(arena, res, u)
        if objective is not None:
            res.objective = cost(u)
            res.reason = why or (f"objective {res.objective}: the least over the candidate "
                                 "region, so no more than that of any controller of "
                                 "worst-case robustness >= eps (optimal eps-CEGIS)")
    counter: list[list[Fraction]] = []      # counterexamples w*, exact
    guards: list[z3.BoolRef] = []           # guard j: rho(u, w*_j) >= eps
    encoded: set[int] = set()
    counter_np: list[np.ndarray] = []

    def add_counterexample(w):
        counter.append(w)
        counter_np.append(np.array([float(x) for x in w]))
        guards.append(z3.Bool(f"cex{len(guards)}"))

    # Guards share one encoding: at_least(phi, trace(u, w), eps) over symbolic u and w, built
    # once, with each w*_j substituted (Z3's substitute; measured on car following H = 15..25:
    # 1.3-1.7x faster searches than a Python encoding per guard, neutral on small games).
    template: list = []

    def guard_formula(j):
        if not arena.adv_flat or (not encoded and not full):
            # the first guard of a search that has no full trace yet: built directly
            return at_least(arena.phi, arena.sym_trace(arena.ctrl_flat, counter[j]), eps)
        if not template:
            template.append(at_least(arena.phi, full_trace(), eps))
        return z3.substitute(template[0], *[(v, q(c)) for v, c in
                                            zip(arena.adv_flat, counter[j], strict=True)])

    def encode_guards(active):
        # A guard's formula copy is built only when a candidate query first needs it (a hint
        # that wins never pays for the candidate solver's encodings).
        for j in active:
            if j not in encoded:
                cand.add(z3.Implies(guards[j], guard_formula(j)))
                encoded.add(j)

    def add_box(center, rho_value, w):
        # rho_value is exact (Arena.rho_exact): the radius needs no float margin (Lemma 2)
        r = arena.radius(rho_value, eps)
        cand.add(arena.outside_box(center, r))
        res.boxes.append((np.array([float(c) for c in center]), float(r)))
        res.boxes_exact.append((tuple(center), r, tuple(w)))

    for w in [_exact_seq(arena, w, arena.adv_sets, "warm") for w in warm] or \
            [_initial_counterexample(arena, seed)]:
        add_counterexample(w)
    pending = [_exact_seq(arena, h, arena.ctrl_sets, "hint") for h in hints]
    while True:
        budget.charge(res)
        # A hint inside a removed box is still tried: the box only says rho < eps there, and
        # a hint may win with a smaller margin (it is checked exactly like any candidate).
        u = pending.pop(0) if pending else None
        from_hint = u is not None
        if u is None:
            n = len(guards)
            active = list(range(n)) if candidate == "all" else [n - 1] if candidate == "latest" \
                else []
            encode_guards(active)
            res.oracle_calls += 1
            if _check(cand, budget, *(guards[j] for j in active)) == z3.unsat:
                if incumbent:
                    win(incumbent[0][0], "the cheapest winning hint; no candidate remains, so no "
                                         "controller has worst-case robustness >= eps")
                    return
                res.verdict = Verdict.NONE
                # the query holds the initial counterexamples (a sample of W, or the warm
                # ones) and those the oracle found (res.counterexamples): say both
                found = len(res.counterexamples)
                which = {"all": f"all {len(active)} counterexamples ({len(active) - found} "
                                f"initial, {found} found)",
                         "latest": "the latest counterexample"}.get(
                             candidate, "the boxes' counterexamples")
                res.reason = (f"no input outside the {len(res.boxes)} removed box(es) reaches "
                              f"robustness >= eps = {float(eps):g} against {which}, so none "
                              f"has worst-case robustness >= eps (Lemma 2)")
                return
            u = _model_ctrl(arena, cand)
            if incumbent and incumbent[0][1] <= cost(u):
                win(incumbent[0][0], f"objective {incumbent[0][1]} of a winning hint: at most the "
                                     "least over the candidate region, so optimal (optimal "
                                     "eps-CEGIS)")
                return
        elif incumbent and cost(u) >= incumbent[0][1]:
            continue  # a hint no cheaper than a winning one cannot improve on it
        res.iterations += 1
        # Lazy WithoutRefuted: a stored counterexample that already refutes u (up to eps) gives
        # its box without an oracle call. A hint is dropped only when it is refuted outright
        # (rho < 0): it may be dominant with a margin below eps.
        if (len(counter) > 1 or from_hint) and (from_hint or candidate != "all"):
            # floats pick the most refuting stored counterexample; the decision and the box
            # use its exact robustness
            rhos = [arena.rho(u, w) for w in counter_np]
            j = int(np.argmin(rhos))
            # The exact value only where a refutation is possible: a float well above 0 means
            # no stored counterexample refutes u, and skipping the exact check is always
            # safe -- the oracle then decides (a wrong float only costs that call).
            if rhos[j] <= _SCREEN_MARGIN:
                rho_j = arena.rho_exact(u, counter[j])
                # rho <= 0 also for candidates: a box for 0 < rho < eps would be smaller than
                # R_min = eps / L_u, which breaks the packing argument (Lemma 1) and the bound
                refuted = rho_j < 0 if from_hint else rho_j <= 0
                if refuted and arena.radius(rho_j, eps) > 0:
                    add_box(u, rho_j, counter[j])
                    continue
        w = adv(u, from_hint)
        if w is None and objective is not None and from_hint:
            incumbent[:] = [(u, cost(u))]  # cheaper than any earlier one (see above)
            continue
        if w is None:
            win(u)
            return
        w = _snap_to_corner(arena, u, w)
        add_counterexample(w)
        res.counterexamples.append(counter_np[-1])
        add_box(u, arena.rho_exact(u, w), w)


__all__ = ["EpsCegisOptions", "solve_eps_cegis"]
