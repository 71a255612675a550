"""The atomic predicates of a run's spec, as the figures draw them: thresholds on the signals
they read, and their robustness over a recorded run.

A run is judged by ``phi = assume -> guarantee`` (:attr:`scenarios.library.Scenario.phi_text`,
recorded as ``summary["phi"]``). Its robust semantics (the paper's Sec. 2, Eq. robust_STL) is
built from the predicates ``mu = sum(c_i s_i) op k`` with robustness ``lhs - k`` (``>=``, ``>``)
or ``k - lhs`` (``<=``, ``<``); ``rho(phi, t)`` is a min/max of these values (and of their
shifts in time). So the predicate whose value equals the headline robustness explains it: the
default ``follow`` run's robustness 0 is ``v >= 0`` at a standstill, while ``gap >= 5`` kept a
margin of 1 m.

Each predicate is taken from the negation normal form (:func:`synth.nnf`) of the guarantee
(and of the assumption), so its operator is the polarity it has in ``phi``: ``!(gap < 5)`` is
drawn as ``gap >= 5``. The values are :func:`synth.robustness_trace` of the predicate alone,
on the trace the run is judged on (:func:`run_trace`). No matplotlib here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

import synth
from synth.stl import Implies, Pred

#: The signals of a run, in the order a predicate's threshold panel is chosen: a predicate is
#: drawn on the panel of the first of these it reads (``gap >= 1.5*v`` on the gap panel).
SIGNALS = ("gap", "v", "vl", "a", "al")


@dataclass(frozen=True)
class Atom:
    """One atomic predicate of ``phi``: ``pred`` in NNF polarity, from the ``guarantee`` or
    the ``assume`` side, printed as ``text``."""

    pred: Pred
    role: str  # "guarantee" or "assume"
    text: str

    @property
    def signal(self) -> str | None:
        """The signal whose panel shows the threshold (None: reads none of :data:`SIGNALS`)."""
        names = {n for n, c in self.pred.terms if c != 0}
        return next((s for s in SIGNALS if s in names), None)

    def threshold(self, trace: Mapping[str, np.ndarray]) -> np.ndarray:
        """The value of :attr:`signal` at which the predicate is tight, at each step: ``(k -
        sum of the other terms) / c``, constant for a one-signal predicate."""
        s = self.signal
        c = float(dict(self.pred.terms)[s])
        n = len(trace[s])
        rest = np.zeros(n)
        for name, ci in self.pred.terms:
            if name != s:
                rest += float(ci) * np.asarray(trace[name], dtype=float)
        return (float(self.pred.const) - rest) / c

    @property
    def constant(self) -> bool:
        """True when the threshold does not depend on time (one signal read)."""
        return sum(1 for _, c in self.pred.terms if c != 0) == 1

    @property
    def violated_below(self) -> bool:
        """True when the predicate fails with :attr:`signal` below its threshold."""
        c = float(dict(self.pred.terms)[self.signal])
        return (self.pred.sign > 0) == (c > 0)

    def robustness(self, trace: Mapping[str, np.ndarray]) -> np.ndarray:
        """``rho(pred, t)`` at every step of ``trace`` (:func:`synth.robustness_trace`)."""
        return np.asarray(synth.robustness_trace(self.pred, trace), dtype=float)


def atoms(phi_text: str) -> list[Atom]:
    """The distinct atomic predicates of ``phi`` (text), the guarantee's first, then the
    assumption's. A top-level implication ``A -> G`` is read as assumption ``A`` and guarantee
    ``G`` (how :meth:`scenarios.specs.SpecFamily.phi` writes it); anything else is all
    guarantee. Raises :class:`synth.SpecSyntaxError` on unparsable text."""
    phi = synth.parse(phi_text)
    sides = [("guarantee", phi.rhs), ("assume", phi.lhs)] if isinstance(phi, Implies) \
        else [("guarantee", phi)]
    out: list[Atom] = []
    seen: set[tuple[str, Pred]] = set()
    for role, f in sides:
        for p in synth.predicates(synth.nnf(f)):
            if (role, p) not in seen:
                seen.add((role, p))
                out.append(Atom(p, role, synth.to_text(p)))
    return out


def run_trace(tr: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The trace a run is judged on (as :func:`scenarios.episode.robustness_per_step`): the
    states ``gap, v, vl`` of the N+1 rows and the inputs ``a = u``, ``al = w`` of the N steps
    padded with their last values for the final state."""
    u, w = np.asarray(tr["u"], dtype=float), np.asarray(tr["w"], dtype=float)
    return {"gap": np.asarray(tr["gap"], dtype=float), "v": np.asarray(tr["v"], dtype=float),
            "vl": np.asarray(tr["vl"], dtype=float), "a": np.append(u, u[-1:]),
            "al": np.append(w, w[-1:])}


def per_predicate(phi_text: str, tr: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``{text: rho(pred, t) for t = 0..N}`` for each guarantee predicate of ``phi`` on the
    run ``tr`` (:func:`run_trace`); the assumption's under ``"assume: TEXT"``."""
    trace = run_trace(tr)
    return {(a.text if a.role == "guarantee" else f"assume: {a.text}"): a.robustness(trace)
            for a in atoms(phi_text) if all(n in trace for n in a.pred.signals)}


def headway(gap: np.ndarray, v: np.ndarray, v_min: float = 0.1) -> np.ndarray:
    """Time headway ``gap / v`` [s] (NaN where the ego is slower than ``v_min`` m/s)."""
    gap, v = np.asarray(gap, dtype=float), np.asarray(v, dtype=float)
    out = np.full(gap.shape, np.nan)
    ok = v > v_min
    out[ok] = gap[ok] / v[ok]
    return out


def time_to_collision(gap: np.ndarray, v: np.ndarray, vl: np.ndarray,
                      closing_min: float = 1e-3) -> np.ndarray:
    """Time to collision ``gap / (v - vl)`` [s] at constant speeds, where the ego closes in
    (``v - vl > closing_min``); NaN elsewhere (no collision at constant speeds)."""
    gap = np.asarray(gap, dtype=float)
    closing = np.asarray(v, dtype=float) - np.asarray(vl, dtype=float)
    out = np.full(gap.shape, np.nan)
    ok = closing > closing_min
    out[ok] = gap[ok] / closing[ok]
    return out


def first_violation(rho_t: np.ndarray | None) -> int | None:
    """The first step ``t`` with ``rho(phi, t) < 0`` (None: none)."""
    if rho_t is None or not len(rho_t):
        return None
    bad = np.flatnonzero(np.asarray(rho_t) < 0)
    return int(bad[0]) if len(bad) else None
