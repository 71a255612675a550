r"""Spec families: the kinds of driving specification a scenario carries, one class each.

A family builds everything the receding-horizon loop needs from a handful of numbers: the
step-wise guarantee and assumption (as ASTs, with :mod:`synth.stl`'s constructors), the
formula the run is judged by, the terminal set for recursive feasibility, the safe action,
the preferred (goal-seeking) plan and, for the band, the feedback law of the reactive tier --
bundled as an :class:`mpc.loop.Spec` by :meth:`SpecFamily.build` -- and the text shown to users
(``phi_text`` in ``summary.json``).

:class:`GapSpec` (every bundled scenario but ``platoon``) keeps the gap above ``d_safe`` and the
speed in ``[0, v_max]`` while the lead never reverses:

.. math::

    \varphi = (v_l \ge -m) \rightarrow (gap \ge d_{safe} \wedge 0 \le v \le v_{max})

Bounded acceleration is guaranteed by the input set ``a in [a_min, a_max]`` itself (every plan
lies in it), not written into ``phi``: a predicate ``a >= a_min`` would cap every plan's
robustness by its distance to the bound and hide the braking the spec needs. The run is judged
with the assumption slackened by ``assume_margin`` ``m`` (1 m/s): with ``v_l >= 0`` a stopped
lead would make the implication's robustness ``max(-v_l, .) = 0`` even while the gap is
violated. The executed lead never reverses, so ``rho(phi) < 0`` exactly when the guarantee
fails. The controller plans with the exact assumption ``v_l >= 0`` (hoisted over each window,
see ``mpc.loop.Spec``). The goal -- reach and hold ``v_target`` when it is safe -- is the
preferred plan, tried first each step and used only when it is proven safe.

Each window carries a terminal condition stated for a *virtual braking tail*: after the planned
steps the window looks ``M = floor(v_cap / (b T)) + 1`` steps further ahead with the ego input
fixed to ``-b`` (``b = -a_min``), and requires, with ``cT = -B_gap / T`` from the exact model,
``D = d_safe + terminal_margin`` and a tiny ``kappa`` (1e-8):

.. math::

    v \le v_{cap} \;\wedge\; G_{[0,M]}\big((v \ge 0 \rightarrow gap \ge D) \wedge
    (-bT \le v < 0 \rightarrow gap + cT\,v \ge D + \kappa (v + bT))\big).

The safe action is full braking ``-b`` while ``v >= bT``, otherwise the stopping input
``-(1 - delta) v / T`` (``delta = 1e-9``: float rounding must never reverse the car). Claim: the
terminal set is invariant under the safe action against every lead that does not reverse, and
the guarantee holds at the next state (the premise of ``mpc.loop``'s recursive-feasibility
claim). Proof: docs/design.md, section 'The braking terminal set is invariant'; decided by Z3
over the whole set by :func:`scenarios.terminal.prove_terminal_invariant`.

``terminal_set`` chooses a shorter look-ahead (docs/design.md, section 'The shorter terminal
sets'): ``"tail:K"`` keeps ``K`` of the braking steps and adds at their end, for ``v >= 0``,
the stopping-distance rows ``gap + (1 - c) T vl >= D + E_n(v) + kappa v`` over the pieces
``E_n`` of the ego's braking travel ``E`` (convex, piecewise linear, knots at ``n b T``;
``c = cT / T``); ``"linear"`` is ``K = 0``, no look-ahead at all. The lead is credited only
the least it travels in one step, so these sets ask for more gap behind a fast lead; the
default ``"tail"`` is the set above.

:class:`BandSpec` (``platoon``; flat settings with ``d_max > 0`` build it) keeps the gap in the band
``[d_safe, d_max]`` and ``0 <= v <= v_max`` under the assumption ``vl_min <= vl <= vl_max``
(judged with ``assume_margin``): a lead that could stop or escape faster than the ego may drive
would make the band unwinnable. There is no braking tail (braking leaves the band): the
terminal set is a parallelogram ``{|M (e, r)| <= zeta}`` in ``e = gap - d_mid``, ``r = vl - v``,
robustly invariant under the feedback law ``a = kp e + kv r`` (``kp = 2``, ``kv = 4``,
``Spec.feedback``), inside the band, the input bounds and the speed limits
(:meth:`BandSpec.invariant`, checked exactly on the vertices; ``tests/mpc/test_reactive_tier.py``
and :func:`scenarios.terminal.prove_terminal_invariant` decide the invariance with Z3). Proof:
docs/design.md, section 'The band invariant'.

A scenario file's ``[spec] guarantee`` / ``assume`` (STL text over ``gap, v, vl, a, al``)
replace the family's guarantee / assumption (then the run is judged by ``assume -> guarantee``
exactly as written); **the terminal set, the safe action and the goal stay the family's**, so
the recursive-feasibility argument holds only when the terminal set implies the file's
guarantee and the assumption implies that the lead does not reverse.
"""

