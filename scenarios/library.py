r"""Named driving scenarios: frozen configs with units, each owning its specification.

Every scenario is the ego following a lead that an adversary drives (see
:mod:`scenarios.adversaries`). The specification ``phi`` is checked at every step of the run
(``G(phi)``) and enforced by the receding-horizon controller:

.. math::

    \varphi = (v_l \ge -m) \rightarrow (gap \ge d_{safe} \wedge 0 \le v \le v_{max})

Bounded acceleration is guaranteed by the input set ``a in [a_min, a_max]`` itself (every
plan lies in it), not written into ``phi``: a predicate ``a >= a_min`` would cap every plan's
robustness by its distance to the bound and hide the braking the spec needs.

The assumption is the lead that never reverses (docs/design.md), written ``v_l >= -m`` with a
margin ``m`` (``assume_margin``, 1 m/s): with ``v_l >= 0`` a stopped lead would make the
implication's robustness ``max(-v_l, .) = 0`` even while the gap is violated, so the run's
robustness could not show the violation. The executed lead never reverses, so the
assumption holds with margin ``m`` and ``rho(phi) < 0`` exactly when the guarantee fails.
The controller plans with the exact assumption ``v_l >= 0``, hoisted over each window
(``G(v_l >= 0) -> ...``, see ``mpc.loop.Spec``): that is what the lead really does, and a
slack there would let the predicted lead creep backwards at 1 m/s and force needless
fallbacks at a standstill.

The goal -- reach and hold ``v_target`` when it is safe -- is the controller's *preferred*
plan: a nominal speed tracker whose first input is tried first each step and used only when
it is proven safe.

Each window also carries a terminal condition for recursive feasibility (see
``mpc.loop``), stated for a *virtual braking tail*: after the planned steps the window looks
``M = floor(v_cap / (b T)) + 1`` steps further ahead with the ego input fixed to ``-b``
(``b = -a_min``; the virtual speed may go negative) against every lead behaviour the
assumption allows, and requires, with ``cT = -B_gap / T`` from the exact model,
``D = d_safe + terminal_margin`` and a tiny ``kappa`` (1e-8):

.. math::

    v \le v_{cap} \;\wedge\; G_{[0,M]}\big((v \ge 0 \rightarrow gap \ge D) \wedge
    (-bT \le v < 0 \rightarrow gap + cT\,v \ge D + \kappa (v + bT))\big).

The first requirement is the gap while the ego still moves forward. The second accounts for
the step in which the real ego stops where the virtual one would already be reversing: the
real stop lies ``-cT v_1`` beyond the virtual state ``v_1 in [-bT, 0)``. The safe action
(``safe_action``) is full braking ``-b`` while ``v >= bT`` and otherwise the stopping input
``-(1 - delta) v / T`` (``delta = 1e-9``: float rounding must never reverse the car, so it
leaves a creep speed ``rho in [0, delta' v]``, ``delta'`` covering the rounding of the float).

*Invariance under the safe action* (the premise of ``mpc.loop``'s recursive-feasibility
claim). The lead only has to move forward, which the assumption ``vl >= 0`` at consecutive
steps implies: its travel ``T vl + cT^2 al >= (1 - c) T vl >= 0``. Let ``x`` meet the terminal.

(i) ``v >= bT``: the safe action is ``-b``, the tail's own first input, so the next state's
tail is the old tail shifted by one, plus one state of virtual speed ``v - (M+1) bT < -bT``
(as ``v <= v_cap < M bT``) where nothing is required.

(ii) ``v < bT``: the ego stops to ``v' = rho``. The old tail's state 1 has ``v_1 = v - bT in
[-bT, 0)``, the same lead move and ``gap' = gap_1 + cT v_1 - cT rho``, so the second
requirement gives ``gap' >= D + kappa v - cT delta' v >= D`` (``kappa >= cT delta'``): the
first requirement at the new state 0. The new state 1 has ``v'_1 = rho - bT in [-bT, 0)`` and
``gap'_1 + cT v'_1 >= gap' - (1 - c) T rho >= D + v (kappa - T delta') >= D + kappa rho`` as
``kappa (1 - delta') >= T delta'``; later virtual speeds are below ``-bT``.

In both cases the guarantee holds at the next state (``gap' >= D >= d_safe``,
``0 <= v' <= v <= v_cap <= v_max``). ``tests/test_terminal.py`` checks the invariance exactly
at the set's boundary.

The platoon
-----------
With ``d_max > 0`` (the bundled ``platoon``) the guarantee keeps the gap in the band
``[d_safe, d_max]`` (and ``0 <= v <= v_max``), and the assumption is the lead's speed range
``vl_min <= vl <= vl_max`` (judged with ``assume_margin``; the adversaries keep it, see
:func:`scenarios.adversaries.feasible_accel`): a lead that could stop or escape faster than
the ego may drive would make the band unwinnable. Over H = 10 steps (2 s) the lead's
accelerations in ``[-2, 2]`` spread its position by 8 m, more than the 6 m band, so no
open-loop plan keeps it; a strategy that reacts to the lead's speed does.

There is no braking tail (braking leaves the band). The terminal set is a parallelogram in the
relative coordinates ``e = gap - d_mid``, ``r = vl - v``, robustly invariant under the feedback
law ``a = kp e + kv r`` (``Spec.feedback``; ``kp = 2``, ``kv = 4``): with it, ``(e, r)' =
A_cl (e, r) + G al`` in the exact model, and in the (rational) near-eigen coordinates ``z =
M (e, r)`` each ``|z_i| <= zeta_i`` is kept when ``max_P |(M A_cl x)_i| + |(M G)_i| max|al| <=
zeta_i`` over the vertices of the parallelogram ``P`` (it is convex and symmetric, the map
linear), checked exactly by :meth:`Scenario.band_invariant`. The same vertices bound the
feedback law's input (inside ``[a_min, a_max]``), the gap (inside the band) and ``r`` (so
``v = vl - r`` stays in ``[0, v_max]`` while the lead meets the assumption). That is the
premise of the reactive tier's recursive-feasibility claim in :mod:`mpc.loop`; the test
``tests/mpc/test_reactive_tier.py`` decides the invariance with Z3 directly.

Scenario files and custom specs
-------------------------------
A scenario file (``rhsim run FILE.toml``, :func:`load_scenario_file`) may replace the
guarantee and the assumption by its own STL text over ``gap, v, vl, a, al`` (``[spec]``
``guarantee``, ``assume``). Then the controller proves the file's guarantee under the file's
assumption in every window, the run is judged by ``assume -> guarantee`` exactly as written
(no slack), and the adversary ``worst-case`` attacks the file's guarantee. **The terminal
condition and its braking tail stay the scenario's** (they are built from ``d_safe``,
``terminal_margin``, ``v_cap`` and ``a_min``, not from the file's formulas): every certified
step is still a sound proof of the file's guarantee over its window, but the
recursive-feasibility argument above holds only when the terminal set implies the file's
guarantee along the braking tail (for example a guarantee ``gap >= g & v >= 0 & v <= s``
with ``g <= d_safe + terminal_margin`` and ``s >= v_cap``) and the assumption implies that
the lead does not reverse. Otherwise the loop may fall back (uncertified, counted) more often.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, fields
from fractions import Fraction
from pathlib import Path

import numpy as np

from mpc.loop import RHCConfig, Spec
from synth import parse
from synth.errors import ProblemError, ProblemTypeError
from synth.stl import to_fraction

from .highway import CutIn, WorldConfig, longitudinal_model
from .validate import check_scenario


@dataclass(frozen=True)
class Scenario:
    """One closed-loop driving scenario. Every field can be changed with ``--set KEY=VALUE``."""

    name: str = "follow"
    steps: int = 100  # [-] policy steps (T = 1/policy_frequency each)
    policy_frequency: int = 5  # [Hz] control rate (T = 1/policy_frequency)
    simulation_frequency: int = 15  # [Hz] highway-env's Euler rate (a multiple of it)
    gap0: float = 30.0  # [m] initial bumper-to-bumper gap
    ego_speed0: float = 25.0  # [m/s] initial ego speed
    lead_speed0: float = 25.0  # [m/s] initial lead speed
    a_min: float = -6.0  # [m/s^2] ego braking limit
    a_max: float = 3.0  # [m/s^2] ego acceleration limit
    al_min: float = -6.0  # [m/s^2] lead braking limit (the adversary's bound)
    al_max: float = 3.0  # [m/s^2] lead acceleration limit
    d_safe: float = 5.0  # [m] the gap phi requires (the band's lower end with d_max)
    d_max: float = 0.0  # [m] > 0: keep the gap in the band [d_safe, d_max] (platoon); 0: none
    vl_min: float = 0.0  # [m/s] the lead's speed stays >= vl_min (adversaries keep it; assumed)
    vl_max: float = 40.0  # [m/s] ... and <= vl_max (kept; assumed when the gap has a band)
    assume_margin: float = 1.0  # [m/s] phi assumes vl >= -margin (see the module docstring)
    v_max: float = 40.0  # [m/s] speed limit in phi
    v_target: float = 30.0  # [m/s] the goal speed
    v_cap: float = 35.0  # [m/s] speed bound used by the terminal condition
    terminal_margin: float = 1.0  # [m] extra gap the terminal condition keeps beyond d_safe
    horizon: int = 10  # [steps] H of G[-H,H] phi
    eps: float = 0.1  # robustness margin of eps-cegis [m or m/s]
    budget: float = 0.5  # [s] per-step wall-clock guard
    max_calls: int = 30  # [-] per-step oracle-call budget (deterministic)
    method: str = "eps-cegis"  # per-step synthesizer
    reactive: bool = True  # try an affine causal strategy when no dominant plan exists
    adversary: str = "worst-case"  # the lead's driver (rhsim list adversaries)
    adversary_start: int = 10  # [steps] the lead is steady before this step
    cut_in_time: float = -1.0  # [s] < 0: no cut-in; else earliest lane-change start
    cut_in_offset: float = 25.0  # [m] cut-in car's x - ego's x at the start
    cut_in_window: float = 4.0  # [s] the cut-in time is drawn from [time, time + window]
    plant: str = "highway"  # the world: "highway" (highway-env) or "model" (the linear model)
    guarantee: str = ""  # STL over gap, v, vl, a, al; "" = gap >= d_safe & 0 <= v <= v_max
    assume: str = ""  # STL over the same signals; "" = the lead never reverses (vl >= 0)

    def __post_init__(self) -> None:
        check_scenario(self)  # types, ranges, cross-field sense

    # ----------------------------------------------------------------- parts

    @property
    def period(self) -> float:
        return 1.0 / self.policy_frequency

    def world(self, seed: int) -> WorldConfig:
        """The world for ``seed`` (the cut-in time is drawn from the seed)."""
        cut = None
        if self.cut_in_time >= 0:
            rng = np.random.default_rng([seed, 7])
            t = self.cut_in_time + float(rng.uniform(0, self.cut_in_window))
            cut = CutIn(time=t, offset=self.cut_in_offset, speed0=self.ego_speed0)
        return WorldConfig(
            policy_frequency=self.policy_frequency,
            simulation_frequency=self.simulation_frequency,
            ego_speed0=self.ego_speed0, lead_speed0=self.lead_speed0, gap0=self.gap0,
            ego_accel=(self.a_min, self.a_max), lead_accel=(self.al_min, self.al_max),
            lanes_count=2 if cut else 1, cut_in=cut)

    def system(self):
        return _model(self.policy_frequency, self.simulation_frequency)

    @property
    def band(self) -> bool:
        """True when the gap must stay in the band ``[d_safe, d_max]`` (platoon)."""
        return self.d_max > 0

    def _lead_assumption(self, margin: float) -> str:
        """The lead's speed limits, each slackened by ``margin``: ``vl >= vl_min`` (the lead
        never reverses when ``vl_min = 0``) and, with a band, ``vl <= vl_max`` (a lead that
        escapes faster than the ego may drive breaks the band; without one it only helps)."""
        text = f"vl >= {_n(self.vl_min - margin)}"
        return text + f" & vl <= {_n(self.vl_max + margin)}" if self.band else text

    @property
    def assume_text(self) -> str:
        """The assumption the run is judged with: the file's ``assume`` as written, else the
        lead's speed limits slackened by ``assume_margin`` (module docstring)."""
        return self.assume or self._lead_assumption(self.assume_margin)

    @property
    def guarantee_text(self) -> str:
        """The step-wise guarantee: the file's ``guarantee``, else the default one."""
        if self.guarantee:
            return self.guarantee
        gap = f"gap >= {_n(self.d_safe)}" + (f" & gap <= {_n(self.d_max)}" if self.band else "")
        return f"{gap} & v >= 0 & v <= {_n(self.v_max)}"

    @property
    def custom_spec(self) -> bool:
        """True when the guarantee or the assumption is the user's text."""
        return bool(self.guarantee or self.assume)

    @property
    def phi_text(self) -> str:
        """The step-wise spec the run is judged by: ``assume -> guarantee``."""
        return f"{self.assume_text} -> ({self.guarantee_text})"

    @property
    def tail_steps(self) -> int:
        """M: the braking tail the terminal looks ahead over (the virtual ego from
        ``v_cap`` is reversing at ``-b T`` by its end)."""
        return math.floor(self.v_cap / (-self.a_min * self.period)) + 1

    @property
    def terminal_text(self) -> str:
        """The terminal condition read at the end of each plan (module docstring)."""
        if self.band:
            M, zeta = self.band_invariant()
            mid = (to_fraction(self.d_safe) + to_fraction(self.d_max)) / 2
            parts = []
            for (me, mr), z in zip(M, zeta, strict=True):
                lin = f"{me}*gap + {mr}*vl + {-mr}*v"  # = me e + mr r + me mid
                parts += [f"{lin} <= {z + me * mid}", f"{lin} >= {-z + me * mid}"]
            return " & ".join(parts)
        sysm = self.system()
        T = Fraction(1, self.policy_frequency)
        cT = -sysm.B_exact[0][0] / T
        bT = -to_fraction(self.a_min) * T
        D = to_fraction(self.d_safe) + to_fraction(self.terminal_margin)
        k = _KAPPA
        return (f"v <= {_n(self.v_cap)} & G[0,{self.tail_steps}]((v >= 0 -> gap >= {D}) & "
                f"(v >= {-bT} & v < 0 -> gap + {cT - k}*v >= {D + k * bT}))")

    def spec(self) -> Spec:
        """The controller's view: phi, the sets, the goal-seeking and the safe actions."""
        T, a_min, a_max = self.period, self.a_min, self.a_max
        sysm = self.system()
        v_target = self.v_target

        def preferred(x, H):
            # nominal ACC law (lead holds its speed): track v_target, keep a 1.5 s time gap
            # plus 2 m beyond d_safe at a standstill.
            plan = np.zeros((H, 1))
            xk = np.asarray(x, float).copy()
            for t in range(H):
                gap, v, vl = xk
                a_speed = 0.8 * (v_target - v)
                a_gap = 0.25 * (gap - self.d_safe - 2.0 - 1.5 * v) + 0.9 * (vl - v)
                a = float(np.clip(min(a_speed, a_gap), a_min, a_max))
                a = max(a, -v / T)
                plan[t, 0] = a
                xk = sysm.A @ xk + sysm.B @ np.array([a]) + sysm.c
            return plan

        bT = -to_fraction(a_min) * Fraction(1, self.policy_frequency)

        def safe_action(x):
            # full braking while v >= bT, then the stopping input, scaled by (1 - delta) so that
            # float rounding (ours and the simulator's substeps) never leaves v at -1e-16 (a
            # violation of v >= 0); the terminal condition's kappa absorbs the creep
            v = max(float(x[1]), 0.0)
            if Fraction(v) >= bT:
                return np.array([a_min])
            return np.array([-(1 - _DELTA) * v / T])

        # the controller plans with the exact assumption (the lead's limits, or the file's own)
        common = dict(guarantee=parse(self.guarantee_text),
                      assume=parse(self.assume or self._lead_assumption(0.0)),
                      judge=parse(self.phi_text),
                      bounds={"a": [a_min, a_max], "al": [self.al_min, self.al_max]})
        if self.band:
            kp, kv = _KP, _KV
            mid = (to_fraction(self.d_safe) + to_fraction(self.d_max)) / 2
            # a = kp (gap - mid) + kv (vl - v) as F x + f over x = (gap, v, vl)
            feedback = (((kp, -kv, kv),), (-kp * mid,))
            return Spec(**common, safe_action=self._band_law, terminal=parse(self.terminal_text),
                        preferred=lambda x, H: self._nominal(self._band_law, x, H),
                        feedback=feedback)
        return Spec(**common, safe_action=safe_action, preferred=preferred,
                    terminal=parse(self.terminal_text), tail=(a_min,))

    def _band_law(self, x) -> np.ndarray:
        """The platoon's feedback law ``a = kp (gap - d_mid) + kv (vl - v)`` (``kp = 2``,
        ``kv = 4``: the closed loop's relative dynamics have eigenvalues 0.89 and 0.29 at
        5 Hz), clipped into ``[a_min, a_max]`` and never reversing. Unclipped, it is the
        reactive tier's ``Spec.feedback``, under which the terminal set is invariant
        (:meth:`band_invariant`); clipped, it is the goal (the preferred plan, along the
        nominal prediction) and the uncertified fallback."""
        gap, v, vl = (float(c) for c in x)
        mid = 0.5 * (self.d_safe + self.d_max)
        a = float(np.clip(_KP * (gap - mid) + _KV * (vl - v), self.a_min, self.a_max))
        return np.array([max(a, -max(v, 0.0) / self.period)])

    def band_invariant(self) -> tuple[tuple[tuple[Fraction, Fraction], ...],
                                      tuple[Fraction, ...]]:
        """The platoon's terminal set: ``{|M (e, r)| <= zeta}`` in the relative coordinates
        ``e = gap - d_mid``, ``r = vl - v`` (rows ``M``, exact), robustly invariant under the
        feedback law (module docstring, "The platoon").

        With ``a = kp e + kv r`` the exact model gives ``(e, r)' = A_cl (e, r) + G al``.
        ``M`` approximates the inverse of ``A_cl``'s eigenvector matrix (rationals), so
        ``M A_cl M^-1`` is nearly diagonal, and ``zeta`` is grown until, exactly, every
        vertex ``x`` of the parallelogram has ``|M A_cl x|_i + |M G|_i max|al| <= zeta_i``: the
        set is convex and symmetric and the map linear, so the vertices decide.
        Raises ProblemError when the law has complex eigenvalues or the set does not fit
        the band or the input bounds."""
        return _band_invariant(self)

    def _nominal(self, law, x, H: int) -> np.ndarray:
        """``law`` along the model's nominal prediction (the lead holds its speed)."""
        sysm = self.system()
        plan = np.zeros((H, 1))
        xk = np.asarray(x, float).copy()
        for t in range(H):
            plan[t] = law(xk)
            xk = sysm.A @ xk + sysm.B @ plan[t] + sysm.c
        return plan

    def rhc_config(self) -> RHCConfig:
        return RHCConfig(horizon=self.horizon, eps=self.eps, budget=self.budget,
                         max_calls=self.max_calls, method=self.method, reactive=self.reactive)

    def with_settings(self, settings: dict[str, str]) -> Scenario:
        """A copy with ``--set KEY=VALUE`` overrides, parsed by each field's type."""
        known = {f.name: f for f in fields(self)}
        changes = {}
        for key, text in settings.items():
            if key not in known or key == "name":
                raise ProblemError(f"unknown setting {key!r}; known: "
                                   f"{', '.join(k for k in known if k != 'name')}", key=key)
            changes[key] = _coerce(key, text, type(getattr(self, key)))
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@functools.cache
def _model(policy_frequency: int, simulation_frequency: int):
    """The exact longitudinal model (immutable), built once per pair of rates."""
    return longitudinal_model(policy_frequency, simulation_frequency)


