"""The one dispatch point for the walkers of the STL AST (rtamt's syntax/semantics split).

:mod:`synth.stl` holds the syntax only and registers its node classes here
(:func:`register_nodes`); every semantics -- the vectorized robustness, the reference and
exact semantics, the SMT encodings, the printer, the structural walks (horizon, read times,
NNF) -- is a :class:`FormulaVisitor` subclass in its own module, attached from outside (as in
py-metric-temporal-logic: the AST imports no evaluator, and this module imports no AST).

A walker defines one handler per node class, named ``visit_<node>`` with ``<node>`` the class
name in snake case (``visit_pred``, ``visit_bool_const``, ``visit_until``), and calls
``self.visit(child, *args)`` to recurse. ``visit_formula`` is a fallback for every node the
walker has no own case for (the structural walks use it to recurse over ``children()``).

Dispatch is one dict lookup on the node's class: each walker class gets a table
``node class -> handler`` built once, when the walker class is defined (or a node class is
registered). A node class that was never registered (a subclass of a node) is resolved once
along its MRO and cached. A walker without a case for a node it meets raises
:class:`WalkerError` naming both. Because the table is built with the class, a handler is
changed by subclassing, not by assigning to the class afterwards.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from functools import wraps
from typing import Any, ClassVar

from .errors import SynthError

__all__ = ["FormulaVisitor", "WalkerError", "case_name", "memoized", "node_types", "register_nodes"]

_NODES: list[type] = []


class WalkerError(SynthError, TypeError):
    """A formula walker met a node it has no case for: a walker missing a node type (a bug
    in rhsim) or a value that is not an STL formula. The message names both."""


def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def case_name(node: type) -> str:
    """The handler name of a node class: ``BoolConst`` -> ``visit_bool_const``."""
    return "visit_" + _snake(node.__name__)


def _missing(self: FormulaVisitor, phi: Any, *args: Any) -> Any:
    node = type(phi)
    raise WalkerError(f"the walker {type(self).__qualname__} has no case for the formula node "
                      f"{node.__name__} (it defines neither {case_name(node)} nor "
                      "visit_formula)")


def register_nodes(*nodes: type) -> tuple[type, ...]:
    """Declare the node classes of the AST (:mod:`synth.stl` calls this once) and fill them
    into the table of every walker class defined so far. Returns all registered nodes."""
    for n in nodes:
        if n not in _NODES:
            _NODES.append(n)
    for walker in _all_walkers(FormulaVisitor):
        walker._fill(nodes)
    return tuple(_NODES)


def node_types() -> tuple[type, ...]:
    """The registered node classes, in registration order."""
    return tuple(_NODES)


def _all_walkers(cls: type) -> list[type]:
    out = []
    for sub in cls.__subclasses__():
        out += [sub, *_all_walkers(sub)]
    return out


class FormulaVisitor:
    """Base of every formula walker: ``visit(phi, *args)`` calls the handler of ``phi``'s
    class with ``(phi, *args)`` (see the module docstring for the naming)."""

    __slots__ = ()
    _table: ClassVar[dict[type, Callable[..., Any]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls._table = {}
        cls._fill(_NODES)

    @classmethod
    def _fill(cls, nodes) -> None:
        for n in nodes:
            cls._table[n] = cls._handler(n) or _missing

    @classmethod
    def _handler(cls, node: type) -> Callable[..., Any] | None:
        for base in node.__mro__:
            fn = getattr(cls, case_name(base), None)
            if fn is not None:
                return fn
        return None

    @classmethod
    def missing(cls) -> list[str]:
        """The names of the registered node classes this walker has no case for."""
        return [n.__name__ for n in _NODES if cls._table.get(n, _missing) is _missing]

    def visit(self, phi: Any, *args: Any) -> Any:
        """Dispatch on ``phi``'s class: ``self.visit_<node>(phi, *args)``."""
        try:
            fn = self._table[phi.__class__]
        except KeyError:
            fn = self._resolve(phi.__class__)
        return fn(self, phi, *args)

    @classmethod
    def _resolve(cls, node: type) -> Callable[..., Any]:
        """A class outside the table (a subclass of a node, or not a formula at all): its
        handler found once along its MRO and cached, or :class:`WalkerError`."""
        fn = cls._handler(node)
        if fn is None:
            raise WalkerError(f"the walker {cls.__qualname__} has no case for "
                              f"{node.__name__} (not a node type of synth.stl, and no "
                              f"{case_name(node)} or visit_formula)")
        cls._table[node] = fn
        return fn


def memoized(method: Callable[..., Any]) -> Callable[..., Any]:
    """Share a handler's result per ``(handler, node, *args)`` in ``self.memo`` (nested
    temporal windows revisit a node at a step). Keys are structural: equal subformulas share
    one result."""

    @wraps(method)
    def wrapped(self: Any, phi: Any, *args: Any) -> Any:
        key = (method, phi, *args)
        r = self.memo.get(key)
        if r is None:
            r = self.memo[key] = method(self, phi, *args)
        return r

    return wrapped
