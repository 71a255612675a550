"""The solver contract: what every synthesizer of :mod:`synth.solvers` offers its callers.

A solver has a ``name`` (the key of :mod:`synth.solvers.registry`), the games it decides
(:class:`~synth.results.GameKind`) and an options type. :meth:`Solver.solve` takes a
:class:`~synth.problem.Problem`, the game, the margin eps and one budget -- ``timeout_s``
wall-clock seconds plus, where the options have one, ``max_calls`` oracle calls -- and
returns a :class:`~synth.results.SynthResult`. When the budget runs out the verdict is
"unknown" and ``SynthResult.stop`` says which part ran out (:class:`~synth.results.Stop`:
``calls`` or ``time``; ``gave-up`` when Z3 answered "unknown" for another reason): callers
decide on ``stop``, never on ``reason``'s text.

A caller that solves a sequence of related problems (the receding-horizon loop) does not
build a solver's options itself: it states what it has in a :class:`Offer` (hints, warm
counterexamples, a call budget, an encoding cache, whether it checks the answer itself) and
:meth:`Solver.options_from` keeps what that solver can use. Adding a method is one module
(its options type and a :class:`Solver`) plus one registration in
:mod:`synth.solvers.registry`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ..errors import InputError, InputTypeError
from ..problem import Problem
from ..results import GameKind, SynthResult


class UnknownSolverError(InputError):
    """A solver name the registry does not know (or a solver asked for a game it does not
    decide). ``name`` is the name asked for, ``known`` the names that would have worked."""

    def __init__(self, name: Any, known: Sequence[str], what: str = "method"):
        self.name = name
        self.known = tuple(known)
        super().__init__(f"unknown {what} {name!r}; expected one of {', '.join(self.known)}")


@dataclass(frozen=True)
class Offer:
    """What a caller has to offer a solve (each solver takes the part it can use,
    :meth:`Solver.options_from`).

    hints : sequence of (H, n) arrays
        Controller sequences to try first (a receding-horizon loop's preferred and previous
        plans). Refuted hints cost calls but change no guarantee.
    warm : sequence of (H, m) arrays
        Opponent sequences to start from instead of a sample of W.
    max_calls : int, optional
        The deterministic part of the budget (oracle calls).
    cache : optional
        An encoding cache from :meth:`Solver.cache` for an earlier problem of the same
        structure (``None``: none yet).
    winner_only : bool
        The caller checks the answer it executes itself and needs only a winner: the solver
        skips what serves other callers (re-verification, worst-case robustness, the affine
        solver's open-loop stage).
    """

    hints: Sequence = ()
    warm: Sequence = ()
    max_calls: int | None = None
    cache: Any = None
    winner_only: bool = False


class Solver(ABC):
    """One synthesis method under the contract of the module docstring."""

    name: str  # the registry's key (a ``Method`` for the open-loop solvers)
    games: tuple[GameKind, ...]  # the games it decides
    options_type: type  # the type of its ``options``

    @abstractmethod
    def solve(self, problem: Problem, game: GameKind, eps=None, *,
              timeout_s: float | None = None, options: Any = None,
              seed: int = 0) -> SynthResult:
        """Decide ``game`` on ``problem`` within the budget (arguments as
        :func:`synth.solve`, already checked); ``options`` of :attr:`options_type`."""

    @abstractmethod
    def options_from(self, offer: Offer) -> Any:
        """This solver's options built from what a caller offers (the rest is ignored)."""

    def uses(self) -> frozenset[str]:
        """The fields of :class:`Offer` this solver's :meth:`options_from` takes."""
        return frozenset()

    def cache(self, problem: Problem, previous: Any = None) -> Any:
        """An encoding cache for ``problem``: ``previous`` when it fits, a new one otherwise;
        ``None`` for a solver that keeps none."""
        return None

    def check_options(self, options: Any) -> Any:
        """``options``, or this solver's defaults; a wrong type is an InputTypeError."""
        if options is None:
            return self.options_type()
        if type(options) is not self.options_type:
            raise InputTypeError(f"method {str(self.name)!r} takes options of type "
                                 f"{self.options_type.__name__}, got {type(options).__name__}")
        return options


__all__ = ["Offer", "Solver", "UnknownSolverError"]
