"""The import graph of tram_engine and tram_blender, read from the source with ast.

A circle is any cycle among modules, counting every import statement wherever it stands (module
level, inside functions, under `if`): a function-local import only postpones the circle, the two
modules still cannot be understood or moved apart. An import of a.b.c also runs a and a.b, so those
count too, except the importer's own parent packages, which Python has already run.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tram_engine", "tram_blender")
CONTRACT = "tram_engine.contract"
# What the contract may stand on: itself, the version in the root package and the numpy-only basics.
CONTRACT_FOUNDATION = ("tram_engine", "tram_engine.conventions", "tram_engine.geometry", "tram_engine.skeleton")


def find_modules(root: Path, packages) -> dict[str, Path]:
    """Dotted module name -> file, for every .py under the packages ('a/__init__.py' is 'a')."""
    modules = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join(parts)] = path
    return modules


def _parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of `modules` that importing `name` (at path) runs, from every import statement in it."""
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rpartition(".")[0]
    targets = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                if node.level - 1 >= len(base_parts):
                    raise ValueError(f"{path}:{node.lineno}: relative import beyond the top-level package")
                base = ".".join(base_parts[:len(base_parts) - (node.level - 1)])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module
            targets.add(base)
            # `from pkg import sub` runs the submodule pkg.sub; `from mod import name` only mod
            targets.update(f"{base}.{alias.name}" for alias in node.names if f"{base}.{alias.name}" in modules)
    ran = set()
    for target in targets:
        ran.update(m for m in (*_parents(target), target) if m in modules)
    already_running = set(_parents(name)) | {name}
    return ran - already_running


def import_graph(root: Path, packages) -> dict[str, set[str]]:
    modules = find_modules(root, packages)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted, as lists."""
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(cycles)


def reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for w in graph.get(todo.pop(), ()):
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


def _in(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def _write(root: Path, files: dict[str, str]):
    for rel, text in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)


# -- the scanner on tiny packages, so the checks below can fail ----------------------------------


def test_scanner_finds_a_circle_through_a_function_local_relative_import(tmp_path):
    _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/floor/__init__.py": "",
        "pkg/floor/build.py": "def f():\n    from ..upper.clean import g\n",
        "pkg/upper/__init__.py": "",
        "pkg/upper/clean.py": "from ..floor import build\n",
        "pkg/other.py": "import os\nimport pkg.floor.build\n",
    })
    graph = import_graph(tmp_path, ["pkg"])
    assert graph["pkg.floor.build"] == {"pkg.upper", "pkg.upper.clean"}
    assert graph["pkg.upper.clean"] == {"pkg.floor", "pkg.floor.build"}
    assert graph["pkg.other"] == {"pkg.floor", "pkg.floor.build"}
    assert find_cycles(graph) == [["pkg.floor.build", "pkg.upper.clean"]]


def test_scanner_sees_a_circle_through_a_package_init_and_none_in_a_tree(tmp_path):
    _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a/__init__.py": "from .core import thing\n",     # a's __init__ pulls its own module: no circle
        "pkg/a/core.py": "from pkg.b import helper\n",
        "pkg/b/__init__.py": "",
        "pkg/b/helper.py": "import pkg\nfrom .. import a\n",  # runs pkg.a, whose __init__ runs core
    })
    graph = import_graph(tmp_path, ["pkg"])
    assert find_cycles(graph) == [["pkg.a", "pkg.a.core", "pkg.b.helper"]]
    (tmp_path / "pkg/b/helper.py").write_text("import pkg\nimport numpy\n")
    graph = import_graph(tmp_path, ["pkg"])
    assert graph["pkg.b.helper"] == set()          # its own parents are already running
    assert find_cycles(graph) == []


# -- the real packages ------------------------------------------------------------------------------


def test_no_import_circle_in_engine_or_extension():
    graph = import_graph(ROOT, PACKAGES)
    assert len(graph) > 100 and graph["tram_blender.retarget.bake"]   # the scan did read the packages
    assert find_cycles(graph) == []
    # The extension reaches the engine through importlib (tram_blender/_engine.py), which this scan
    # does not follow; no circle can pass between the packages while the engine never imports it.
    assert sorted(m for m in graph if _in(m, "tram_engine") and any(_in(t, "tram_blender") for t in graph[m])) == []


def test_the_contract_stands_only_on_numpy_only_basics():
    graph = import_graph(ROOT, PACKAGES)
    contract_modules = [m for m in graph if _in(m, CONTRACT)]
    assert len(contract_modules) >= 5
    for module in contract_modules:
        beyond = sorted(m for m in reachable(graph, module)
                        if not _in(m, CONTRACT) and m not in CONTRACT_FOUNDATION
                        and not any(_in(m, base) for base in CONTRACT_FOUNDATION[1:]))
        assert beyond == [], f"{module} depends on {beyond}"
