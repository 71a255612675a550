"""A finite-horizon game: a linear system, bounded inputs and disturbances, an STL spec.

The game is the paper's Sec. 3 problem statement: find ``u`` in ``U^H`` with
``forall w in W^H: (u, w) |= phi`` from the initial state ``x0``. ``Problem.from_toml`` loads
the problem-file format (see ``scenarios/games/*.toml``) and reports every mistake with the file
name and the offending key.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from . import validate
from .errors import (
    BoundsError,
    ProblemError,
    ProblemTypeError,
    ShapeError,
    SpecSyntaxError,
    SynthError,
)
from .lipschitz import LipschitzBounds, lipschitz_bounds
from .objective import Objective, ObjectiveError, parse_objective
from .parser import parse
from .robustness import robustness
from .stl import Formula, signals, to_fraction
from .systems import Box, Choices, LinearSystem, make_set

SignalSet = Box | Choices

_TOP_KEYS = {"system", "bounds", "spec", "synth", "objective", "description"}
_SYSTEM_KEYS = {"states", "inputs", "disturbances", "A", "B", "C", "c", "x0"}
_SPEC_KEYS = {"horizon", "formula"}
_SYNTH_KEYS = {"eps", "method", "game", "timeout"}


@dataclass(frozen=True, eq=False)
class Problem:
    """One finite-horizon game.

    Parameters
    ----------
    system : LinearSystem
        ``x' = A x + B u + C w + c``.
    x0 : sequence of numbers, length n_x
        Initial state (stored as exact Fractions).
    bounds : mapping name -> Box | Choices | [lo, hi] | {"choices": [...]}
        One set per input and per disturbance; the same set at every step.
    formula : Formula or str
        The specification, evaluated at t = 0 on the trajectory of H steps; it may read states
        at steps 0..H and inputs/disturbances at steps 0..H-1.
    horizon : int
        H >= 1.
    eps : number or None
        The robustness margin the eps-complete synthesizer is complete for (> 0).
    step_bounds : mapping (name, t) -> set, optional
        Overrides of ``bounds`` at single steps (a degenerate ``Box(v, v)`` fixes a value, as the
        receding-horizon loop does for the executed past).
    objective : Objective or str, optional
        A convex piecewise-linear cost over the states and inputs (:mod:`synth.objective`),
        e.g. ``"abs(v - 25) + 0.1*abs(a)"``, summed over the nominal run; eps-cegis then
        returns a cost-optimal certified controller (:mod:`synth.solvers.eps_cegis`). A
        problem file gives it as ``[objective]`` with ``minimize = "..."`` and optionally
        ``nominal = { al = 0 }``.
    """

    system: LinearSystem
    x0: tuple
    bounds: Mapping[str, SignalSet]
    formula: Formula
    horizon: int
    eps: Fraction | None = None
    step_bounds: Mapping[tuple[str, int], SignalSet] = field(default_factory=dict)
    source: str | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    objective: Objective | str | None = None

    def __post_init__(self) -> None:
        src = self.source
        set_ = object.__setattr__
        if isinstance(self.formula, str):
            try:
                set_(self, "formula", parse(self.formula))
            except SpecSyntaxError as exc:
                raise ProblemError(str(exc), src, "spec.formula") from exc
        if not isinstance(self.formula, Formula):
            raise ProblemTypeError(f"formula must be an STL Formula or text, got "
                                   f"{type(self.formula).__name__}", src, "spec.formula")
        H = validate.check_horizon(self.horizon, src)
        set_(self, "horizon", H)
        sysm = self.system
        if not isinstance(sysm, LinearSystem):
            raise ProblemTypeError(f"system must be a synth.systems.LinearSystem, got "
                                   f"{type(sysm).__name__}", src, "system")
        x0 = self._checked_x0(src)
        if not isinstance(self.bounds, Mapping):
            raise ProblemTypeError(f"bounds must be a mapping name -> [lo, hi] or "
                                   f"{{'choices': [...]}}, got {type(self.bounds).__name__}",
                                   src, "bounds")
        if not isinstance(self.step_bounds, Mapping):
            raise ProblemTypeError(f"step_bounds must be a mapping (name, step) -> set, got "
                                   f"{type(self.step_bounds).__name__}", src, "step_bounds")
        self._check_x0_length(x0, src)
        set_(self, "x0", x0)
        players = list(sysm.inputs) + list(sysm.disturbances)
        unknown = sorted(set(self.bounds) - set(players))
        if unknown:
            raise ProblemError(
                f"bounds for unknown name(s) {', '.join(unknown)}; inputs are "
                f"{list(sysm.inputs)}, disturbances {list(sysm.disturbances)}", src, "bounds")
        missing = [n for n in players if n not in self.bounds]
        if missing:
            raise ProblemError(
                f"no bounds for {', '.join(missing)}: give one [lo, hi] or "
                f"{{ choices = [...] }} per input and disturbance", src, "bounds")
        sets = {}
        for n in players:
            try:
                b = self.bounds[n]
                sets[n] = make_set(b.tolist() if isinstance(b, np.ndarray) else b)
            except BoundsError as exc:
                raise ProblemError(str(exc), src, f"bounds.{n}") from exc
        set_(self, "bounds", sets)
        set_(self, "step_bounds", self._checked_steps(src, H, sets))
        if self.eps is not None:
            set_(self, "eps", validate.check_eps(self.eps, src))
        if not isinstance(self.options, Mapping):
            raise ProblemTypeError("options must be a mapping", src, "synth")
        self._check_formula_names(src)
        set_(self, "objective", self._bound_objective(src))
        validate.check_problem(self)

    def _checked_x0(self, src) -> tuple:
        if isinstance(self.x0, (str, bytes, Mapping)) or not isinstance(
                self.x0, (Sequence, np.ndarray)):
            raise ProblemTypeError(f"x0 must be a list of numbers, got "
                                   f"{type(self.x0).__name__}", src, "system.x0")
        try:
            return tuple(to_fraction(v) for v in np.asarray(self.x0, dtype=object).ravel()) \
                if isinstance(self.x0, np.ndarray) else tuple(to_fraction(v) for v in self.x0)
        except (SynthError, TypeError) as exc:
            raise ProblemError(f"x0 must be a list of numbers: {exc}", src, "system.x0") from exc

    def _check_x0_length(self, x0: tuple, src) -> None:
        sysm = self.system
        if len(x0) != len(sysm.states):
            raise ProblemError(
                f"x0 has {len(x0)} entries but the system has {len(sysm.states)} states "
                f"({', '.join(sysm.states)})", src, "system.x0")

    def _checked_steps(self, src, H: int, sets: Mapping, known: Mapping | None = None) -> dict:
        """The step bounds checked and made sets; an entry that is (the same key and the same
        set object as) one of ``known``, already checked, is kept as it is."""
        steps = {}
        for k, s in dict(self.step_bounds).items():
            if known is not None and known.get(k, steps) is s:
                steps[k] = s
                continue
            n, t = k if isinstance(k, tuple) and len(k) == 2 else (k, None)
            if n not in sets or not validate.is_int(t) or not 0 <= t < H:
                raise ProblemError(f"step bound for {n!r} at step {t}: expected an input or "
                                   f"disturbance and a step in 0..{H - 1}", src, "step_bounds")
            try:
                steps[(n, int(t))] = make_set(s.tolist() if isinstance(s, np.ndarray) else s)
            except BoundsError as exc:
                raise ProblemError(str(exc), src, "step_bounds") from exc
        return steps

    def with_data(self, x0, step_bounds: Mapping) -> Problem:
        """This problem with another initial state and other step bounds, each checked as
        the constructor checks it (x0's entries, length and magnitudes; each step bound's
        name, step and set; the states' growth bound, which reads x0). What they do not
        change -- the system, the bounds, the formula, the objective, eps -- was checked
        when this problem was made and is not checked again. A receding-horizon loop's
        windows share all of it step after step (:func:`mpc.spec.window_problem`); the
        result equals ``replace(x0=x0, step_bounds=step_bounds)``."""
        new = object.__new__(Problem)
        set_ = object.__setattr__
        for f in dataclasses.fields(self):
            set_(new, f.name, getattr(self, f.name))
        set_(new, "x0", x0)
        set_(new, "step_bounds", step_bounds)
        src = self.source
        x0 = new._checked_x0(src)
        new._check_x0_length(x0, src)
        set_(new, "x0", x0)
        if not isinstance(step_bounds, Mapping):
            raise ProblemTypeError(f"step_bounds must be a mapping (name, step) -> set, got "
                                   f"{type(step_bounds).__name__}", src, "step_bounds")
        set_(new, "step_bounds", new._checked_steps(src, self.horizon, self.bounds,
                                                    known=self.step_bounds))
        validate.check_data(new)
        return new

    def _bound_objective(self, src) -> Objective | None:
        """The objective parsed and checked against the system's names and the
        disturbances' bounds (``ObjectiveError`` at key ``objective``)."""
        obj, sysm = self.objective, self.system
        names = {"states": sysm.states, "inputs": sysm.inputs,
                 "disturbances": sysm.disturbances}
        try:
            if isinstance(obj, str):
                obj = parse_objective(obj, **names)
            elif isinstance(obj, Objective):
                obj.check_names(**names)
            elif obj is not None:
                raise ProblemTypeError(f"objective must be a synth.objective.Objective or text "
                                       f"such as 'abs(v - 25) + 0.1*abs(a)', got "
                                       f"{type(obj).__name__}", src, "objective")
        except ObjectiveError as exc:
            raise exc.located(src, "objective") from None
        if obj is not None:
            validate.check_objective(obj, self.bounds, src)
        return obj

    def _check_formula_names(self, src) -> None:
        sysm, H = self.system, self.horizon
        known = set(sysm.states) | set(sysm.inputs) | set(sysm.disturbances)
        unknown = sorted(signals(self.formula) - known)
        if unknown:
            raise ProblemError(
                f"formula names unknown signal(s) {', '.join(unknown)}; known: states "
                f"{list(sysm.states)}, inputs {list(sysm.inputs)}, disturbances "
                f"{list(sysm.disturbances)}", src, "spec.formula")
        players = set(sysm.inputs) | set(sysm.disturbances)
        for p, last in validate.last_reads(self.formula).items():
            for n in p.signals:
                limit = H - 1 if n in players else H
                if last > limit:
                    kind = "inputs and disturbances" if n in players else "states"
                    raise ProblemError(
                        f"formula reads {n} at step {last}, past the horizon: with horizon {H} "
                        f"{kind} exist at steps 0..{limit} (increase spec.horizon or shorten "
                        f"the formula's windows)", src, "spec.formula")

    # ----------------------------------------------------------------- loading

    @classmethod
    def from_toml(cls, path: str | Path) -> Problem:
        """Load and validate a problem file; errors name the file and the offending key."""
        path = Path(path)
        src = str(path)
        text = validate.read_text_file(path, "problem file (TOML)")
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ProblemError(f"not valid TOML: {exc}", src) from exc
        return cls.from_dict(data, source=src)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str | None = None) -> Problem:
        src = source
        validate.check_mapping(data, src)
        _only(data, _TOP_KEYS, src, None)
        for sec in ("system", "bounds", "spec"):
            if sec not in data:
                raise ProblemError(f"missing section [{sec}]", src, sec)
            if not isinstance(data[sec], Mapping):
                raise ProblemError(f"[{sec}] must be a table", src, sec)
        sysd, spec = data["system"], data["spec"]
        synth = data.get("synth", {})
        if not isinstance(synth, Mapping):
            raise ProblemTypeError("[synth] must be a table", src, "synth")
        _only(sysd, _SYSTEM_KEYS, src, "system")
        _only(spec, _SPEC_KEYS, src, "spec")
        _only(synth, _SYNTH_KEYS, src, "synth")
        for k in ("states", "A", "B", "x0"):
            if k not in sysd:
                raise ProblemError(f"missing key {k!r}", src, f"system.{k}")
        for k in ("horizon", "formula"):
            if k not in spec:
                raise ProblemError(f"missing key {k!r}", src, f"spec.{k}")
        _check_file_values(sysd, data["bounds"], spec, synth, src)
        inputs = sysd.get("inputs", [])
        dists = sysd.get("disturbances", [])
        nx = len(sysd["states"])
        C = sysd.get("C", [[] for _ in range(nx)] if not dists else None)
        if C is None:
            raise ProblemError("disturbances are named but there is no matrix C", src, "system.C")
        try:
            system = LinearSystem(sysd["A"], sysd["B"], C, sysd.get("c"), states=sysd["states"],
                                  inputs=inputs, disturbances=dists)
        except (ShapeError, SynthError, TypeError, ValueError) as exc:
            # the messages of synth.systems start with the matrix's name ("B has shape ...",
            # "A[0, 2] is not a finite number ..."): report that key, not just the section
            m = re.match(r"(A|B|C|c)\b", str(exc))
            key = f"system.{m.group(1)}" if m else "system"
            raise ProblemError(str(exc), src, key) from exc
        bounds = data["bounds"]
        for name, spec_ in bounds.items():
            if isinstance(spec_, Mapping):
                _only(spec_, {"choices"}, src, f"bounds.{name}")
        if not isinstance(spec["formula"], str):
            raise ProblemError("formula must be a string", src, "spec.formula")
        options = {k: v for k, v in synth.items() if k != "eps"}
        objective = _file_objective(data.get("objective"), system, src)
        return cls(system=system, x0=sysd["x0"], bounds=bounds, formula=spec["formula"],
                   horizon=spec["horizon"], eps=synth.get("eps"), source=src, options=options,
                   objective=objective)

    def replace(self, **changes) -> Problem:
        return dataclasses.replace(self, **changes)

    # ----------------------------------------------------------------- structure

    @property
    def n_u(self) -> int:
        return len(self.system.inputs)

    @property
    def n_w(self) -> int:
        return len(self.system.disturbances)

    def set_at(self, name: str, t: int) -> SignalSet:
        """The set of ``name`` at step ``t`` (a step override, else the name's bounds)."""
        return self.step_bounds.get((name, t), self.bounds[name])

    def flat_sets(self, side: str) -> list[SignalSet]:
        """Sets of the flattened sequence (time-major): ``side`` is "u" or "w"."""
        names = self.system.inputs if side == "u" else self.system.disturbances
        return [self.set_at(n, t) for t in range(self.horizon) for n in names]

    @cached_property
    def lipschitz(self) -> LipschitzBounds:
        """L_u and L_w of rho(phi) in the infinity norm (see :mod:`synth.lipschitz`).

        They depend on the formula, the system and H only (not on x0 or the sets), so they
        are cached across problems: a receding-horizon loop asks for the same ones each step.
        """
        return _lipschitz_cached(self.formula, self.system, self.horizon)

    # ----------------------------------------------------------------- numerics

    def simulate(self, u: np.ndarray, w: np.ndarray) -> dict[str, np.ndarray]:
        """The numeric trace for input and disturbance sequences of shape (H, n_u), (H, n_w)."""
        x0 = np.array([float(v) for v in self.x0])
        u = np.asarray(u, float).reshape(self.horizon, self.n_u)
        w = np.asarray(w, float).reshape(self.horizon, self.n_w)
        return self.system.trace(x0, u, w)

    def rho(self, u, w) -> float:
        """rho(phi, 0) of the run from x0 under u, w, in floats (exact checks go through Z3)."""
        return float(robustness(self.formula, self.simulate(u, w), 0))


