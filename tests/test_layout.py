"""The layouts of the orchestrator and of the components: layers, no cycles, no function-level imports.

The graphs are read from the source by :mod:`ginscal.orchestrator._layout`
and :mod:`ginscal.components._layout` (``python -m ... --modules`` prints them).
"""
import ast

from ginscal.components import _layout as components_layout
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


# --- the components ------------------------------------------------------------------------------------

def test_function_level_imports_are_found(tmp_path):
    (tmp_path / "m.py").write_text("from .a import b\ndef f():\n    from ..physics import ins\n"
                                    "g = lambda: __import__('x')\nclass C:\n    def h(self):\n        import os\n")
    found = components_layout.import_edges("ginscal.components.estimation.m", tmp_path / "m.py",
                                           {"ginscal.components.physics.ins"})
    assert found == [components_layout.Edge("ginscal.components.estimation.m", "ginscal.components.estimation.a", False),
                     components_layout.Edge("ginscal.components.estimation.m", "ginscal.components.physics.ins", True),
                     components_layout.Edge("ginscal.components.estimation.m", "os", True)]


def test_components_layers_import_only_downwards_and_never_inside_a_function():
    edges = components_layout.edges()
    assert len(edges) > 50  # the graph is read: every module imports something
    assert {components_layout.layer(e.source) for e in edges} == {None, *components_layout.LAYERS}
    bad = [e for e in edges if components_layout.upward(e) or e.in_function]
    assert not bad, bad


def test_components_have_no_cycle_and_compiled_is_a_leaf():
    assert components_layout.cycles(components_layout.module_graph()) == []
    for leaf in components_layout.LEAVES:
        assert components_layout.module_graph()[leaf] == set(), leaf


def test_every_kernel_is_defined_where_its_reference_is():
    """No central registry: each @compiled.jit / @compiled.jitable stands at its function's definition."""
    for name, path in components_layout.module_files().items():
        text = path.read_text()
        assert "compiled.jitable(" not in text.replace("@compiled.jitable", ""), name
