"""The compiled kernels against their numpy reference, the fallback, and the content-keyed cache."""
import json
import math
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from ginscal.components import compiled, ins, kernels
from ginscal.components.platform_models import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
from ginscal.components.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, SensorErrors
from ginscal.components.units import DEG, FOOT

ERRORS = SensorErrors(**{n: (-1.0) ** i * 3 * getattr(TABLE1_SIGMA, n) for i, n in enumerate(SENSOR_ERROR_NAMES)})
"""3σ of Table 1 with alternating signs: every coefficient non-zero and large."""


def reference_run(x, h, n_sub, site, errors, steps):
    """States after each of ``steps`` steps of the numpy reference, shape (steps, 8)."""
    rows = []
    for _ in range(steps):
        for _ in range(n_sub):
            x = ins.rk4_step(x, h / n_sub, site, errors)
        rows.append(x)
    return np.array(rows)


def kernel_run(x, h, n_sub, site, errors, steps, step=kernels.ins_rk4):
    """The same run through the kernel, each step written into one preallocated buffer."""
    out, rows = np.array(x, dtype=float), []
    site_values, error_values = site.as_array(), errors.as_array()
    for _ in range(steps):
        step(out, h, n_sub, site_values, error_values, out)
        rows.append(out.copy())
    return np.array(rows)


def test_the_kernels_run_compiled_here():
    """The test environment has numba: the comparisons below are with compiled code."""
    assert compiled.AVAILABLE, compiled.UNAVAILABLE_REASON
    assert hasattr(kernels.ins_rk4, "signatures")


@pytest.mark.parametrize("n_sub, h", [(1, 1.0), (3, 1.0), (2, 0.37)])
def test_ins_kernel_matches_the_reference_after_100_steps(n_sub, h):
    site = ins.Site.at(-48.1 * DEG, 11.0 * DEG, 812.0)
    x0 = ins.initial_state(site, 120 * FOOT, -700 * FOOT)
    x0[4:] = np.array([0.999, 0.02, -0.03, 0.01]) / np.linalg.norm([0.999, 0.02, -0.03, 0.01])
    expected = reference_run(x0, h, n_sub, site, ERRORS, 100)
    got = kernel_run(x0, h, n_sub, site, ERRORS, 100)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0.0)
    assert np.all(np.abs(expected[-1] - x0) > 0.0)  # every state component moved


def test_ins_kernel_on_the_paper_trajectory():
    """The paper's 5000-s test (−1500 ft/s east, Table 1 errors) through the kernel and the reference."""
    site = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
    x0 = ins.initial_state(site, 0.0, PAPER_V0_EAST)
    expected = ins.integrate(x0, 1.0, 5000, site, TABLE1_SIGMA)[1:]
    got = kernel_run(x0, 1.0, 1, site, TABLE1_SIGMA, 5000)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0.0)
    assert np.ptp(expected[:, 3]) > 900.0  # the Schuler swing of the east velocity [m/s] is in it


def test_step_dispatches_to_the_kernel_and_equals_the_reference_step():
    site = ins.Site.at(0.3, -1.2, 10.0)
    x = ins.initial_state(site, 5.0, -3.0)
    assert ins.stepper() is kernels.ins_rk4
    compiled_state = ins.step(x, 1.0, 2, site.as_array(), ERRORS.as_array())
    reference = ins.reference_step(x, 1.0, 2, site.as_array(), ERRORS.as_array(), np.empty(8))
    np.testing.assert_allclose(compiled_state, reference, rtol=1e-12, atol=0.0)
    np.testing.assert_array_equal(x, ins.initial_state(site, 5.0, -3.0))  # the input is not changed


def test_site_array_round_trip():
    site = ins.Site.at(0.3, -1.2, 10.0)
    assert ins.Site.from_array(site.as_array()) == site


FALLBACK = r'''
import json, sys, warnings
import numpy as np
from ginscal.components import compiled, ins
site_values, error_values, x = (np.array(v) for v in json.loads(sys.argv[1]))
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    first = ins.step(x, 1.0, 2, site_values, error_values)
    second = ins.step(first, 1.0, 2, site_values, error_values)
print(json.dumps({"available": compiled.AVAILABLE, "stepper": ins.stepper().__name__,
                  "warnings": [str(w.message) for w in caught if w.category is compiled.FallbackWarning],
                  "state": [float(v) for v in second], "numba_loaded": "numba" in sys.modules}))
'''