@lru_cache(maxsize=256)
def _lipschitz_cached(formula: Formula, system: LinearSystem, horizon: int) -> LipschitzBounds:
    return lipschitz_bounds(formula, system, horizon)


def _check_file_values(sysd, bounds, spec, synth, src) -> None:
    """Types and magnitudes of a problem file's entries (numbers are never read from
    strings), before anything is built from them."""
    from .results import GAMES, METHODS

    for k in ("states", "inputs", "disturbances"):
        v = sysd.get(k, [])
        if not isinstance(v, (list, tuple)) or not all(isinstance(n, str) for n in v):
            raise ProblemTypeError(f"{k} must be a list of names (strings), got {v!r}", src,
                                   f"system.{k}")
    for k in ("A", "B", "C", "c", "x0"):
        if k in sysd:
            validate.check_file_matrix(sysd[k], src, f"system.{k}")
    for name, b in bounds.items():
        key = f"bounds.{name}"
        if isinstance(b, Mapping):
            _only(b, {"choices"}, src, key)
        vals = b.get("choices") if isinstance(b, Mapping) else b
        if not isinstance(vals, (list, tuple)):
            raise ProblemTypeError(f"expected [lo, hi] or {{ choices = [...] }}, got {b!r}",
                                   src, key)
        for v in vals:
            validate.check_file_number(v, src, key)
    validate.check_horizon(spec["horizon"], src)
    if "eps" in synth:
        validate.check_file_number(synth["eps"], src, "synth.eps")
        validate.check_eps(synth["eps"], src)
    if "timeout" in synth:
        validate.check_timeout(synth["timeout"], src, "synth.timeout", err=ProblemError)
    for k, known in (("method", METHODS), ("game", (*GAMES, "reactive"))):
        if k in synth and (not isinstance(synth[k], str) or synth[k] not in known):
            raise ProblemError(f"unknown {k} {synth[k]!r}; expected one of {', '.join(known)}",
                               src, f"synth.{k}")
    if synth.get("game") == "reactive" and "method" in synth:
        raise ProblemError("game 'reactive' builds its own trees: it takes no method", src,
                           "synth.method")


def _file_objective(table, system: LinearSystem, src) -> Objective | None:
    """The ``[objective]`` table: ``minimize`` parsed against the system's names (errors
    at ``objective.minimize``, the caret in the file's text), then ``nominal``."""
    if table is None:
        return None
    validate.check_objective_table(table, src)
    names = {"states": system.states, "inputs": system.inputs,
             "disturbances": system.disturbances}
    try:
        obj = parse_objective(table["minimize"], **names)
    except ObjectiveError as exc:
        raise exc.located(src, "objective.minimize") from None
    try:
        obj = dataclasses.replace(obj, nominal=tuple(table.get("nominal", {}).items()))
        obj.check_names(**names)
    except ObjectiveError as exc:
        raise exc.located(src, "objective.nominal") from None
    return obj


def _only(table: Mapping, allowed: set[str], src, section: str | None) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        where = f"{section}.{extra[0]}" if section else extra[0]
        raise ProblemError(
            f"unknown key(s) {', '.join(extra)}; expected one of {', '.join(sorted(allowed))}",
            src, where)
