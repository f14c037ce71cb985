"""The orchestrator's layout: layered subpackages, no import cycles, no physics but the declarations.

The graph is read from the source by :mod:`ginscal.orchestrator._layout`
(``python -m ginscal.orchestrator._layout --modules`` prints it).
"""
import ast

from ginscal.orchestrator import _layout


def test_the_cycle_finder_finds_cycles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
    assert _layout.cycles(graph) == [["a", "b", "c"]]
    assert _layout.cycles({"a": {"b"}, "b": set()}) == []


def test_relative_imports_are_resolved(tmp_path, monkeypatch):
    package = tmp_path / "cosim"
    package.mkdir()
    (package / "__init__.py").write_text("from .master import Master\n")
    (package / "master.py").write_text("from ..results import recording\nfrom . import sinks\n"
                                       "def f():\n    from ...fmus.build import is_stale\n")
    (package / "sinks.py").write_text("")
    monkeypatch.setattr(_layout, "ROOT", tmp_path)
    assert _layout.imports("ginscal.orchestrator.cosim", package / "__init__.py") == {
        "ginscal.orchestrator.cosim.master"}
    assert _layout.imports("ginscal.orchestrator.cosim.master", package / "master.py") == {
        "ginscal.orchestrator.results", "ginscal.orchestrator.cosim.sinks", "ginscal.fmus.build"}


def test_no_import_cycle_between_subpackages_or_modules():
    assert _layout.cycles(_layout.subpackage_graph()) == []
    assert _layout.cycles(_layout.module_graph()) == []


def test_each_subpackage_imports_only_the_layers_below_it():
    graph = _layout.subpackage_graph()
    assert set(graph) == set(_layout.LAYERS)
    for i, layer in enumerate(_layout.LAYERS):
        above = set(_layout.LAYERS[i:])
        assert not graph[layer] & above, f"{layer} imports {sorted(graph[layer] & above)}"


def test_the_orchestrator_reads_model_declarations_and_no_physics():
    for module, used in _layout.external_imports("ginscal.components").items():
        assert used <= set(_layout.COMPONENTS_ALLOWED), f"{module} imports {sorted(used)}"


def test_every_subpackage_says_what_it_owns_and_may_import():
    for layer in _layout.LAYERS:
        docstring = ast.get_docstring(ast.parse((_layout.ROOT / layer / "__init__.py").read_text()))
        assert docstring and "May import" in docstring, layer
