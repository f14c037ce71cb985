"""Small things a user notices: ``ginscal --version``, ``ginscal info``, a misspelled FMU name."""
import subprocess
import sys

import pytest

from ginscal import __version__
from ginscal.components import MODELS
from ginscal.orchestrator.cli import info
from ginscal.orchestrator.scenario.interfaces import builtin_interface
from ginscal.orchestrator.scenario.quantities import parse_quantity


def ginscal(*args):
    return subprocess.run([sys.executable, "-m", "ginscal", *map(str, args)], capture_output=True, text=True,
                          timeout=120)


def test_version():
    child = ginscal("--version")
    assert child.returncode == 0 and child.stdout.strip() == f"ginscal {__version__}"


def test_info_lists_every_model_with_its_variable_counts():
    child = ginscal("info")
    assert child.returncode == 0, child.stderr
    lines = child.stdout.splitlines()
    for name, model in MODELS.items():
        row = next(line.split()[:4] for line in lines if line.startswith(name + " "))
        assert row == [name, *(str(len(model.of_causality(c))) for c in ("parameter", "input", "output"))]


@pytest.mark.parametrize("name", list(MODELS))
def test_info_of_a_model_shows_each_declaration_and_its_default_parses_back(name):
    child = ginscal("info", name)
    assert child.returncode == 0, child.stderr
    model, interface = MODELS[name], builtin_interface(name)
    for v, row in zip(model.variables, info.rows(interface), strict=True):
        assert row[:5] == (v.name, v.causality, v.type, v.unit, v.display_unit or "")
        assert any(line.split()[0] == v.name for line in child.stdout.splitlines()[3:])
        if v.causality != "output":  # the default as shown is exactly the declared start
            assert parse_quantity(row[5] if v.type == "Real" else int(row[5]), v.unit, v.type) == v.start
    rows = {row[0]: row for row in info.rows(interface)}
    if "latitude0" in rows:
        assert rows["latitude0"][6] == "[-90 deg, 90 deg]"
    if "max_step" in rows:
        assert rows["max_step"][6] == "> 0 s"


def test_info_of_a_built_fmu_reads_the_same_declarations(built_fmus):
    for name, path in built_fmus.items():
        child = ginscal("info", path)
        assert child.returncode == 0, child.stderr
        assert f"FMU: {path}" in child.stdout
        assert info.rows(info.interface_of(str(path))) == info.rows(builtin_interface(name))


@pytest.mark.parametrize("command", [("info", "GinsPlatfrom"), ("build-fmus", "GinsPlatfrom")])
def test_a_misspelled_model_is_exit_2_with_did_you_mean(command):
    child = ginscal(*command)
    assert child.returncode == 2 and "Traceback" not in child.stderr
    lines = child.stderr.splitlines()
    assert len(lines) == 1 and "unknown" in lines[0] and "(did you mean 'GinsPlatform'?)" in lines[0], lines


def test_a_reader_that_leaves_early_is_no_internal_error():
    """``ginscal info GinsPlatform | head -3``: the first lines, no error, no traceback."""
    child = subprocess.run(f"{sys.executable} -m ginscal info CalibrationFilter | head -3", shell=True,
                           capture_output=True, text=True, timeout=120)
    assert len(child.stdout.splitlines()) == 3 and child.stdout.startswith("CalibrationFilter: ")
    assert child.stderr == ""