_KP, _KV = 2, 4  # the platoon's feedback gains [1/s^2], [1/s]
_DELTA = 1e-9  # relative speed the safe action leaves when it stops the ego
_KAPPA = Fraction(1, 10**8)  # terminal slack for it: kappa >= T delta' / (1 - delta'), T <= 1


def _n(x: float) -> str:
    """A number as formula text (exact decimal of the float's shortest repr)."""
    r = repr(float(x))
    return r[:-2] if r.endswith(".0") else r


def _coerce(key: str, text: str, typ):
    try:
        if typ is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        return typ(text)
    except ValueError:
        raise ProblemError(f"setting {key}={text!r}: expected a {typ.__name__}",
                           key=key) from None


@functools.cache  # a Scenario is frozen and hashable; spec(), terminal_text and the checks ask
def _band_invariant(sc: Scenario):
    """:meth:`Scenario.band_invariant` (its docstring)."""
    sysm = sc.system()
    A, B, C = sysm.A_exact, sysm.B_exact, sysm.C_exact
    # relative coordinates: e' = e + A[0][2] r + B_gap a + C_gap al (A[0][1] = -A[0][2]),
    # r' = r - B_v a + C_vl al (the lead's speed row minus the ego's)
    T, bg, cg, bv, cl = A[0][2], B[0][0], C[0][0], B[1][0], C[2][0]
    kp, kv = Fraction(_KP), Fraction(_KV)
    Acl = ((1 + bg * kp, T + bg * kv), (-bv * kp, 1 - bv * kv))
    G = (cg, cl)
    wmax = max(abs(to_fraction(sc.al_min)), abs(to_fraction(sc.al_max)))
    lam, V = np.linalg.eig(np.array(Acl, float))
    if np.iscomplexobj(lam) and np.any(np.abs(np.imag(lam)) > 0):
        raise ProblemError("the platoon's feedback law has complex eigenvalues", key="d_max")
    Minv = np.linalg.inv(np.real(V))
    Minv /= np.abs(Minv).max(axis=1, keepdims=True)
    # short rationals (denominators <= 100) keep the windows' exact arithmetic cheap: the
    # check below makes the set invariant for whatever M this is
    M = tuple(tuple(Fraction(float(c)).limit_denominator(100) for c in row) for row in Minv)
    det = M[0][0] * M[1][1] - M[0][1] * M[1][0]
    Mi = ((M[1][1] / det, -M[0][1] / det), (-M[1][0] / det, M[0][0] / det))

    def mul(P, x):
        return tuple(P[i][0] * x[0] + P[i][1] * x[1] for i in range(2))

    MG = mul(M, G)
    lam_f = np.abs(np.real(lam))  # row i of M belongs to eigenvalue i
    if lam_f.max() >= 1:
        raise ProblemError("the platoon's feedback law is not stable", key="d_max")
    zeta = [Fraction(float(abs(MG[i]) * wmax) / (1 - float(lam_f[i])) * 1.02)
            .limit_denominator(100) for i in range(2)]
    for _ in range(100):
        verts = [mul(Mi, (s1 * zeta[0], s2 * zeta[1])) for s1 in (-1, 1) for s2 in (-1, 1)]
        reach = [max(abs(mul(M, mul(Acl, x))[i]) for x in verts) + abs(MG[i]) * wmax
                 for i in range(2)]
        if all(reach[i] <= zeta[i] for i in range(2)):
            break
        zeta = [max(zeta[i], reach[i] * Fraction(21, 20)).limit_denominator(100)
                for i in range(2)]
    else:
        raise ProblemError("no invariant terminal set found for the platoon's feedback law",
                           key="d_max")
    half = (to_fraction(sc.d_max) - to_fraction(sc.d_safe)) / 2
    e_max = max(abs(x[0]) for x in verts)
    r_max = max(abs(x[1]) for x in verts)
    a_ext = [kp * x[0] + kv * x[1] for x in verts]
    if e_max > half:
        raise ProblemError(f"the band [d_safe, d_max] is too narrow: the feedback law's "
                           f"invariant set needs |gap - d_mid| <= {float(e_max):.3g} m against "
                           f"lead accelerations up to {float(wmax):g} m/s^2, the band's half-width "
                           f"is {float(half):g} m", key="d_max")
    if min(a_ext) < to_fraction(sc.a_min) or max(a_ext) > to_fraction(sc.a_max):
        raise ProblemError(f"the platoon's feedback law needs accelerations in "
                           f"[{float(min(a_ext)):.3g}, {float(max(a_ext)):.3g}] m/s^2 on its "
                           f"invariant set, outside [a_min, a_max] = [{sc.a_min:g}, {sc.a_max:g}]"
                           " m/s^2: narrow the lead's [al_min, al_max] or widen the ego's",
                           key="a_max")
    if to_fraction(sc.vl_min) - r_max < 0 or to_fraction(sc.vl_max) + r_max \
            > to_fraction(sc.v_max):
        raise ProblemError(f"the ego's speed vl - r must stay in [0, v_max] for |r| <= "
                           f"{float(r_max):.3g} m/s: raise vl_min or v_max", key="vl_min")
    return M, tuple(zeta)


