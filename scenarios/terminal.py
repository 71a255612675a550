r"""The terminal sets' invariance, decided by Z3 over the whole set (the premise of the
receding-horizon loop's recursive-feasibility claims, docs/design.md sections "Recursive
feasibility" and "Recursive feasibility of the reactive tier"; paper Sec. 4, "Receding Horizon
Controller").

:func:`prove_terminal_invariant` asks one question of a scenario, in real arithmetic with
exact rationals and the model's matrices exactly as the loop unrolls them
(:func:`synth.smt.symbolic_trace` over ``A_exact, B_exact, C_exact``), over the formulas the
loop itself puts in a window (:meth:`mpc.spec.Spec.window_formula` with no planned steps):

    for every state ``x`` in the terminal set ``S`` (the window formula holds from ``x`` for
    every lead behaviour the assumption allows, the guarantee at ``x`` included) that meets
    the assumption, for every lead move ``al`` in ``W`` after which the assumption still
    holds, and for every rounding of the safe action the code can produce: the safe action
    ``s(x)`` lies in ``U``, ``phi`` holds at ``x`` and at ``x' = A x + B s(x) + C al``, and
    ``x'`` is in ``S`` (the window formula holds from ``x'`` for every admissible lead
    behaviour ``w'`` of its look-ahead).

The membership ``x in S`` is itself universally quantified over the ``M`` look-ahead lead
moves, which puts the negated claim in the exists-forall fragment; Z3 does not decide that
within minutes for ``M = 30`` (tried: the default solver and ``qsat``). The query therefore
uses ``x in S`` through one instance, the lead sequence ``(al, w'_0, ..., w'_{M-2})`` -- the
old look-ahead of which the new one is the shift. Dropping the other instances weakens the
hypothesis, so an ``unsat`` answer still proves the claim for every state of ``S``; a ``sat``
answer is only reported as a counterexample after :func:`synth.exact.verify` has confirmed
exactly that its state is in ``S`` (else the result is "unknown"). The new window's lead
sequence ``w'`` is constrained to meet the assumption; the lead that holds its speed
(``w' = 0``) always does for the families' assumptions (checked: :func:`_zero_lead_admissible`),
so no violation of ``phi`` at ``x'`` is hidden by that constraint.

The negated claim is decided once per branch of the safe action (the branches cover every
state). The safe actions are modelled as the code computes them: for
:class:`~scenarios.specs.GapSpec` full braking ``a_min`` while ``v >= bT`` (the branch is taken
on the exact value), otherwise any input leaving the speed ``rho`` with ``delta v / 2 <= rho <=
2 delta v`` -- the float rounding of ``-(1 - delta) v / T`` moves ``rho`` from ``delta v`` by
at most ``5e-16 v`` (``tests/scenarios/test_terminal.py`` checks the float action against this
model); for :class:`~scenarios.specs.BandSpec` the feedback law ``a = F x + f`` exactly
(``Spec.feedback``), which equals the clipped law ``BandSpec.law`` wherever it is in ``U`` and
does not reverse the car -- both of which the query proves. Float rounding of the band's law
and of the world is outside the claim, as in docs/design.md.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Literal

import z3

from mpc.spec import window_problem
from synth.exact import verify
from synth.smt import holds, in_set, q, symbolic_trace, value_of
from synth.stl import Always, Formula, Implies, read_times

from .specs import DELTA, BandSpec, GapSpec

__all__ = ["TerminalProof", "prove_terminal_invariant"]

Status = Literal["proved", "counterexample", "unknown"]


@dataclass(frozen=True)
class TerminalProof:
    """The answer of :func:`prove_terminal_invariant`.

    ``status``: ``"proved"`` (Z3 found the negated claim unsatisfiable), ``"counterexample"``
    (a state of the set from which the safe action leaves it or breaks ``phi``; ``state``,
    ``lead``, ``action`` and ``next_state`` are its exact numbers, ``reason`` what fails) or
    ``"unknown"`` (``reason`` says why: a timeout, a formula outside what the query encodes,
    or a sat answer whose state :func:`synth.exact.verify` does not confirm in the set).
    ``query`` is the SMT-LIB text that was decided."""

    status: Status
    scenario: str
    family: str
    rate: int  # [Hz] policy frequency
    lookahead: int  # M: the terminal's look-ahead steps
    seconds: float
    reason: str = ""
    state: tuple[Fraction, ...] | None = None
    lead: Fraction | None = None
    action: Fraction | None = None
    next_state: tuple[Fraction, ...] | None = None
    query: str = field(default="", repr=False)

    @property
    def proved(self) -> bool:
        return self.status == "proved"

    def summary(self) -> str:
        """One line: what was decided and the answer."""
        head = (f"{self.scenario} ({self.family}, {self.rate} Hz, look-ahead {self.lookahead}): "
                f"{self.status}")
        if self.status == "counterexample":
            def fmt(xs):
                return "(" + ", ".join(f"{float(c):.6g}" for c in xs) + ")"
            head += (f" at x = {fmt(self.state)}, al = {float(self.lead):.6g}, a = "
                     f"{float(self.action):.6g} -> x' = {fmt(self.next_state)}: {self.reason}")
        elif self.reason:
            head += f": {self.reason}"
        return head + f" [{self.seconds:.2f} s]"


def prove_terminal_invariant(scenario, *, timeout_s: float = 120.0, rounds: int = 50
                             ) -> TerminalProof:
    """Decide, by Z3, that ``scenario``'s terminal set is invariant under its safe action
    against every admissible lead, with ``phi`` kept (module docstring: what exactly is
    quantified). ``scenario``: a :class:`scenarios.library.Scenario`."""
    t0 = time.perf_counter()
    fam, dyn = scenario.family, scenario.dynamics
    spec, sysm = scenario.spec(), scenario.system()
    M = spec.lookahead(sysm)
    base = dict(scenario=scenario.name, family=type(fam).__name__,
                rate=dyn.policy_frequency, lookahead=M)

    def done(status: Status, **kw) -> TerminalProof:
        return TerminalProof(status, **base, seconds=time.perf_counter() - t0, **kw)

    outside = _reads_players(spec, sysm)
    if outside:
        return done("unknown", reason=f"{outside} reads an input or a disturbance: the query "
                                       "encodes state-only guarantees, assumptions and terminals")
    ctx = z3.Context()
    with _in_context(ctx):
        enc = _Query(scenario, spec, sysm, M)
        vacuity = z3.Solver()
        vacuity.add(*enc.hypotheses)
        if vacuity.check() != z3.sat:  # a claim about no state at all proves nothing
            return done("unknown", reason="the hypotheses are unsatisfiable: the set is empty "
                                          "or the model of the safe action admits no input")
        if not _zero_lead_admissible(enc, timeout_s):
            return done("unknown", reason="the lead holding its speed does not meet the "
                                          "assumption: the query's constraint on w' may hide "
                                          "a violation")
        queries = []
        for case in enc.cases:  # the safe action's branches, which cover every state
            answer = _decide(enc, case, timeout_s, rounds, done, queries)
            if answer is not None:
                return answer
        return done("proved", query="\n".join(queries))


def _decide(enc: _Query, case, timeout_s: float, rounds: int, done, queries: list):
    """The negated claim restricted to ``case``: ``None`` when Z3 proves it unsatisfiable
    (its SMT-LIB text appended to ``queries``), else the counterexample or "unknown"."""
    solver = z3.Solver()
    solver.set("timeout", int(timeout_s * 1000))
    solver.add(*enc.hypotheses, case, z3.Not(enc.conclusion))
    pending = list(enc.refinements)
    for _ in range(rounds):
        smt2 = solver.to_smt2()
        answer = solver.check()
        if answer == z3.unsat:
            queries.append(smt2)
            return None
        if answer == z3.unknown:
            return done("unknown", reason=f"Z3: {solver.reason_unknown()}", query=smt2)
        m = solver.model()
        x = tuple(value_of(m, xi) for xi in enc.x)
        w_star = _lead_outside(enc, x, timeout_s)
        if w_star is None:  # x is in the set: confirm independently, then report
            return _counterexample(enc, m, done, smt2)
        # x is not in S: strengthen the hypothesis by an instance of S that excludes it
        # (the hardest-braking lead first, then the look-ahead w* that shows it)
        solver.add(pending.pop()() if pending
                   else holds(enc.window, enc.tail_trace(enc.x, w_star)))
    return done("unknown", reason=f"no decision after {rounds} refinements of the set's "
                                  "instances", query=solver.to_smt2())


# ----------------------------------------------------------------------------- the query


class _Query:
    """The negated claim's parts: ``hypotheses`` (a list) and ``conclusion``."""

    def __init__(self, sc, spec, sysm, M: int):
        self.sc, self.spec, self.sysm, self.M = sc, spec, sysm, M
        fam, dyn = sc.family, sc.dynamics
        probe = window_problem(sysm, spec, 1, None, [0] * sysm.n_x)  # step 0 is free
        self.U, self.W = probe.set_at(sysm.inputs[0], 0), probe.set_at(sysm.disturbances[0], 0)
        self.x = [z3.Real(f"x_{n}") for n in sysm.states]
        self.al = z3.Real("al")
        self.w = [z3.Real(f"w_{t}") for t in range(M)]  # the new look-ahead's lead moves
        self.tail = [[Fraction(v) for v in spec.tail]] * M if M else []
        self.a, action_facts, self.cases = _safe_action(fam, dyn, spec, self.x)
        step = symbolic_trace(sysm, self.x, [[self.a]], [[self.al]])
        self.x1 = [step[n][1] for n in sysm.states]
        self.window = window = spec.window_formula(sysm, 0, 0)  # the loop's, for x_H
        premise, body = (window.lhs, window.rhs) if isinstance(window, Implies) \
            else (None, window)
        old = self.tail_trace(self.x, [self.al] + self.w[:-1])
        new = self.tail_trace(self.x1, self.w)
        assume = spec.assume
        self.refinements = []  # instances of S, built and added when a sat answer needs them
        self.hypotheses = [
            *in_set([self.al], [self.W]), *in_set(self.w, [self.W] * M), *action_facts,
            *([holds(Always(0, 1, assume), step)] if assume is not None else []),
            holds(window, old),  # x in S, at the shifted instance of its look-ahead
        ]
        if premise is not None:
            self.hypotheses.append(holds(premise, new))  # w' meets the assumption
        if M and isinstance(fam, GapSpec) and not fam.assume:
            # x in S, at the lead braking as hard as W and vl >= vl_min allow: every gap row
            # is increasing in the lead's partial sums, which this sequence minimizes at
            # every step at once (so with it, a sat answer's state is in S)
            self.refinements.append(
                lambda: holds(window, self.tail_trace(self.x, self._hardest(dyn))))
        self.premise = premise
        self.conclusion = z3.And(*in_set([self.a], [self.U]), holds(spec.phi, step, 0),
                                 holds(spec.phi, step, 1), holds(body, new))
        self.parts = {"the safe action is outside U": z3.And(*in_set([self.a], [self.U])),
                      "phi fails at x": holds(spec.phi, step, 0),
                      "phi fails at x'": holds(spec.phi, step, 1),
                      "x' is not in the terminal set": holds(body, new)}

    def _hardest(self, dyn) -> list:
        """The hardest-braking lead from ``x`` as Z3 terms: ``al_t = max(lo, (vl_min -
        vl_t) / T)``."""
        T, lo, vmin = Fraction(1, dyn.policy_frequency), self.W.lo, Fraction(dyn.vl_min)
        vl = self.x[self.sysm.states.index("vl")]
        out = []
        for _ in range(self.M):
            al = z3.If(vl + q(T * lo) >= q(vmin), q(lo), (q(vmin) - vl) / q(T))
            out.append(al)
            vl = vl + q(T) * al
        return out

    def tail_trace(self, x0, w):
        if not self.M:
            return {n: [x0[i]] for i, n in enumerate(self.sysm.states)}
        return symbolic_trace(self.sysm, x0, self.tail, [[wi] for wi in w])


