"""Placeholder: exact checks through the search's encoding, replaced by the independent
synth.exact of the verify branch."""
from fractions import Fraction

import z3

from .cegis import Arena, verify_dominant
from .errors import SolverTimeout
from .smt import holds
from .stl import to_fraction


def _fr(x):
    return x if isinstance(x, Fraction) else Fraction(x) if isinstance(x, float) else to_fraction(x)

def verify(problem, controls, *, timeout_s=None):
    rows = [[_fr(c) for c in row] for row in controls]
    ms = None if timeout_s is None else int(timeout_s * 1000)
    return verify_dominant(problem, rows, timeout_ms=ms)

def satisfiable(problem, controls, formula, *, timeout_s=None):
    a = Arena(problem, "u")
    flat = [_fr(c) for row in controls for c in row]
    s = z3.Solver()
    s.add(*a.domain(a.adv_flat, a.adv_sets))
    u, w = a._split(flat, a.adv_flat)
    s.add(holds(formula, problem.system.symbolic_trace(a._x0, u, w)))
    r = s.check()
    if r == z3.unknown:
        raise SolverTimeout("x")
    return r == z3.sat
