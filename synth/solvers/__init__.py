"""The synthesizers, one module per algorithm (docs/design.md, "Module map"), under one
contract (:mod:`~synth.solvers.base`: options in, :class:`~synth.results.SynthResult` out, one
budget with a typed stop reason) and one registry (:mod:`~synth.solvers.registry`:
``names()``, ``get(name)``).

* :mod:`~synth.solvers.eps_cegis` -- Alg. 2 (ModifiedCEGIS) with WithoutRefuted (Alg. 3);
* :mod:`~synth.solvers.naive` -- Alg. 1 (finite input sets);
* :mod:`~synth.solvers.memoryless` -- Raman et al.'s bounded scheme (a baseline);
* :mod:`~synth.solvers.z3_direct` -- the whole question as one quantified Z3 query;
* :mod:`~synth.solvers.open_loop` -- the open-loop games: runs one of the four above,
  re-verifies a dominant answer;
* :mod:`~synth.solvers.affine_entry` -- the affine strategy solver (:mod:`synth.solvers.affine`)
  under the contract;
* :mod:`~synth.solvers.reactive` -- the reactive hierarchy of Sec. 4 (causal decision trees).

:func:`synth.solve` (:mod:`synth.solve`) is the entry point that looks them up. The
registrations below run before any solver module is used (importing ``synth.solvers.X`` runs
this file first).
"""

from ..results import Method, SolveOptions
from . import registry
from .affine_entry import AffineSolver
from .eps_cegis import EpsCegisOptions, solve_eps_cegis
from .memoryless import MemorylessOptions, solve_memoryless
from .naive import solve_naive
from .open_loop import Margin, OpenLoopSolver
from .z3_direct import solve_z3_direct

for _solver in (
    OpenLoopSolver(Method.EPS_CEGIS, EpsCegisOptions, solve_eps_cegis, Margin.ALWAYS),
    OpenLoopSolver(Method.NAIVE, SolveOptions, solve_naive, Margin.NEVER),
    OpenLoopSolver(Method.MEMORYLESS, MemorylessOptions, solve_memoryless, Margin.NEVER),
    OpenLoopSolver(Method.Z3_DIRECT, SolveOptions, solve_z3_direct, Margin.EXPLICIT),
    AffineSolver(),
):
    registry.register(_solver)
