"""Deprecated home of the affine solvers, kept for one release as a thin re-export: import
from :mod:`synth.solvers.affine` (the search and its entry points),
:mod:`synth.solvers.affine_tree` (the encoder of trees of affine nodes),
:mod:`synth.solvers.affine_result` (:class:`AffineStrategy`) and :mod:`synth.solvers.nested`
(:func:`nested_query`)."""

from .solvers.affine import (
    MAX_DEPTH,
    AffineOptions,
    check_depth,
    solve_affine,
    solve_affine_game,
    solve_affine_tree,
)
from .solvers.affine_result import AffineStrategy
from .solvers.nested import nested_query

__all__ = ["MAX_DEPTH", "AffineOptions", "AffineStrategy", "check_depth", "nested_query",
           "solve_affine", "solve_affine_game", "solve_affine_tree"]
