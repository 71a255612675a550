"""The wall-clock guard of the work a solve does between oracle calls (its encodings).

A solve's :class:`~synth.arena.Budget` hands each Z3 call the time left, and Z3 honours it; but
the Python-side encodings (:mod:`synth.smt`: STL to Z3 terms, the Lipschitz reads of
:mod:`synth.lipschitz`) are plain loops that no Z3 timeout reaches. A large formula (10k
characters, 10 steps: thousands of predicate instances) spent seconds there past its budget.

:func:`guard` makes a deadline current for the code it wraps (a :mod:`contextvars` variable,
so each thread and each nested solve sees its own; nested guards keep the nearest deadline,
and a :class:`~synth.arena.Budget` made inside a guard ends no later than the guard: a caller
that started its clock earlier, as ``rhsim solve`` does before reading the problem file, bounds
the whole call).
The encoders take the current :class:`Ticker` once per encoding (:func:`ticker`, ``None``
outside every guard: stand-alone calls are not timed) and call :meth:`Ticker.tick` once per
predicate instance; it reads the clock every :data:`EVERY` ticks and raises
:class:`~synth.errors.SolverTimeout` (``stop="time"``, the convention of an exhausted budget)
once the deadline has passed. The solver entry points turn that into verdict "unknown", as
they do for a Z3 timeout, keeping what the result already holds.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from contextvars import ContextVar

from .errors import SolverTimeout

# Predicate instances between two reads of the clock: one instance costs ~10-50 us of Z3 term
# building, so 32 of them overshoot a deadline by about a millisecond at most.
EVERY = 32

_clock = time.perf_counter  # the clock of Budget; tests may pass their own to Ticker


class Ticker:
    """A deadline on :func:`time.perf_counter` (``clock``) checked every :data:`EVERY` ticks."""

    __slots__ = ("deadline", "seconds", "left", "clock", "doing")

    def __init__(self, deadline: float, seconds: float | None = None, clock=None,
                 doing: str = "encoding"):
        self.deadline = deadline
        self.seconds = seconds
        self.clock = _clock if clock is None else clock
        self.doing = doing  # named in the timeout's message
        self.left = 1  # the first tick reads the clock: a spent budget stops at once

    def tick(self) -> None:
        """Count one unit of work; every :data:`EVERY` units, raise
        :class:`~synth.errors.SolverTimeout` if the deadline has passed."""
        self.left -= 1
        if self.left <= 0:
            self.left = EVERY
            self.check(self.doing)

    def check(self, doing: str) -> None:
        """Raise the timeout now if the deadline has passed."""
        if self.clock() >= self.deadline:
            budget = "" if self.seconds is None else f" of {self.seconds:.3g} s"
            raise SolverTimeout(f"time budget{budget} used up ({doing})")


_current: ContextVar[Ticker | None] = ContextVar("synth_clock", default=None)


def deadline() -> float | None:
    """The deadline of the guard in force (``None`` outside every guard): a
    :class:`~synth.arena.Budget` made inside a guard ends no later than it."""
    t = _current.get()
    if t is None or t.clock is not _clock:  # an injected clock (tests) binds the encoders only
        return None
    return t.deadline


def ticker(doing: str = "encoding") -> Ticker | None:
    """The guard in force (a fresh counter on its deadline, naming ``doing`` when it stops),
    or ``None`` outside every guard."""
    t = _current.get()
    return None if t is None else Ticker(t.deadline, t.seconds, t.clock, doing)


@contextlib.contextmanager
def guard(deadline: float | None, seconds: float | None = None,
          clock=None) -> Iterator[None]:
    """Make ``deadline`` (a :func:`time.perf_counter` instant; ``None``: no new limit) the
    encoders' deadline inside the block, or keep the enclosing guard's when that is nearer."""
    outer = _current.get()
    if deadline is None or (outer is not None and outer.deadline <= deadline
                            and clock is None):
        yield
        return
    token = _current.set(Ticker(deadline, seconds, clock))
    try:
        yield
    finally:
        _current.reset(token)


__all__ = ["EVERY", "Ticker", "deadline", "guard", "ticker"]
