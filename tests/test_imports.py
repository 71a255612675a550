"""The project's import graph: no cycle between its modules and no import up the layers
``synth < mpc < scenarios < scripts`` (docs/design.md, "Layers").

Every ``import``/``from ... import`` of every module is read with :mod:`ast`, including the
ones inside functions (a local import is still a dependency; it only hides a cycle from the
interpreter). ``from pkg import name`` counts as an import of ``pkg.name`` when that is a
module of the project, else of ``pkg``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("synth", "mpc", "scenarios", "scripts")  # lowest first


def _modules(root: Path) -> dict[str, Path]:
    out = {}
    for pkg in LAYERS:
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """module -> the project modules it imports (anywhere in its body)."""
    mods = _modules(root)

    def resolve(name: str) -> str | None:
        # the longest prefix of ``name`` that is a project module
        parts = name.split(".")
        for k in range(len(parts), 0, -1):
            cand = ".".join(parts[:k])
            if cand in mods:
                return cand
        return None

    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        here = mod if _is_package(path) else mod.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base_parts = here.split(".")
                    base_parts = base_parts[:len(base_parts) - (node.level - 1)]
                    base = ".".join([*base_parts, *([node.module] if node.module else [])])
                else:
                    base = node.module or ""
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base
                           for a in node.names]
            else:
                continue
            for t in targets:
                r = resolve(t)
                if r is not None and r != mod:
                    deps.add(r)
        graph[mod] = deps
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first == last), or None."""
    WHITE, GREY, BLACK = 0, 1, 2
    color = dict.fromkeys(graph, WHITE)
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        color[m] = GREY
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if color.get(d, BLACK) == GREY:
                return [*stack[stack.index(d):], d]
            if color.get(d) == WHITE:
                found = visit(d)
                if found:
                    return found
        stack.pop()
        color[m] = BLACK
        return None

    for m in sorted(graph):
        if color[m] == WHITE:
            found = visit(m)
            if found:
                return found
    return None


def upward_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    rank = {p: i for i, p in enumerate(LAYERS)}
    return sorted((m, d) for m, deps in graph.items() for d in deps
                  if rank[d.split(".")[0]] > rank[m.split(".")[0]])


def test_no_import_cycle():
    assert find_cycle(import_graph()) is None


def test_no_upward_import():
    assert upward_imports(import_graph()) == []


def test_the_checks_can_fail(tmp_path):
    """A copy of the project with a deliberately planted cycle and upward import is caught."""
    for pkg in LAYERS:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    (tmp_path / "synth" / "a.py").write_text("def f():\n    from . import b\n")
    (tmp_path / "synth" / "b.py").write_text("from synth.a import f\n")
    (tmp_path / "mpc" / "c.py").write_text("import scripts\n")
    g = import_graph(tmp_path)
    assert find_cycle(g) == ["synth.a", "synth.b", "synth.a"]
    assert upward_imports(g) == [("mpc.c", "scripts")]


@pytest.mark.parametrize("module", ["synth.games", "synth.trees", "synth.stl"])
def test_pure_modules_do_not_import_z3_or_the_printer(module):
    """The game graph D and the trees are data and logic without Z3; the STL AST does not
    know its printer or parser."""
    path = _modules(ROOT)[module]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add(("." * node.level) + (node.module or ""))
    banned = {"z3", ".smt", "synth.smt", ".printer", ".parser", "synth.printer", "synth.parser"}
    assert not names & banned