from __future__ import annotations

import functools
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from fractions import Fraction

import numpy as np

from mpc.loop import Spec
from synth import parse
from synth.errors import ProblemError
from synth.objective import Objective, parse_objective
from synth.stl import Formula, G, Implies, conj, pred, to_fraction, var

from .highway import longitudinal_model

__all__ = ["BandSpec", "Dynamics", "GapSpec", "SpecFamily", "number_text", "spec_family"]

KP, KV = 2, 4  # the platoon's feedback gains [1/s^2], [1/s]
DELTA = 1e-9  # relative speed the safe action leaves when it stops the ego
KAPPA = Fraction(1, 10**8)  # terminal slack for it: kappa >= T delta' / (1 - delta'), T <= 1


def number_text(x: float) -> str:
    """A number as formula text (exact decimal of the float's shortest repr)."""
    r = repr(float(x))
    return r[:-2] if r.endswith(".0") else r


@functools.cache
def model(policy_frequency: int, simulation_frequency: int):
    """The exact longitudinal model (immutable), built once per pair of rates."""
    return longitudinal_model(policy_frequency, simulation_frequency)


@dataclass(frozen=True)
class Dynamics:
    """What a spec family reads of the rest of the scenario: the rates (the model), the ego's
    and the lead's acceleration bounds and the lead's speed range."""

    policy_frequency: int
    simulation_frequency: int
    a_min: float
    a_max: float
    al_min: float
    al_max: float
    vl_min: float
    vl_max: float

    @property
    def period(self) -> float:
        return 1.0 / self.policy_frequency

    def system(self):
        return model(self.policy_frequency, self.simulation_frequency)

    def bounds(self) -> dict:
        return {"a": [self.a_min, self.a_max], "al": [self.al_min, self.al_max]}

    def nominal(self, law, x, H: int) -> np.ndarray:
        """``law`` along the model's nominal prediction (the lead holds its speed)."""
        sysm = self.system()
        plan = np.zeros((H, 1))
        xk = np.asarray(x, float).copy()
        for t in range(H):
            plan[t] = law(xk)
            xk = sysm.A @ xk + sysm.B @ plan[t] + sysm.c
        return plan


