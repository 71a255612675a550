"""The synthesizers, one module per algorithm (docs/design.md, "Module map").

* :mod:`~synth.solvers.eps_cegis` -- Alg. 2 (ModifiedCEGIS) with WithoutRefuted (Alg. 3);
* :mod:`~synth.solvers.naive` -- Alg. 1 (finite input sets);
* :mod:`~synth.solvers.memoryless` -- Raman et al.'s bounded scheme (a baseline);
* :mod:`~synth.solvers.z3_direct` -- the whole question as one quantified Z3 query;
* :mod:`~synth.solvers.open_loop` -- the open-loop games: runs one of the four above,
  re-verifies a dominant answer;
* :mod:`~synth.solvers.reactive` -- the reactive hierarchy of Sec. 4 (causal decision trees).

:func:`synth.solve` (:mod:`synth.solve`) is the entry point that dispatches to them.
"""
