"""No import circle among companion's modules (issue 13, item 8).

Every import counts, at module level or inside a function (a circle through a function-level
import still ties the two modules together: neither can be read, tested or replaced alone), as
does ``importlib.import_module("companion...")`` with a literal name.
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "companion"


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path, modules: set[str]) -> set[str]:
    """The companion modules ``path`` imports (``from companion import x`` counts as
    ``companion.x`` when that is a module; the package itself is not counted)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            found.add(node.args[0].value)
    return {m for m in found if m in modules and m != name and m != "companion"}


def import_graph() -> dict[str, set[str]]:
    files = sorted(PACKAGE.rglob("*.py"))
    modules = {module_name(f) for f in files}
    return {module_name(f): imports_of(f, modules) for f in files}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_finder_sees_a_circle_through_function_level_imports():
    # GIVEN a made-up graph where a imports b at module level and b imports a inside a function
    graph = {"companion.a": {"companion.b"}, "companion.b": {"companion.a"},
             "companion.c": {"companion.a"}}
    # THEN the circle is found, and the module that only imports into it is not part of it
    assert circles(graph) == [["companion.a", "companion.b"]]
    # AND the parser sees function-level imports in companion's own files
    assert "companion.scenario" in import_graph()["companion.bench"]


def test_no_import_circle_among_companions_modules():
    # GIVEN every import of every module in companion/ (module level, function level, literal
    # importlib.import_module); THEN no group of modules imports itself round
    graph = import_graph()
    assert len(graph) > 20
    assert circles(graph) == []