def _safe_action(fam, dyn, spec, x) -> tuple[z3.ArithRef, list, list]:
    """The safe action as a Z3 term of the state, the facts that bound its rounding, and its
    branches as conditions that cover every state (decided one by one: faster)."""
    if isinstance(fam, BandSpec):
        (F,), (f,) = spec.feedback
        return z3.Sum([q(Fraction(c)) * xi for c, xi in zip(F, x, strict=True)]) \
            + q(Fraction(f)), [], [z3.BoolVal(True)]
    if isinstance(fam, GapSpec):
        T = Fraction(1, dyn.policy_frequency)
        a_min = Fraction(dyn.a_min)
        bT = -a_min * T
        v, rho = x[1], z3.Real("rho")
        d = Fraction(DELTA)
        a = z3.If(v >= q(bT), q(a_min), z3.If(v >= 0, (rho - v) / q(T), z3.RealVal(0)))
        facts = [z3.Implies(z3.And(v >= 0, v < q(bT)),
                            z3.And(rho >= q(d / 2) * v, rho <= q(2 * d) * v))]
        return a, facts, [v >= q(bT), z3.And(v >= 0, v < q(bT)), v < 0]
    raise TypeError(f"no safe-action model for the spec family {type(fam).__name__}")


def _zero_lead_admissible(enc: _Query, timeout_s: float) -> bool:
    """The lead holding its speed meets the new look-ahead's assumption whenever the
    assumption holds at ``x'`` (so constraining ``w'`` to admissible sequences loses no
    counterexample of ``phi`` at ``x'``): decided by Z3."""
    if enc.premise is None or enc.spec.assume is None:
        return True
    if not enc.W.contains(Fraction(0)):
        return False
    y = [z3.Real(f"y_{n}") for n in enc.sysm.states]
    tr = symbolic_trace(enc.sysm, y, enc.tail, [[Fraction(0)]] * enc.M)
    s = z3.Solver()
    s.set("timeout", int(timeout_s * 1000))
    s.add(holds(enc.spec.assume, tr, 0), z3.Not(holds(enc.premise, tr)))
    return s.check() == z3.unsat


