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
    d_safe: float = 5.0  # [m] the gap phi requires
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
    reactive: bool = False  # try a reactive tree when no dominant plan exists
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
        return longitudinal_model(self.policy_frequency, self.simulation_frequency)

    @property
    def assume_text(self) -> str:
        """The assumption the run is judged with: the file's ``assume`` as written, else the
        lead that never reverses slackened by ``assume_margin`` (module docstring)."""
        return self.assume or f"vl >= {_n(-self.assume_margin)}"

    @property
    def guarantee_text(self) -> str:
        """The step-wise guarantee: the file's ``guarantee``, else the default one."""
        return self.guarantee or f"gap >= {_n(self.d_safe)} & v >= 0 & v <= {_n(self.v_max)}"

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

        # the controller plans with the exact assumption (vl >= 0, or the file's own)
        return Spec(guarantee=parse(self.guarantee_text), assume=parse(self.assume or "vl >= 0"),
                    judge=parse(self.phi_text),
                    bounds={"a": [a_min, a_max], "al": [self.al_min, self.al_max]},
                    safe_action=safe_action, preferred=preferred,
                    terminal=parse(self.terminal_text), tail=(a_min,))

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


SPEC_KEYS = ("guarantee", "assume")
BUNDLED_DIR = Path(__file__).with_name("bundled")
#: The bundled scenario files, in the order ``rhsim list`` shows them.
BUNDLED = ("follow", "stop-and-go", "cut-in")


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
