"""What a solve returns: :class:`SynthResult` and the enums of verdicts, methods and games.

The enums are :class:`enum.StrEnum`, so a member equals its string (``Verdict.DOMINANT ==
"dominant"``) and JSON writes it as that string.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from fractions import Fraction
from typing import Any

import numpy as np

# Above this an oracle-call bound is written to JSON as a float (readers' integers are often
# 53-bit floats; a float keeps the magnitude readable).
_JSON_INT_LIMIT = 10**15
# JSON reports seconds to the microsecond (finer digits are timer noise).
_SECONDS_DIGITS = 6


class Verdict(StrEnum):
    """The answer of a solve."""

    DOMINANT = "dominant"   # an open-loop controller wins against every opponent sequence
    REACTIVE = "reactive"   # only a causal decision tree wins (game "reactive")
    NONE = "none"           # no controller (of worst-case robustness >= eps, see ``eps``)
    UNKNOWN = "unknown"     # a budget ran out or a solver gave up


class Method(StrEnum):
    """The synthesis algorithms of the paper's Sec. 3 and its baselines."""

    EPS_CEGIS = "eps-cegis"    # Alg. 2 + Alg. 3 (synth.solvers.eps_cegis)
    NAIVE = "naive"            # Alg. 1 (synth.solvers.naive)
    MEMORYLESS = "memoryless"  # Raman et al.'s bounded scheme (synth.solvers.memoryless)
    Z3_DIRECT = "z3-direct"    # one quantified Z3 query (synth.solvers.z3_direct)


class GameKind(StrEnum):
    """Which game is solved: open loop for either player, or the reactive hierarchy."""

    DOMINANT = "dominant"          # exists u forall w: phi
    ENV_DOMINANT = "env-dominant"  # exists w forall u: not phi (end of Sec. 3)
    REACTIVE = "reactive"          # a causal decision tree (Sec. 4, synth.solvers.reactive)
    AFFINE = "affine"              # a tree of affine nodes of a fixed depth (synth.solvers.affine)


class Stop(StrEnum):
    """Why a solve stopped (``SynthResult.stop``): the loop and the benchmarks decide on it,
    never on ``SynthResult.reason``'s text."""

    DECIDED = "decided"   # the search reached its verdict (dominant, reactive or none)
    CALLS = "calls"       # the oracle-call budget ran out (deterministic)
    TIME = "time"         # the wall-clock budget ran out (or Z3's timeout / cancellation)
    GAVE_UP = "gave-up"   # Z3 answered "unknown" for another reason


METHODS: tuple[Method, ...] = tuple(Method)
GAMES: tuple[GameKind, ...] = (GameKind.DOMINANT, GameKind.ENV_DOMINANT)  # the open-loop games
ALL_GAMES: tuple[GameKind, ...] = tuple(GameKind)


@dataclass(frozen=True, kw_only=True)
class SolveOptions:
    """What every solver's options have (each solver subclasses it with its own tuning).

    worst_case_robustness : bool
        Compute ``SynthResult.robustness`` of a dominant controller (one ``Optimize`` call).
    reverify : bool
        Re-check a dominant controller in a second solver before returning it (default). A
        caller that checks the returned controls itself with the independent
        :func:`synth.exact.verify` (the receding-horizon loop does, on the numbers it
        executes) may skip this second check and the check of the floats
        (``float_certified`` stays ``None``); the verdict still rests on the oracle's exact
        "no refuting disturbance" answer for exactly these rationals.
    """

    worst_case_robustness: bool = True
    reverify: bool = True