def _lead_outside(enc: _Query, x, timeout_s: float):
    """A look-ahead lead sequence in ``W^M`` under which the window formula fails from the
    exact state ``x`` (``None``: none, ``x`` is in the set)."""
    if not enc.M:
        return None if _in_set(enc, x) else []
    w = [z3.Real(f"u_{t}") for t in range(enc.M)]
    s = z3.Solver()
    s.set("timeout", int(timeout_s * 1000))
    s.add(*in_set(w, [enc.W] * enc.M), z3.Not(holds(enc.window, enc.tail_trace(list(x), w))))
    if s.check() != z3.sat:
        return None
    m = s.model()
    return [value_of(m, wi) for wi in w]


def _counterexample(enc: _Query, m: z3.ModelRef, done, smt2: str) -> TerminalProof:
    """A sat answer: its state confirmed in the set exactly, else "unknown"."""
    x = tuple(value_of(m, xi) for xi in enc.x)
    al = value_of(m, enc.al)
    a = value_of(m, enc.a)
    x1 = tuple(value_of(m, xi) for xi in enc.x1)
    failing = [why for why, part in enc.parts.items() if z3.is_false(m.eval(part, True))]
    if not _in_set(enc, x):
        return done("unknown", reason="Z3 found a state that meets the shifted instance of the "
                                      "set but is not in the set (synth.exact.verify): the "
                                      "instance is too weak", state=x, lead=al, action=a,
                    next_state=x1, query=smt2)
    if failing == ["x' is not in the terminal set"] and _lead_outside(enc, x1, 60.0) is None:
        return done("unknown", reason="Z3's model leaves the set but x' is in it exactly",
                    state=x, lead=al, action=a, next_state=x1, query=smt2)
    return done("counterexample", reason="; ".join(failing), state=x, lead=al, action=a,
                next_state=x1, query=smt2)