SPEC_KEYS = ("guarantee", "assume")
BUNDLED_DIR = Path(__file__).with_name("bundled")
#: The bundled scenario files, in the order ``rhsim list`` shows them.
BUNDLED = ("follow", "stop-and-go", "cut-in", "platoon")


def load_scenario_file(path: str | Path) -> Scenario:
    """A scenario from a TOML file: ``[scenario]`` takes any :class:`Scenario` setting (and
    ``base = "follow"`` to start from a bundled scenario; the default base is
    :class:`Scenario`'s defaults), ``[spec]`` takes ``guarantee`` and ``assume`` as STL text
    over :data:`scenarios.validate.SIGNALS`. The name is ``[scenario] name``, else the file's stem.

    Raises ProblemError (ProblemTypeError for a wrong type) naming the file and the key.
    """
    import tomllib

    from synth.validate import read_text_file

    path = Path(path)
    src = str(path)
    text = read_text_file(path, "scenario file (TOML)")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"not valid TOML: {exc}", src) from None
    unknown = sorted(set(data) - {"scenario", "spec"})
    if unknown:
        raise ProblemError(f"unknown table(s) {', '.join(unknown)}; a scenario file has "
                           "[scenario] and [spec]", src, key=unknown[0])
    table = data.get("scenario", {})
    spec = data.get("spec", {})
    for name, t in (("scenario", table), ("spec", spec)):
        if not isinstance(t, dict):
            raise ProblemTypeError(f"must be a table, got {type(t).__name__}", src, key=name)
    base_name = table.get("base")
    if base_name is None:
        base = Scenario(name=path.stem)
    elif not isinstance(base_name, str) or base_name not in BUNDLED:
        raise ProblemError(f"unknown base {base_name!r}; bundled scenarios: "
                           f"{', '.join(BUNDLED)}", src, key="scenario.base")
    else:
        base = dataclasses.replace(get_scenario(base_name), name=path.stem)
    known = {f.name: f for f in fields(Scenario)}
    changes: dict = {}
    for key, value in table.items():
        if key == "base":
            continue
        if key not in known or key in SPEC_KEYS:
            hint = f" ({key} goes in [spec])" if key in SPEC_KEYS else \
                f"; known: {', '.join(k for k in known if k not in SPEC_KEYS)}"
            raise ProblemError(f"unknown setting {key!r}{hint}", src, key=f"scenario.{key}")
        want = type(getattr(base, key))
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, want) or (want is int and isinstance(value, bool)):
            raise ProblemTypeError(f"expected a {want.__name__}, got {type(value).__name__} "
                                   f"{value!r}", src, key=f"scenario.{key}")
        changes[key] = value
    for key, value in spec.items():
        if key not in SPEC_KEYS:
            raise ProblemError(f"unknown key {key!r}; [spec] takes {', '.join(SPEC_KEYS)}",
                               src, key=f"spec.{key}")
        if not isinstance(value, str) or not value.strip():
            raise ProblemTypeError(f"expected STL text (a non-empty string), got {value!r}",
                                   src, key=f"spec.{key}")
        changes[key] = value.strip()
    try:
        return dataclasses.replace(base, **changes)
    except ProblemError as exc:
        key = exc.key or ""
        where = f"spec.{key}" if key in SPEC_KEYS else f"scenario.{key}" if key else None
        msg = str(exc)
        prefix = f"[{exc.key}]: "
        raise type(exc)(msg[len(prefix):] if msg.startswith(prefix) else msg, src,
                        key=where) from None


def resolve_scenario(text: str | Path) -> Scenario:
    """A bundled scenario by name, or a scenario file by path (``*.toml`` or an existing
    file)."""
    s = str(text)
    if s in BUNDLED:
        return get_scenario(s)
    if s.endswith(".toml") or Path(s).is_file():
        return load_scenario_file(s)
    return get_scenario(s)  # the error lists the known names


SCENARIOS: dict[str, Scenario] = {
    name: load_scenario_file(BUNDLED_DIR / f"{name}.toml") for name in BUNDLED}
"""The bundled scenarios, loaded from ``scenarios/bundled/*.toml`` (frozen values; derive
variants with ``Scenario.with_settings``)."""


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ProblemError(f"unknown scenario {name!r}; known scenarios: "
                           f"{', '.join(SCENARIOS)} (or a scenario file, FILE.toml)",
                           key="scenario") from None
