"""The guards of the affine search's candidate query: ``rho(phi, u(theta, w*), w*) >= m`` over
a folded trace (exact numbers where the run is fixed, linear terms in theta elsewhere), for a
margin variable or a number ``m``.

The encoding is the shared threshold encoder :func:`synth.smt.at_least` with the affine
solvers' term builder :data:`synth.smt.CACHED`: negation pushed into the predicates and each
predicate one comparison of its symbolic part (the margin variable included) with one
constant. Z3's models, and so the strategies the receding-horizon loop plays, depend on the
form of the terms; this is the form the affine search was measured with.
"""

from __future__ import annotations

from fractions import Fraction

import z3

from ..smt import CACHED, Threshold, at_least
from ..stl import Formula

__all__ = ["guard"]


def guard(phi: Formula, trace: dict, m: z3.ArithRef | Fraction, memo: dict | None = None
          ) -> z3.BoolRef:
    """``rho(phi, 0) >= m`` on ``trace`` for a Z3 variable or an exact number ``m``:
    :func:`synth.smt.at_least` with ``terms=CACHED``. ``memo`` is accepted for the callers
    that pass one and is not used (the encoder memoizes per call; Z3 shares equal terms)."""
    c = m if isinstance(m, Fraction) else Threshold(m)
    return at_least(phi, trace, c, terms=CACHED)