def test_without_numba_the_reference_runs_and_says_so_once(monkeypatch):
    site = ins.Site.at(0.3, -1.2, 10.0)
    x = ins.initial_state(site, 5.0, -3.0)
    args = json.dumps([site.as_array().tolist(), ERRORS.as_array().tolist(), x.tolist()])
    monkeypatch.setenv(compiled.DISABLE_VARIABLE, "1")
    done = subprocess.run([sys.executable, "-c", FALLBACK, args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    child = json.loads(done.stdout)
    assert child["available"] is False and child["stepper"] == "reference_step"
    assert not child["numba_loaded"]
    assert len(child["warnings"]) == 1 and f"{compiled.DISABLE_VARIABLE}=1" in child["warnings"][0]
    expected = ins.step(ins.step(x, 1.0, 2, site.as_array(), ERRORS.as_array()), 1.0, 2,
                        site.as_array(), ERRORS.as_array())
    np.testing.assert_allclose(child["state"], expected, rtol=1e-12, atol=0.0)


FRESH = r'''
import json, os, sys, time
sys.modules["ginscal"] = None  # as inside an FMU: only the bundled copy
sys.path.insert(0, sys.argv[1])
from ginscal_fmu.components import compiled, kernels
cache = compiled.cache_dir("ginscal_fmu.components")
def listing():
    return sorted([f.name, f.stat().st_size, f.stat().st_mtime_ns] for f in cache.glob("*")) if cache.is_dir() else []
before = listing()
started = time.perf_counter()
hits = kernels.warm()
print(json.dumps({"hits": hits, "first_call_s": time.perf_counter() - started, "file": kernels.__file__,
                  "cache": str(cache), "before": before, "after": listing()}))
'''


def test_a_fresh_process_unpacked_elsewhere_loads_the_compiled_kernels_from_the_cache(built_fmus, tmp_path):
    """Two processes, each with the FMU's bundled package in a folder of its own, as hosts unpack FMUs.

    The first may compile (if ``ginscal build-fmus`` has not warmed the cache);
    the second must find every kernel in the cache and write no cache file.
    """
    with zipfile.ZipFile(built_fmus["TrueModel"]) as z:
        z.extractall(tmp_path / "fmu")
    bundled = tmp_path / "fmu" / "resources" / "ginscal_fmu"
    runs = []
    for folder in (tmp_path / "unpacked_a", tmp_path / "unpacked_b"):
        shutil.copytree(bundled, folder / "ginscal_fmu")
        done = subprocess.run([sys.executable, "-c", FRESH, str(folder)], capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr
        runs.append(json.loads(done.stdout))
    first, second = runs
    assert first["file"] != second["file"] and first["cache"] == second["cache"]
    assert second["hits"] and all(n >= 1 for n in second["hits"].values()), second
    assert second["before"] and second["after"] == second["before"]  # read, nothing written
    assert math.isfinite(second["first_call_s"])


NO_NUMBA_FMU = r'''
import json, sys
sys.modules["ginscal"] = None  # the FMU runs its bundled copy only
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
folder = sys.argv[1]
md = read_model_description(folder)
outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
rows = []
for name in ("first", "second"):
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate(loggingOn=True)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    for k in range(50):
        fmu.doStep(k * 1.0, 1.0)
    rows.append(fmu.getReal(outputs))
    fmu.reset()  # runs the slave's __init__ again: no second notice
    fmu.terminate()
    fmu.freeInstance()
print(json.dumps({"outputs": rows, "numba_loaded": "numba" in sys.modules}))
'''


def test_an_fmu_without_numba_runs_the_reference_and_logs_it_once_per_instance(built_fmus, tmp_path, monkeypatch):
    from fmpy import extract

    from ginscal.components import MODELS

    folder = extract(str(built_fmus["GinsPlatform"]), str(tmp_path / "fmu"))
    monkeypatch.setenv(compiled.DISABLE_VARIABLE, "1")
    done = subprocess.run([sys.executable, "-c", NO_NUMBA_FMU, folder], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    *log, last = done.stdout.strip().splitlines()
    child = json.loads(last)
    notices = [line for line in log if "compiled kernels unavailable" in line]
    assert len(notices) == 2 and all(line.startswith("[OK] GinsPlatform: ") for line in notices), log
    assert "FallbackWarning" not in done.stderr and not child["numba_loaded"]
    model = MODELS["GinsPlatform"]()
    for k in range(50):
        model.do_step(k * 1.0, 1.0)
    for row in child["outputs"]:
        np.testing.assert_allclose(row, model.output_array(), rtol=1e-12, atol=0.0)


def test_build_warms_the_cache_of_the_direct_backend_and_of_the_bundled_copy(built_fmus):
    """After ``warm_kernels``, fresh processes of either package load every kernel from the cache."""
    from ginscal.fmus import build

    build.warm_kernels(built_fmus["GinsPlatform"])  # compiles whatever is missing
    fmu = build.warm_kernels(built_fmus["GinsPlatform"])["fmu"]  # the bundled copy, in a child process
    done = subprocess.run([sys.executable, "-c", "import json; from ginscal.components import kernels; "
                           "print(json.dumps(kernels.warm()))"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    direct = json.loads(done.stdout)
    assert fmu.keys() == direct.keys() and "ins_rk4" in fmu
    assert all(n >= 1 for n in (*fmu.values(), *direct.values())), (fmu, direct)
