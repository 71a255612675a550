"""Typed errors of rhsim.

Every user-facing error is a :class:`SynthError`; those caused by bad input also inherit
:class:`ValueError`, so callers that only know the standard library can still catch them.
"""

from __future__ import annotations


class SynthError(Exception):
    """Base class of every error rhsim raises on purpose."""


class SpecSyntaxError(SynthError, ValueError):
    """A formula's text does not parse. The message shows the text with a caret at the fault."""

    def __init__(self, message: str, text: str, pos: int):
        self.text = text
        self.pos = pos
        self.reason = message
        caret = " " * pos + "^"
        super().__init__(f"{message} at position {pos}:\n  {text}\n  {caret}")

    def inline(self) -> str:
        """The message on one line, the fault marked in the text: ``x >= >>>)``."""
        before, after = self.text[:self.pos], self.text[self.pos:]
        return f"{self.reason} at position {self.pos}: {before}>>>{after}"


class TraceError(SynthError, ValueError):
    """A trace cannot be evaluated: a missing signal, ragged lengths, NaN, or too short."""


class ShapeError(SynthError, ValueError):
    """A matrix or vector has the wrong shape, or names do not match dimensions."""


class ShapeTypeError(ShapeError, TypeError):
    """A matrix or vector of the wrong type (a string, None, a number): also a TypeError."""


class BoundsError(SynthError, ValueError):
    """An input or disturbance set is empty, unbounded or malformed."""


class ProblemError(SynthError, ValueError):
    """A problem (file or object) is invalid. ``source`` names the file, ``key`` the entry."""

    def __init__(self, message: str, source: str | None = None, key: str | None = None):
        self.source = source
        self.key = key
        where = ": ".join(p for p in (source, f"[{key}]" if key else None) if p)
        super().__init__(f"{where}: {message}" if where else message)


class InputError(SynthError, ValueError):
    """A bad argument of a Python entry point (``solve``, ``robustness``, ...) or of the
    command line: the message names the argument and what is expected."""


class InputTypeError(InputError, TypeError):
    """An argument of the wrong type (also a ValueError, as every bad-input error is)."""


class ProblemTypeError(ProblemError, TypeError):
    """A problem entry of the wrong type (also a ValueError, as every bad-input error is)."""


class SolverTimeout(SynthError):
    """A budget ran out or an SMT call gave up (turned into verdict "unknown" by the solvers).

    ``stop`` says which, as a :class:`synth.results.Stop` string: ``"calls"`` (the
    deterministic oracle-call budget), ``"time"`` (the wall-clock budget, or Z3's own timeout
    or cancellation) or ``"gave-up"`` (Z3 answered "unknown" for another reason). Callers
    decide on ``stop``, never on the message text."""

    def __init__(self, message: str = "", *, stop: str = "time"):
        super().__init__(message)
        self.stop = stop

    @classmethod
    def from_z3(cls, message: str, reason_unknown: str) -> SolverTimeout:
        """The timeout for Z3's "unknown" with ``reason_unknown``: a time stop when Z3 ran out
        of time or was cancelled, else "gave-up"."""
        timed = any(word in reason_unknown for word in ("timeout", "canceled", "cancelled"))
        return cls(message, stop="time" if timed else "gave-up")


class InternalError(SynthError, RuntimeError):
    """A broken invariant inside rhsim (a bug, never the user's input): for example a
    synthesized controller that fails its own exact re-verification. Not a ValueError."""
