"""The one registry of synthesis methods: name -> :class:`~synth.solvers.base.Solver`.

:func:`synth.solve`, the open-loop games (:mod:`synth.solvers.open_loop`) and the
receding-horizon loop (:mod:`mpc`) look methods up here; the command line lists
:func:`names`. The built-in methods (the four open-loop algorithms of the paper's Sec. 3 and
its baselines, and the affine strategy solver) are registered by the package,
:mod:`synth.solvers` (its ``__init__``), before any of its modules is used: adding a method is
its module plus one line there (or one :func:`register` call from outside the package). This
module imports no solver, so solvers may look each other up here.
"""

from __future__ import annotations

from ..errors import InternalError
from ..results import GameKind
from .base import Solver, UnknownSolverError

_SOLVERS: dict[str, Solver] = {}


def _table() -> dict[str, Solver]:
    return _SOLVERS


def register(solver: Solver) -> Solver:
    """Add ``solver`` under its name; a name already taken is an InternalError (remove the
    old one first with :func:`unregister`)."""
    table = _table()
    if not isinstance(solver, Solver):
        raise InternalError(f"register takes a synth.solvers.base.Solver, got "
                            f"{type(solver).__name__}")
    name = str(solver.name)
    if name in table:
        raise InternalError(f"a solver named {name!r} is already registered")
    table[name] = solver
    return solver


def unregister(name: str) -> None:
    """Remove the method ``name`` (UnknownSolverError if there is none)."""
    get(name)
    del _table()[str(name)]


def names(game: GameKind | str | None = None) -> tuple[str, ...]:
    """The registered methods in registration order (those deciding ``game`` if given)."""
    return tuple(n for n, s in _table().items() if game is None or game in s.games)


def get(name: str) -> Solver:
    """The method ``name``; an unknown name is an :class:`UnknownSolverError` (an InputError
    listing the known names)."""
    solver = _table().get(name) if isinstance(name, str) else None
    if solver is None:
        raise UnknownSolverError(name, names())
    return solver


def for_game(game: GameKind | str, method: str) -> Solver:
    """The solver of ``game``: the affine solver for "affine" (``method`` is then ignored),
    else the method ``method``, which must decide ``game``."""
    game = GameKind(game)
    if game == GameKind.AFFINE:
        return get("affine")
    solver = get(method)
    if game not in solver.games:
        raise UnknownSolverError(method, names(game), what=f"method for game {str(game)!r}")
    return solver


__all__ = ["for_game", "get", "names", "register", "unregister"]
