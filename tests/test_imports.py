"""The project's import graph: no cycle between its modules and no import up the layers
``synth < mpc < scenarios < scripts`` (docs/design.md, "Layers").

Every ``import``/``from ... import`` of every module is read with :mod:`ast`, including the
ones inside functions (a local import is still a dependency; it only hides a cycle from the
interpreter). ``from pkg import name`` counts as an import of ``pkg.name`` when that is a
module of the project, else of ``pkg``. So do the modules named by string literals in
``__import__("pkg.mod", fromlist=[...])`` and ``importlib.import_module("pkg.mod")`` (or
``import_module(".mod", "pkg")``) calls: a dynamic import is a dependency too. A call whose
name is computed at run time cannot be read; only the modules in :data:`DYNAMIC_IMPORTERS`
(user code, the docs builder) may make one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS = ("synth", "mpc", "scenarios", "scripts")  # lowest first
#: Modules that import a module named at run time (not a literal): the user's own
#: controllers and adversaries (``module:attr``), and the API docs builder's package list.
DYNAMIC_IMPORTERS = {"scenarios.controllers", "scripts.apidocs"}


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


def _relative(here: str, level: int, module: str | None) -> str:
    """The absolute name of ``from {'.' * level}{module} import ...`` in package ``here``."""
    base_parts = here.split(".")
    base_parts = base_parts[:len(base_parts) - (level - 1)]
    return ".".join([*base_parts, *([module] if module else [])])


def _literal(node: ast.AST | None) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def _dynamic_call(node: ast.AST) -> str | None:
    """``"__import__"`` or ``"import_module"`` when ``node`` calls one of them, else None."""
    if not isinstance(node, ast.Call):
        return None
    f = node.func
    name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
    return name if name in ("__import__", "import_module") else None


def loop_literals(tree: ast.AST) -> dict[str, list[str]]:
    """Names bound by ``for NAME in ("a", "b", ...)`` over string literals, with the strings
    (so ``for m in ("pkg.a", "pkg.b"): __import__(m)`` names its modules too)."""
    out: dict[str, list[str]] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.For) and isinstance(node.target, ast.Name) and \
                isinstance(node.iter, (ast.Tuple, ast.List)):
            names = [_literal(e) for e in node.iter.elts]
            if names and all(names):
                out.setdefault(node.target.id, []).extend(names)
    return out


def dynamic_targets(node: ast.Call, here: str,
                    loops: dict[str, list[str]] | None = None) -> list[str] | None:
    """The modules a ``__import__``/``import_module`` call names by string literals (with
    ``__import__``'s ``fromlist`` entries as submodules; a loop variable over literals names
    each of them), or None when the name is computed at run time."""
    arg = node.args[0] if node.args else None
    if isinstance(arg, ast.Name) and arg.id in (loops or {}):
        return [t for name in loops[arg.id]
                for t in dynamic_targets(ast.Call(node.func, [ast.Constant(name),
                                                              *node.args[1:]],
                                                  node.keywords), here) or ()]
    kind = _dynamic_call(node)
    name = _literal(arg)
    if name is None:
        return None
    if kind == "import_module" and name.startswith("."):
        pkg = _literal(node.args[1]) if len(node.args) > 1 else next(
            (_literal(k.value) for k in node.keywords if k.arg == "package"), None)
        if pkg is None:
            return None
        level = len(name) - len(name.lstrip("."))
        return [_relative(pkg, level, name.lstrip(".") or None)]
    fromlist = next((k.value for k in node.keywords if k.arg == "fromlist"), None)
    if fromlist is None and kind == "__import__" and len(node.args) > 3:
        fromlist = node.args[3]
    subs = [_literal(e) for e in getattr(fromlist, "elts", [])]
    return [name, *(f"{name}.{s}" for s in subs if s)]


def _targets(node: ast.AST, here: str, mods: dict, loops: dict) -> list[str] | None:
    """The names an import statement or a literal dynamic import brings in."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom):
        base = _relative(here, node.level, node.module) if node.level else node.module or ""
        return [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
    if _dynamic_call(node):
        return dynamic_targets(node, here, loops) or []
    return None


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
        loops = loop_literals(tree)
        for node in ast.walk(tree):
            for t in _targets(node, here, mods, loops) or ():
                r = resolve(t)
                if r is not None and r != mod:
                    deps.add(r)
        graph[mod] = deps
    return graph


def computed_imports(root: Path = ROOT) -> set[str]:
    """The modules with a ``__import__``/``import_module`` call whose name is not a literal."""
    out = set()
    for mod, path in _modules(root).items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        here = mod if _is_package(path) else mod.rpartition(".")[0]
        loops = loop_literals(tree)
        if any(_dynamic_call(n) and dynamic_targets(n, here, loops) is None
               for n in ast.walk(tree)):
            out.add(mod)
    return out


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


def _project(root: Path, files: dict[str, str]) -> Path:
    """A copy of the project's layout: the layer packages and ``files`` (path -> text)."""
    for pkg in LAYERS:
        (root / pkg).mkdir()
        (root / pkg / "__init__.py").write_text("")
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return root


def test_a_cycle_through_a_dynamic_import_is_caught(tmp_path):
    """A cycle closed only through ``__import__`` of a string literal (the old ``scripts.cli``
    -> ``scripts.sweep`` -> ``scripts.cli``) is caught."""
    g = import_graph(_project(tmp_path, {
        "scripts/cli.py": "def build():\n"
                          "    return __import__('scripts.sweep', fromlist=['register'])\n",
        "scripts/sweep.py": "from scripts.cli import build\n"}))
    assert g["scripts.cli"] == {"scripts.sweep"}
    assert find_cycle(g) == ["scripts.cli", "scripts.sweep", "scripts.cli"]


def test_a_loop_over_literal_module_names_is_read(tmp_path):
    """``for m in ("synth.b", "synth.c"): __import__(m)``, the old ``build_parser``'s shape."""
    g = import_graph(_project(tmp_path, {
        "synth/a.py": "def load():\n    for m in ('synth.b', 'synth.c'):\n        __import__(m)\n",
        "synth/b.py": "",
        "synth/c.py": "import synth.a\n"}))
    assert g["synth.a"] == {"synth.b", "synth.c"}
    assert find_cycle(g) == ["synth.a", "synth.c", "synth.a"]


def test_import_module_absolute_and_relative(tmp_path):
    root = _project(tmp_path, {
        "scripts/plots.py": "import importlib\n"
                            "m = importlib.import_module('.sub', 'scripts.pkg')\n",
        "scripts/pkg/__init__.py": "",
        "scripts/pkg/sub.py": "from importlib import import_module\n"
                              "import_module('scripts.plots')\n",
        "mpc/m.py": "import importlib\nname = 'synth'\nimportlib.import_module(name)\n"})
    g = import_graph(root)
    assert g["scripts.plots"] == {"scripts.pkg.sub"}
    assert g["scripts.pkg.sub"] == {"scripts.plots"}
    assert g["mpc.m"] == set()  # a computed name is no edge ...
    assert computed_imports(root) == {"mpc.m"}  # ... but it is reported


def test_only_known_modules_import_computed_names():
    assert computed_imports() == DYNAMIC_IMPORTERS


def test_nothing_below_the_cli_imports_it():
    """``scripts.cli`` is the top: the sweep, the plots, the benchmarks do not import it."""
    g = import_graph()
    users = sorted(m for m, deps in g.items() if not m.startswith("scripts.cli") and
                   any(d == "scripts.cli" or d.startswith("scripts.cli.") for d in deps))
    assert users == []


def test_no_benchmark_imports_another():
    """Each benchmark imports only the shared harness and problem families of scripts.bench."""
    shared = {"scripts.bench", "scripts.bench.harness", "scripts.bench.problems"}
    g = import_graph()
    benches = {m for m in g if m.startswith("scripts.bench.")} - shared
    assert len(benches) >= 9
    assert {m: sorted(g[m] & benches) for m in benches if g[m] & benches} == {}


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
