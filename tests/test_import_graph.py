"""The package's imports form no cycle: every import, deferred ones inside functions included, points
down the layers (the registry above the base, the base above what it is made of).

The graph is read from the source (``ast``), not from ``sys.modules``, so an import inside a function
counts as well. ``if TYPE_CHECKING:`` blocks are left out: they never run.
"""

from __future__ import annotations

import ast
import sys
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fusionlib"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _runtime_imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    found: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


def import_graph() -> dict[str, set[str]]:
    """Each fusionlib module -> the fusionlib modules it imports."""
    modules = {_module_name(path): path for path in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in _runtime_imports(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = package
                for _ in range(node.level - 1):
                    base = base.rpartition(".")[0]
                source = node.module if node.level == 0 else ".".join(p for p in (base, node.module) if p)
                # "from . import options" imports the submodule; "from .x import y" the module x.
                targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in modules else source for a in node.names]  # fmt: skip
            graph[name] |= {target for target in targets if target in modules and target != name}
    return graph


def test_the_package_imports_form_no_cycle():
    graph = import_graph()
    try:
        order = list(TopologicalSorter(graph).static_order())
    except CycleError as error:
        pytest.fail(f"an import cycle: {' -> '.join(error.args[1])}")
    assert set(order) == set(graph)


def test_the_base_imports_nothing_above_it():
    graph = import_graph()
    below_base = _reachable(graph, "fusionlib._base")
    for above in ("fusionlib._registry", "fusionlib", "fusionlib.fusions", "fusionlib.testing"):
        assert above not in below_base, f"fusionlib._base reaches {above}"
    assert "fusionlib._base" in graph["fusionlib._registry"]


def _reachable(graph: dict[str, set[str]], start: str) -> set[str]:
    seen, pending = set(), [start]
    while pending:
        for target in graph[pending.pop()]:
            if target not in seen:
                seen.add(target)
                pending.append(target)
    return seen


def test_the_graph_reader_finds_a_cycle_and_a_deferred_import(tmp_path, monkeypatch):
    package = tmp_path / "fusionlib"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from .b import f\n")
    (package / "b.py").write_text("def f():\n    from .a import g\n")
    (package / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import g\n"
    )
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", package)
    graph = import_graph()
    assert graph["fusionlib.a"] == {"fusionlib.b"}
    assert graph["fusionlib.b"] == {"fusionlib.a"}
    assert graph["fusionlib.c"] == set()
    with pytest.raises(CycleError):
        list(TopologicalSorter(graph).static_order())