def _in_set(enc: _Query, x) -> bool:
    """``x`` in the terminal set, decided exactly: :func:`synth.exact.verify` on the loop's
    window with no planned steps (the look-ahead's lead moves universally quantified), or,
    without a look-ahead, the window formula evaluated at ``x``."""
    if enc.M:
        return verify(window_problem(enc.sysm, enc.spec, 0, None, list(x)), enc.tail)
    window = enc.spec.window_formula(enc.sysm, 0, 0)
    trace = {n: [x[i]] for i, n in enumerate(enc.sysm.states)}
    return z3.is_true(z3.simplify(holds(window, trace)))


def _reads_players(spec, sysm) -> str:
    """The first of the guarantee, the assumption and the terminal that reads an input or a
    disturbance ('' when none does)."""
    players = set(sysm.inputs) | set(sysm.disturbances)
    for name, phi in (("the guarantee", spec.guarantee), ("the assumption", spec.assume),
                      ("the terminal", spec.terminal)):
        if isinstance(phi, Formula) and any(set(p.signals) & players for p in read_times(phi)):
            return name
    return ""


class _in_context:
    """Make ``ctx`` z3's default context for the block (restored after)."""

    def __init__(self, ctx: z3.Context):
        self.ctx = ctx

    def __enter__(self):
        self.saved = z3.z3._main_ctx
        z3.z3._main_ctx = self.ctx

    def __exit__(self, *exc):
        z3.z3._main_ctx = self.saved
        return False
