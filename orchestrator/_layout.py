"""The import graph of the orchestrator, read from its source (nothing is imported).

Every module under ``orchestrator/`` is parsed with :mod:`ast`; each
``import``/``from ... import`` (relative ones resolved, those inside functions
and ``TYPE_CHECKING`` blocks included) becomes an edge to the module it
names. ``tests/test_layout.py`` fails on a cycle between subpackages or
between modules, and on an import of INS physics.

Print the graph between subpackages (and, with ``--modules``, between modules)::

    python -m ginscal.orchestrator._layout [--modules]
"""
from __future__ import annotations

import sys
from pathlib import Path

from ..components import _layout as components_layout
from ..components._layout import cycles  # the same graph reader and cycle finder as the components'

ROOT = Path(__file__).resolve().parent
PACKAGE = "ginscal.orchestrator"
LAYERS = ("scenario", "results", "cosim", "montecarlo", "viz", "export", "cli")
"""The subpackages, lowest first: each may import only those before it."""
COMPONENTS_ALLOWED = ("ginscal.components", "ginscal.components.variables", "ginscal.components.units",
                      "ginscal.components.physics.transform", "ginscal.components.physics.sensors",
                      "ginscal.components.estimation.calibration_bound", "ginscal.components._layout")
"""What the orchestrator may import of ``ginscal.components``: the model declarations (``MODELS``,
variables, units, the sensor errors' names), rotation math, the Cramér–Rao bound of a test given by
model parameters (``calibration_bound``, docs/design.md §4b) and the layout tool's cycle finder; never
the INS, its error model or the filters directly."""


def module_name(path: Path) -> str:
    """``orchestrator/cosim/master.py`` → ``ginscal.orchestrator.cosim.master``."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join((PACKAGE, *parts))


def modules() -> dict[str, Path]:
    """Module name → file, for every module of the orchestrator."""
    return {module_name(p): p for p in sorted(ROOT.rglob("*.py")) if "__pycache__" not in p.parts}


def imports(name: str, path: Path) -> set[str]:
    """The modules ``name`` imports (absolute names; ``from X import y`` gives ``X.y`` when that is a module)."""
    known = set(modules()) | set(components_layout.module_files(ROOT.parent / "components"))
    return {edge.target for edge in components_layout.import_edges(name, path, known)}


def module_graph() -> dict[str, set[str]]:
    """Module → the orchestrator modules it imports."""
    known = modules()
    return {name: {m for m in imports(name, path) if m in known} for name, path in known.items()}


def subpackage(module: str) -> str | None:
    """The subpackage a module belongs to (None for ``ginscal.orchestrator`` and its top-level modules)."""
    parts = module.split(".")
    return parts[2] if len(parts) > 3 or (len(parts) == 3 and parts[2] in LAYERS) else None


def subpackage_graph() -> dict[str, set[str]]:
    """Subpackage → the other subpackages it imports."""
    graph: dict[str, set[str]] = {layer: set() for layer in LAYERS}
    for module, targets in module_graph().items():
        source = subpackage(module)
        if source is None:
            continue
        graph.setdefault(source, set()).update(
            t for t in map(subpackage, targets) if t is not None and t != source)
    return graph


def external_imports(prefix: str) -> dict[str, set[str]]:
    """Module → the modules starting with ``prefix`` that it imports."""
    return {name: {m for m in imports(name, path) if m == prefix or m.startswith(prefix + ".")}
            for name, path in modules().items()}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    graph = subpackage_graph()
    print("orchestrator subpackages -> what they import (lowest layer first):")
    for layer in LAYERS:
        print(f"  {layer:<11} -> {', '.join(t for t in LAYERS if t in graph[layer]) or '(none)'}")
    components = sorted(set().union(*external_imports("ginscal.components").values()))
    print(f"  ginscal.components used: {', '.join(components)}")
    if "--modules" in argv:
        print("modules -> orchestrator modules they import:")
        for module, targets in sorted(module_graph().items()):
            short = module.removeprefix(PACKAGE + ".")
            print(f"  {short} -> {', '.join(sorted(t.removeprefix(PACKAGE + '.') for t in targets)) or '(none)'}")
    found = cycles(graph) + cycles(module_graph())
    print("cycles: " + ("; ".join(" <-> ".join(c) for c in found) if found else "none"))
    return 1 if found else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