@dataclass(frozen=True)
class SpecFamily(ABC):
    """The common part of a driving spec: the gap and speed limits, the goal speed, the
    judging slack and the file's own formulas (``""``: the family's)."""

    d_safe: float = 5.0  # [m] the gap phi requires (the band's lower end)
    v_max: float = 40.0  # [m/s] speed limit in phi
    v_target: float = 30.0  # [m/s] the goal speed
    assume_margin: float = 1.0  # [m/s] the run is judged assuming vl >= vl_min - margin
    guarantee: str = ""  # STL over gap, v, vl, a, al; "" = the family's
    assume: str = ""  # STL over the same signals; "" = the lead's speed limits
    objective: str = ""  # cost the loop minimizes, e.g. abs(v - 30) + 0.1*abs(a); "" = none

    # ------------------------------------------------------------ the family's formulas

    @abstractmethod
    def default_guarantee(self) -> tuple[Formula, str]:
        """The family's guarantee as an AST and as the text shown for it."""

    def lead_limits(self, dyn: Dynamics) -> tuple[tuple[str, float], ...]:
        """The lead's speed limits the family assumes: ``(op, bound)`` pairs on ``vl``."""
        return ((">=", dyn.vl_min),)

    @abstractmethod
    def terminal(self, dyn: Dynamics) -> Formula:
        """The terminal set required at the end of each plan."""

    def tail_steps(self, dyn: Dynamics) -> int:
        """The look-ahead steps of the terminal's virtual tail (0: none)."""
        return 0

    def check(self, dyn: Dynamics, gap0: float) -> None:  # noqa: B027 -- none by default
        """Cross-field checks of the family against the rest of the scenario."""

    def unread(self) -> dict:
        """The flat spec settings this family does not read, as a scenario's flat view shows
        them (:meth:`flat`)."""
        return {}

    def flat(self) -> dict:
        """Every flat spec setting (``scenarios.settings.TABLE_KEYS["spec"]``): the family's
        fields and, for the keys it does not read, :meth:`unread` (so ``spec_family(**flat)``
        is this family again)."""
        return {**self.unread(), **{f.name: getattr(self, f.name) for f in fields(self)}}

    @abstractmethod
    def build(self, dyn: Dynamics) -> Spec:
        """The controller's :class:`mpc.loop.Spec`."""

    # ------------------------------------------------------------ shared

    @property
    def custom(self) -> bool:
        """True when the guarantee or the assumption is the user's text."""
        return bool(self.guarantee or self.assume)

    def lead_assumption(self, dyn: Dynamics, margin: float) -> tuple[Formula, str]:
        """The lead's speed limits, each slackened by ``margin`` (AST, text)."""
        parts = [(op, b - margin if op == ">=" else b + margin) for op, b in self.lead_limits(dyn)]
        ast = conj(*(pred({"vl": 1}, op, b) for op, b in parts))
        return ast, " & ".join(f"vl {op} {number_text(b)}" for op, b in parts)

    def guarantee_spec(self) -> tuple[Formula, str]:
        """The step-wise guarantee: the file's text, else the family's (AST, text)."""
        return (parse(self.guarantee), self.guarantee) if self.guarantee \
            else self.default_guarantee()

    def judged_assumption(self, dyn: Dynamics) -> tuple[Formula, str]:
        """The assumption the run is judged with: the file's, else the lead's limits
        slackened by ``assume_margin``."""
        return (parse(self.assume), self.assume) if self.assume \
            else self.lead_assumption(dyn, self.assume_margin)

    def planned_assumption(self, dyn: Dynamics) -> Formula:
        """The assumption the controller plans with: the file's, else the exact limits."""
        return parse(self.assume) if self.assume else self.lead_assumption(dyn, 0.0)[0]

    def phi(self, dyn: Dynamics) -> tuple[Formula, str]:
        """``assume -> guarantee``, the step-wise spec the run is judged by (AST, text)."""
        (a, a_text), (g, g_text) = self.judged_assumption(dyn), self.guarantee_spec()
        if isinstance(a, Implies):  # '->' is right-associative: keep the assumption whole
            a_text = f"({a_text})"
        return Implies(a, g), f"{a_text} -> ({g_text})"

    def objective_spec(self) -> Objective | None:
        """The cost the loop minimizes over each window's planned steps (``None``: none), a
        convex piecewise-linear sum over ``gap, v, vl, a`` (:mod:`synth.objective`) along the
        nominal run, the lead holding its speed (``al = 0``)."""
        if not self.objective:
            return None
        return parse_objective(self.objective, {"al": 0}, states=("gap", "v", "vl"),
                               inputs=("a",), disturbances=("al",))

    def _common(self, dyn: Dynamics) -> dict:
        return dict(guarantee=self.guarantee_spec()[0], assume=self.planned_assumption(dyn),
                    judge=self.phi(dyn)[0], bounds=dyn.bounds(),
                    objective=self.objective_spec())


