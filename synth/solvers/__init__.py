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
* :mod:`~synth.solvers.affine_entry` -- the affine strategy solver (:mod:`synth.affine`)
  under the contract;
* :mod:`~synth.solvers.reactive` -- the reactive hierarchy of Sec. 4 (causal decision trees).

:func:`synth.solve` (:mod:`synth.solve`) is the entry point that looks them up.
"""
