"""The import graph of the components, read from the source (nothing is imported).

Every module under ``components/`` is parsed with :mod:`ast`; each
``import``/``from ... import`` becomes an :class:`Edge` to the module it
names (relative imports resolved), marked when it stands inside a function.
The layers, lowest first, are :data:`LAYERS`: ``base`` (this folder's own
modules), then the subpackages ``physics``, ``estimation``, ``models``.
``tests/test_layout.py`` fails on an import of a higher layer, on any import
of a component inside a function, on an import of a component by
:mod:`.compiled` (a leaf), and on a cycle. The orchestrator's layout
(``ginscal.orchestrator._layout``) reads its own graph with the same
functions.

Print the graph::

    python -m ginscal.components._layout [--modules]
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parent
PACKAGE = "ginscal.components"
LAYERS = ("base", "physics", "estimation", "models")
"""The layers, lowest first: each may import only those before it (and itself)."""
LEAVES = ("ginscal.components.compiled",)
"""Modules that import no component at all."""


class Edge(NamedTuple):
    """One import statement's target."""

    source: str
    target: str
    in_function: bool
    """The import stands inside a function (or a lambda), not at module level."""


def module_files(root: Path = ROOT, package: str = PACKAGE) -> dict[str, Path]:
    """Module name → file, for every module below ``root`` (``package`` is the name of ``root``)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = path.relative_to(root).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join((package, *parts))] = path
    return out


def import_edges(name: str, path: Path, known: set[str] | dict[str, Path]) -> list[Edge]:
    """The imports of module ``name`` (file ``path``): absolute targets; ``from X import y`` gives ``X.y``
    when that is one of the ``known`` modules."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    edges: list[Edge] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        inside = in_function or isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        if isinstance(node, ast.Import):
            edges.extend(Edge(name, alias.name, in_function) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                candidate = f"{target}.{alias.name}"
                edges.append(Edge(name, candidate if candidate in known else target, in_function))
        for child in ast.iter_child_nodes(node):
            visit(child, inside)

    visit(ast.parse(path.read_text(encoding="utf-8"), str(path)), False)
    return [e for e in edges if e.target != name]


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected set of more than one node (Tarjan), each as a sorted list."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(graph.get(node, ())):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def edges() -> list[Edge]:
    """Every import edge between two modules of the components."""
    known = module_files()
    return [e for name, path in known.items() for e in import_edges(name, path, known) if e.target in known]


def layer(module: str) -> str | None:
    """The layer of a module (None for the package itself, ``ginscal.components``: the API above all layers)."""
    parts = module.removeprefix(PACKAGE).lstrip(".").split(".")
    if parts == [""]:
        return None
    return parts[0] if parts[0] in LAYERS[1:] else "base"


def module_graph() -> dict[str, set[str]]:
    """Module → the component modules it imports (anywhere in its file)."""
    graph: dict[str, set[str]] = {name: set() for name in module_files()}
    for e in edges():
        graph[e.source].add(e.target)
    return graph


def layer_graph() -> dict[str, set[str]]:
    """Layer → the other layers it imports."""
    graph: dict[str, set[str]] = {name: set() for name in LAYERS}
    for e in edges():
        source, target = layer(e.source), layer(e.target)
        if source is not None and target is not None and source != target:
            graph[source].add(target)
    return graph


def upward(edge: Edge) -> bool:
    """The edge goes from a layer to a higher one."""
    source, target = layer(edge.source), layer(edge.target)
    return source is not None and (target is None or LAYERS.index(target) > LAYERS.index(source))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    graph, all_edges = layer_graph(), edges()
    print("components layers -> what they import (lowest layer first):")
    for name in LAYERS:
        print(f"  {name:<11} -> {', '.join(t for t in LAYERS if t in graph[name]) or '(none)'}")
    if "--modules" in argv:
        print("modules -> component modules they import:")
        for module, targets in sorted(module_graph().items()):
            short = module.removeprefix(PACKAGE + ".")
            print(f"  {short} -> {', '.join(sorted(t.removeprefix(PACKAGE + '.') for t in targets)) or '(none)'}")
    bad = [e for e in all_edges if upward(e) or e.in_function]
    found = cycles(module_graph())
    print(f"upward or function-level imports: {len(bad)}" + "".join(
        f"\n  {e.source} -> {e.target}{' (in a function)' if e.in_function else ''}" for e in bad))
    print("cycles: " + ("; ".join(" <-> ".join(c) for c in found) if found else "none"))
    return 1 if found or bad else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