def _g(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


@dataclass(frozen=True)
class GapSpec(SpecFamily):
    """A gap above ``d_safe`` behind a lead that never reverses, with the braking terminal
    set (module docstring)."""

    v_cap: float = 35.0  # [m/s] speed bound used by the terminal condition
    terminal_margin: float = 1.0  # [m] extra gap the terminal condition keeps beyond d_safe
    terminal_set: str = "tail"  # "tail" (M braking steps), "linear" (none) or "tail:K"

    def unread(self) -> dict:
        """No band: the flat ``d_max`` is 0."""
        return {"d_max": 0.0}

    def default_guarantee(self) -> tuple[Formula, str]:
        ast = conj(var("gap") >= self.d_safe, var("v") >= 0, var("v") <= self.v_max)
        return ast, (f"gap >= {number_text(self.d_safe)} & v >= 0 & "
                     f"v <= {number_text(self.v_max)}")

    def full_tail(self, dyn: Dynamics) -> int:
        """M: the braking tail after which the virtual ego from ``v_cap`` is reversing at
        ``-b T``."""
        return math.floor(self.v_cap / (-dyn.a_min * dyn.period)) + 1

    def tail_steps(self, dyn: Dynamics) -> int:
        """The look-ahead steps of the terminal set: ``M`` for ``"tail"``, ``0`` for
        ``"linear"``, ``K`` for ``"tail:K"``."""
        kind, k = _terminal_kind(self.terminal_set)
        return self.full_tail(dyn) if kind == "tail" else k

    def check(self, dyn: Dynamics, gap0: float) -> None:
        if self.v_cap > self.v_max:
            raise ProblemError(f"v_cap ({_g(self.v_cap)} m/s) must be <= v_max "
                               f"({_g(self.v_max)} m/s): the terminal condition's speed bound "
                               "must keep the speed limit", key="v_cap")
        kind, k = _terminal_kind(self.terminal_set)
        if kind == "tail:K" and not 0 <= k <= self.full_tail(dyn):
            raise ProblemError(f"terminal_set {self.terminal_set!r}: K must be in [0, "
                               f"{self.full_tail(dyn)}] (the braking tail from v_cap at this "
                               "rate)", key="terminal_set")

    def terminal(self, dyn: Dynamics) -> Formula:
        """The braking terminal set (module docstring): the tail's rows over its ``K`` steps
        and, unless ``K = M`` (``"tail"``), the stopping-distance rows at its end."""
        T = Fraction(1, dyn.policy_frequency)
        cT = -dyn.system().B_exact[0][0] / T
        bT = -to_fraction(dyn.a_min) * T
        D = to_fraction(self.d_safe) + to_fraction(self.terminal_margin)
        v, gap, k = var("v"), var("gap"), KAPPA
        moving = Implies(v >= 0, gap >= D)
        stopping = Implies(conj(v >= -bT, v < 0), pred({"gap": 1, "v": cT - k}, ">=", D + k * bT))
        K = self.tail_steps(dyn)
        parts = [v <= self.v_cap, G(0, K, conj(moving, stopping))]
        rows = self._stopping_rows(dyn, K) if _terminal_kind(self.terminal_set)[0] != "tail" \
            else []
        if rows:  # none when the tail already stops the ego from v_cap (K = M)
            parts.append(G(K, K, Implies(v >= 0, conj(*rows))))
        return conj(*parts)

    def _stopping_rows(self, dyn: Dynamics, K: int) -> list[Formula]:
        """``gap + (1 - c) T vl >= D + E_n(v) + kappa v`` for the pieces ``n`` of the ego's
        braking travel ``E`` over ``[0, v_cap - K b T]`` (convex, piecewise linear with knots at
        ``n b T``: ``E = max_n E_n``); the lead is credited the least it travels in one step,
        ``(1 - c) T vl`` (module docstring)."""
        T = Fraction(1, dyn.policy_frequency)
        c = -dyn.system().B_exact[0][0] / T**2
        b = -to_fraction(dyn.a_min)
        bT, D = b * T, to_fraction(self.d_safe) + to_fraction(self.terminal_margin)
        rows = []
        for n in range(math.floor((to_fraction(self.v_cap) - K * bT) / bT) + 1):
            slope = n * T + (1 - c) * T
            at_knot = b * T**2 * (Fraction(n * (n + 1), 2) - n * c)  # E(n b T)
            # gap + (1-c) T vl - (slope + kappa) v >= D + at_knot - slope n bT
            rows.append(pred({"gap": 1, "vl": (1 - c) * T, "v": -(slope + KAPPA)}, ">=",
                             D + at_knot - slope * n * bT))
        return rows

    def safe_action(self, dyn: Dynamics):
        """Full braking while ``v >= bT``, then the stopping input scaled by ``1 - delta``, so
        that float rounding (ours and the simulator's substeps) never leaves ``v`` at -1e-16
        (the terminal condition's kappa absorbs the creep)."""
        T, a_min = dyn.period, dyn.a_min
        bT = -to_fraction(a_min) * Fraction(1, dyn.policy_frequency)

        def act(x) -> np.ndarray:
            v = max(float(x[1]), 0.0)
            if Fraction(v) >= bT:
                return np.array([a_min])
            return np.array([-(1 - DELTA) * v / T])
        return act

    def preferred(self, dyn: Dynamics):
        """The nominal ACC law (the lead holds its speed): track ``v_target``, keep a 1.5 s
        time gap plus 2 m beyond ``d_safe`` at a standstill."""
        T, a_min, a_max, sysm = dyn.period, dyn.a_min, dyn.a_max, dyn.system()
        v_target, d_safe = self.v_target, self.d_safe

        def plan_for(x, H: int) -> np.ndarray:
            plan = np.zeros((H, 1))
            xk = np.asarray(x, float).copy()
            for t in range(H):
                gap, v, vl = xk
                a_speed = 0.8 * (v_target - v)
                a_gap = 0.25 * (gap - d_safe - 2.0 - 1.5 * v) + 0.9 * (vl - v)
                a = float(np.clip(min(a_speed, a_gap), a_min, a_max))
                a = max(a, -v / T)
                plan[t, 0] = a
                xk = sysm.A @ xk + sysm.B @ np.array([a]) + sysm.c
            return plan
        return plan_for

    def build(self, dyn: Dynamics) -> Spec:
        return Spec(**self._common(dyn), safe_action=self.safe_action(dyn),
                    preferred=self.preferred(dyn), terminal=self.terminal(dyn),
                    tail=(dyn.a_min,))


@dataclass(frozen=True)
class BandSpec(SpecFamily):
    """The gap in the band ``[d_safe, d_max]`` behind a lead whose speed stays in
    ``[vl_min, vl_max]``, with the feedback law's invariant terminal set (module docstring)."""

    d_max: float = 14.0  # [m] the band's upper end (> d_safe); a flat 0: no band (the gap spec)

    def unread(self) -> dict:
        """The gap spec's terminal keys, which the band does not read: their defaults."""
        return {"v_cap": GapSpec.v_cap, "terminal_margin": GapSpec.terminal_margin,
                "terminal_set": GapSpec.terminal_set}

    @property
    def mid(self) -> Fraction:
        return (to_fraction(self.d_safe) + to_fraction(self.d_max)) / 2

    def default_guarantee(self) -> tuple[Formula, str]:
        ast = conj(var("gap") >= self.d_safe, var("gap") <= self.d_max, var("v") >= 0,
                   var("v") <= self.v_max)
        return ast, (f"gap >= {number_text(self.d_safe)} & gap <= {number_text(self.d_max)} & "
                     f"v >= 0 & v <= {number_text(self.v_max)}")

    def lead_limits(self, dyn: Dynamics) -> tuple[tuple[str, float], ...]:
        """``vl >= vl_min`` and ``vl <= vl_max``: a lead that escapes faster than the ego may
        drive breaks the band."""
        return ((">=", dyn.vl_min), ("<=", dyn.vl_max))

    def check(self, dyn: Dynamics, gap0: float) -> None:
        if self.d_max <= self.d_safe:
            raise ProblemError(f"d_max ({_g(self.d_max)} m) must be 0 (no upper gap bound) or > "
                               f"d_safe ({_g(self.d_safe)} m): the band is [d_safe, d_max]",
                               key="d_max")
        if dyn.vl_max > self.v_max:
            raise ProblemError(f"vl_max ({_g(dyn.vl_max)} m/s) must be <= v_max "
                               f"({_g(self.v_max)} m/s) with a gap band: the ego could not keep "
                               "up with a faster lead", key="vl_max")
        if not self.d_safe <= gap0 <= self.d_max:
            raise ProblemError(f"gap0 ({_g(gap0)} m) must be in the band [d_safe, d_max] = "
                               f"[{_g(self.d_safe)}, {_g(self.d_max)}] m", key="gap0")
        if not self.guarantee:
            self.invariant(dyn)  # the band must hold the feedback law's invariant set (says why)

    def invariant(self, dyn: Dynamics) -> tuple[tuple[tuple[Fraction, Fraction], ...],
                                                tuple[Fraction, ...]]:
        """The terminal set ``{|M (e, r)| <= zeta}`` (rows ``M``, exact), robustly invariant
        under the feedback law ``a = kp e + kv r`` and inside the band, the input bounds and
        the speed limits: every vertex ``x`` of the parallelogram has ``|M A_cl x|_i + |M G|_i
        max|al| <= zeta_i`` (proof: docs/design.md, section 'The band invariant').
        Raises ProblemError when the law has complex eigenvalues or the set does not fit."""
        return _band_invariant(self, dyn)

    def terminal(self, dyn: Dynamics) -> Formula:
        M, zeta = self.invariant(dyn)
        parts = []
        for (me, mr), z in zip(M, zeta, strict=True):
            lin = {"gap": me, "vl": mr, "v": -mr}  # = me e + mr r + me mid
            parts += [pred(lin, "<=", z + me * self.mid), pred(lin, ">=", -z + me * self.mid)]
        return conj(*parts)

    def law(self, dyn: Dynamics):
        """The feedback law ``a = kp (gap - d_mid) + kv (vl - v)`` (the closed loop's relative
        dynamics have eigenvalues 0.89 and 0.29 at 5 Hz), clipped into ``[a_min, a_max]`` and
        never reversing. Unclipped, it is the reactive tier's ``Spec.feedback``; clipped, it is
        the goal (the preferred plan) and the uncertified fallback."""
        mid, T = 0.5 * (self.d_safe + self.d_max), dyn.period
        a_min, a_max = dyn.a_min, dyn.a_max

        def act(x) -> np.ndarray:
            gap, v, vl = (float(c) for c in x)
            a = float(np.clip(KP * (gap - mid) + KV * (vl - v), a_min, a_max))
            return np.array([max(a, -max(v, 0.0) / T)])
        return act

    def build(self, dyn: Dynamics) -> Spec:
        law = self.law(dyn)
        # a = kp (gap - mid) + kv (vl - v) as F x + f over x = (gap, v, vl)
        feedback = (((KP, -KV, KV),), (-KP * self.mid,))
        return Spec(**self._common(dyn), safe_action=law, terminal=self.terminal(dyn),
                    preferred=lambda x, H: dyn.nominal(law, x, H), feedback=feedback)


def _terminal_kind(text: str) -> tuple[str, int]:
    """``terminal_set`` parsed: ``("tail", 0)``, ``("linear", 0)`` or ``("tail:K", K)``."""
    if text in ("tail", "linear"):
        return text, 0
    head, colon, k = text.partition(":")
    if head == "tail" and colon and k.strip().isdigit():
        return "tail:K", int(k)
    raise ProblemError(f"terminal_set must be 'tail' (the braking tail), 'linear' (no "
                       f"look-ahead) or 'tail:K' (K braking steps, then the stopping-distance "
                       f"rows), got {text!r}", key="terminal_set")


def spec_family(d_max: float, **settings) -> SpecFamily:
    """The family the flat spec settings name, decided once, when a scenario is built from
    them: ``d_max > 0`` is the band, else the gap spec. The keys the family does not read are
    dropped (``v_cap``, ``terminal_margin`` for the band; ``d_max = 0`` for the gap spec)."""
    if d_max > 0:
        for key in ("v_cap", "terminal_margin", "terminal_set"):
            settings.pop(key, None)
        return BandSpec(d_max=d_max, **settings)
    return GapSpec(**settings)


@functools.cache  # both frozen: spec(), the checks and the terminal ask for it
def _band_invariant(fam: BandSpec, dyn: Dynamics):
    """:meth:`BandSpec.invariant` (its docstring)."""
    A, B, C = (getattr(dyn.system(), m) for m in ("A_exact", "B_exact", "C_exact"))
    # relative coordinates: e' = e + A[0][2] r + B_gap a + C_gap al (A[0][1] = -A[0][2]),
    # r' = r - B_v a + C_vl al (the lead's speed row minus the ego's)
    T, bg, cg, bv, cl = A[0][2], B[0][0], C[0][0], B[1][0], C[2][0]
    kp, kv = Fraction(KP), Fraction(KV)
    Acl = ((1 + bg * kp, T + bg * kv), (-bv * kp, 1 - bv * kv))
    wmax = max(abs(to_fraction(dyn.al_min)), abs(to_fraction(dyn.al_max)))
    M, lam_f = _eigen_rows(Acl)
    zeta, verts = _grow_zeta(Acl, (cg, cl), M, lam_f, wmax)
    _check_fits(fam, dyn, verts, wmax, kp, kv)
    return M, tuple(zeta)


def _mul(P, x):
    return tuple(P[i][0] * x[0] + P[i][1] * x[1] for i in range(2))


def _eigen_rows(Acl):
    """Rational rows ``M`` near the inverse eigenvector matrix of ``A_cl`` and the moduli of
    the eigenvalues (row i belongs to eigenvalue i)."""
    lam, V = np.linalg.eig(np.array(Acl, float))
    if np.iscomplexobj(lam) and np.any(np.abs(np.imag(lam)) > 0):
        raise ProblemError("the platoon's feedback law has complex eigenvalues", key="d_max")
    Minv = np.linalg.inv(np.real(V))
    Minv /= np.abs(Minv).max(axis=1, keepdims=True)
    # short rationals (denominators <= 100) keep the windows' exact arithmetic cheap: the
    # check in _grow_zeta makes the set invariant for whatever M this is
    M = tuple(tuple(Fraction(float(c)).limit_denominator(100) for c in row) for row in Minv)
    lam_f = np.abs(np.real(lam))
    if lam_f.max() >= 1:
        raise ProblemError("the platoon's feedback law is not stable", key="d_max")
    return M, lam_f


def _grow_zeta(Acl, G, M, lam_f, wmax):
    """Grow ``zeta`` until every vertex of ``{|M x| <= zeta}`` is mapped inside, exactly."""
    det = M[0][0] * M[1][1] - M[0][1] * M[1][0]
    Mi = ((M[1][1] / det, -M[0][1] / det), (-M[1][0] / det, M[0][0] / det))
    MG = _mul(M, G)
    zeta = [Fraction(float(abs(MG[i]) * wmax) / (1 - float(lam_f[i])) * 1.02)
            .limit_denominator(100) for i in range(2)]
    for _ in range(100):
        verts = [_mul(Mi, (s1 * zeta[0], s2 * zeta[1])) for s1 in (-1, 1) for s2 in (-1, 1)]
        reach = [max(abs(_mul(M, _mul(Acl, x))[i]) for x in verts) + abs(MG[i]) * wmax
                 for i in range(2)]
        if all(reach[i] <= zeta[i] for i in range(2)):
            return zeta, verts
        zeta = [max(zeta[i], reach[i] * Fraction(21, 20)).limit_denominator(100)
                for i in range(2)]
    raise ProblemError("no invariant terminal set found for the platoon's feedback law",
                       key="d_max")


def _check_fits(fam: BandSpec, dyn: Dynamics, verts, wmax, kp, kv) -> None:
    """The invariant set's vertices keep the band, the input bounds and the speed limits."""
    half = (to_fraction(fam.d_max) - to_fraction(fam.d_safe)) / 2
    e_max = max(abs(x[0]) for x in verts)
    r_max = max(abs(x[1]) for x in verts)
    a_ext = [kp * x[0] + kv * x[1] for x in verts]
    if e_max > half:
        raise ProblemError(f"the band [d_safe, d_max] is too narrow: the feedback law's "
                           f"invariant set needs |gap - d_mid| <= {float(e_max):.3g} m against "
                           f"lead accelerations up to {float(wmax):g} m/s^2, the band's half-width "
                           f"is {float(half):g} m", key="d_max")
    if min(a_ext) < to_fraction(dyn.a_min) or max(a_ext) > to_fraction(dyn.a_max):
        raise ProblemError(f"the platoon's feedback law needs accelerations in "
                           f"[{float(min(a_ext)):.3g}, {float(max(a_ext)):.3g}] m/s^2 on its "
                           f"invariant set, outside [a_min, a_max] = [{dyn.a_min:g}, "
                           f"{dyn.a_max:g}] m/s^2: narrow the lead's [al_min, al_max] or widen "
                           "the ego's", key="a_max")
    if to_fraction(dyn.vl_min) - r_max < 0 or to_fraction(dyn.vl_max) + r_max \
            > to_fraction(fam.v_max):
        raise ProblemError(f"the ego's speed vl - r must stay in [0, v_max] for |r| <= "
                           f"{float(r_max):.3g} m/s: raise vl_min or v_max", key="vl_min")