@dataclass
class SynthResult:
    """The outcome of one :func:`solve` call, with its evidence and statistics.

    ``controls_exact`` holds the winning player's sequence (H rows of n exact rationals; n =
    n_u, or n_w for ``game="env-dominant"``) when ``verdict`` is "dominant": these are the
    numbers the exact Z3 check verified. ``controls`` is the same sequence as an (H, n) float
    array, each value rounded to the nearest float; where the worst-case robustness is 0 the
    rounded numbers may lose (a game whose only winning input is 5/6 has the float
    0.8333333333333334). ``float_certified`` says whether the float array *itself* passes the
    exact check: True when every exact value is a binary float already, otherwise the result
    of one more exact check of the floats' binary values; ``None`` when there are no controls
    or that check ran out of time. ``robustness`` is the worst-case robustness of the exact
    controls over the opponent's set. ``eps`` is the margin a "none" is complete for (``None``
    when the method decides the exact Boolean question).

    ``boxes`` lists eps-cegis's removed boxes as (float center, float radius);
    ``boxes_exact`` the same boxes exactly, as ``(center, radius, w)`` with ``w`` the
    counterexample whose robustness is ``< eps`` on the whole open box (Lemma 2).
    ``oracle_calls`` counts every solver query of the search (candidate queries, adversary
    queries); the final exact re-verification and the worst-case robustness are not search
    queries and are not counted. ``oracle_call_bound`` bounds ``oracle_calls`` (see
    :func:`synth.solvers.eps_cegis.eps_cegis` for its argument).

    ``objective`` is the exact cost (:meth:`synth.objective.Objective.evaluate`) of
    ``controls_exact`` when the problem has an objective and the solver optimizes it
    (eps-cegis, the candidate oracle of optimal eps-CEGIS); ``None`` otherwise.
    """

    verdict: Verdict
    method: str
    game: str
    controls: np.ndarray | None = None
    controls_exact: tuple[tuple[Fraction, ...], ...] | None = None
    robustness: float | None = None
    float_certified: bool | None = None
    counterexamples: list[np.ndarray] = field(default_factory=list)
    boxes: list[tuple[np.ndarray, float]] = field(default_factory=list)
    boxes_exact: list[tuple[tuple[Fraction, ...], Fraction, tuple[Fraction, ...]]] = \
        field(default_factory=list)
    iterations: int = 0
    oracle_calls: int = 0
    seconds: float = 0.0
    oracle_call_bound: int | None = None
    eps: float | None = None
    lipschitz: float | None = None
    reason: str = ""
    tree: Any = None
    stop: Stop = Stop.DECIDED
    objective: Fraction | None = None

    def to_json(self) -> dict:
        """A JSON-ready dict (the keys ``rhsim solve --json`` prints); every value is valid
        JSON (no ``Infinity`` or ``NaN``).

        * ``"controls"``: the float array (or ``null``); ``"controls_exact"``: the verified
          exact values as strings ``"p/q"`` (``"3"`` for an integer), rows like
          ``"controls"``, parseable with ``fractions.Fraction``; ``"float_certified"``: see
          the class docstring.
        * ``"robustness"``: a finite float or ``null``. An infinite worst-case robustness
          (a constant-true objective) is ``null`` with ``"robustness_unbounded": "inf"``
          (``"-inf"`` for a constant-false one); ``"robustness_unbounded"`` is ``null``
          otherwise.
        * ``"oracle_call_bound"``: an integer, a float above ``10**15`` (an integer when even
          that overflows), or ``null``.
        * ``"objective"``: the exact cost of ``"controls_exact"`` as a rational string
          (``"p/q"``, ``"3"``); ``null`` without an objective or without controls (a
          re-verification that timed out drops the controls).
        """
        bound = self.oracle_call_bound
        if bound is not None and bound > _JSON_INT_LIMIT:
            try:
                bound = float(bound)
            except OverflowError:
                pass  # JSON integers have no size limit
        rob, unbounded = self.robustness, None
        if rob is not None and not math.isfinite(rob):
            rob, unbounded = None, ("inf" if rob > 0 else "-inf")
        exact = None if self.controls_exact is None else \
            [[str(c) for c in row] for row in self.controls_exact]
        out = {
            "verdict": str(self.verdict),
            "method": self.method,
            "game": str(self.game),
            "controls": None if self.controls is None else self.controls.tolist(),
            "controls_exact": exact,
            "float_certified": self.float_certified,
            "robustness": rob,
            "robustness_unbounded": unbounded,
            "iterations": self.iterations,
            "oracle_calls": self.oracle_calls,
            "seconds": round(self.seconds, _SECONDS_DIGITS),
            "oracle_call_bound": bound,
            "eps": self.eps,
            "lipschitz": self.lipschitz,
            "counterexamples": [c.tolist() for c in self.counterexamples],
            "boxes": len(self.boxes),
            "reason": self.reason,
            "stop": str(self.stop),
            "objective": None if self.objective is None or self.controls_exact is None
            else str(self.objective),
        }
        if self.tree is not None:
            out["tree"] = self.tree.to_json()
        return out


__all__ = ["ALL_GAMES", "GAMES", "METHODS", "GameKind", "Method", "SolveOptions", "Stop",
           "SynthResult", "Verdict"]
