"""The compiled kernels against their numpy reference, the fallback, and the content-keyed cache.

A kernel is the reference functions compiled, except that its small
products and factorizations are the loops of components/linalg.py where the
reference calls BLAS and LAPACK. So each comparison runs the reference with
those same loops (the ``same_products`` fixture) and asserts the same bits:
the kernel does the reference's IEEE operations in the reference's order.
How the loops differ from BLAS, product by product, is tests/test_linalg.py.
The no-numba paths (a child process, an FMU without numba) run the plain
numpy reference, and are compared with it, in the same BLAS environment.
"""
import json
import math
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from ginscal.components import compiled, linalg
from ginscal.components.physics import ins
from ginscal.components.models.warm import warm
from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
from ginscal.components.physics.sensors import (CORRELATION_NAMES, CORRELATION_PAIRS, SENSOR_ERROR_NAMES, TABLE1_SIGMA, SensorErrors)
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


def kernel_run(x, h, n_sub, site, errors, steps, step=ins.ins_rk4):
    """The same run through the kernel, each step written into one preallocated buffer."""
    out, rows = np.array(x, dtype=float), []
    site_values, error_values = site.as_array(), errors.as_array()
    for _ in range(steps):
        step(out, h, n_sub, site_values, error_values, out)
        rows.append(out.copy())
    return np.array(rows)


@pytest.fixture
def same_products(monkeypatch):
    """Every Python caller of :mod:`linalg`'s references gets the loops that compiled code runs.

    Patched in every module of ``ginscal.components`` that holds a reference
    (``from .linalg import matmul`` binds it there), for this test only.
    """
    if not compiled.AVAILABLE:
        pytest.skip(compiled.UNAVAILABLE_REASON)
    import numba

    warm()  # compiled (or loaded) before the patch: compiled code must not see the Python stand-ins
    products = {(2, 2): linalg.matmul_mm, (2, 1): linalg.matmul_mv, (1, 2): linalg.matmul_vm, (1, 1): linalg.matmul_vv}
    products = {key: numba.njit(f) for key, f in products.items()}
    solves = {2: numba.njit(linalg.spd_solve_matrix), 1: numba.njit(linalg.spd_solve_vector)}
    loops = {id(linalg.matmul): lambda a, b: products[a.ndim, b.ndim](a, b),
             id(linalg.cholesky): numba.njit(linalg.cholesky_loops),
             id(linalg.spd_solve): lambda a, b: solves[b.ndim](a, b)}
    patched = 0
    for module in [m for name, m in sys.modules.items()
                   if name.startswith("ginscal.components") and name != linalg.__name__ and m]:
        for name, value in list(vars(module).items()):
            if id(value) in loops and name in {"matmul", "cholesky", "spd_solve"}:
                monkeypatch.setattr(module, name, loops[id(value)])
                patched += 1
    assert patched >= 8  # kalman, filters, error_model, ins, ins_tangent, transform, ... hold them


def test_the_kernels_run_compiled_here():
    """The test environment has numba: the comparisons below are with compiled code."""
    assert compiled.AVAILABLE, compiled.UNAVAILABLE_REASON
    assert hasattr(ins.ins_rk4, "signatures")


@pytest.mark.usefixtures("same_products")
@pytest.mark.parametrize("n_sub, h", [(1, 1.0), (3, 1.0), (2, 0.37)])
def test_ins_kernel_matches_the_reference_after_100_steps(n_sub, h):
    site = ins.Site.at(-48.1 * DEG, 11.0 * DEG, 812.0)
    x0 = ins.initial_state(site, 120 * FOOT, -700 * FOOT)
    x0[4:] = np.array([0.999, 0.02, -0.03, 0.01]) / np.linalg.norm([0.999, 0.02, -0.03, 0.01])
    expected = reference_run(x0, h, n_sub, site, ERRORS, 100)
    got = kernel_run(x0, h, n_sub, site, ERRORS, 100)
    np.testing.assert_array_equal(got, expected)
    assert np.all(np.abs(expected[-1] - x0) > 0.0)  # every state component moved


@pytest.mark.usefixtures("same_products")
def test_ins_kernel_on_the_paper_trajectory():
    """The paper's 5000-s test (−1500 ft/s east, Table 1 errors) through the kernel and the reference."""
    site = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
    x0 = ins.initial_state(site, 0.0, PAPER_V0_EAST)
    expected = ins.integrate(x0, 1.0, 5000, site, TABLE1_SIGMA)[1:]
    got = kernel_run(x0, 1.0, 1, site, TABLE1_SIGMA, 5000)
    np.testing.assert_array_equal(got, expected)
    assert np.ptp(expected[:, 3]) > 900.0  # the Schuler swing of the east velocity [m/s] is in it


@pytest.mark.usefixtures("same_products")
@pytest.mark.parametrize("n_sub, h", [(1, 1.0), (2, 0.37)])
def test_whole_record_kernel_equals_the_reference_integrator(n_sub, h):
    """:func:`ins.ins_run` over 3000 steps against :func:`ins.integrate`, Table 1 at 3σ."""
    site = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
    x0 = ins.initial_state(site, 0.0, PAPER_V0_EAST)
    x = np.empty((3001, 8))
    ins.ins_run(x0, h, 3000, n_sub, site.as_array(), ERRORS.as_array(), x)
    expected = ins.integrate(x0, h, 3000, site, ERRORS, n_sub)
    np.testing.assert_array_equal(x, expected)
    assert np.all(np.abs(expected[-1] - x0) > 0.0)  # every state component moved


@pytest.mark.usefixtures("same_products")
def test_step_dispatches_to_the_kernel_and_equals_the_reference_step():
    site = ins.Site.at(0.3, -1.2, 10.0)
    x = ins.initial_state(site, 5.0, -3.0)
    assert ins.stepper() is ins.ins_rk4
    compiled_state = ins.step(x, 1.0, 2, site.as_array(), ERRORS.as_array())
    reference = ins.reference_step(x, 1.0, 2, site.as_array(), ERRORS.as_array(), np.empty(8))
    np.testing.assert_array_equal(compiled_state, reference)
    np.testing.assert_array_equal(x, ins.initial_state(site, 5.0, -3.0))  # the input is not changed


def test_site_array_round_trip():
    site = ins.Site.at(0.3, -1.2, 10.0)
    assert ins.Site.from_array(site.as_array()) == site


FALLBACK = r'''
import json, sys, warnings
import numpy as np
from ginscal.components import compiled
from ginscal.components.physics import ins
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
    first = ins.reference_step(x, 1.0, 2, site.as_array(), ERRORS.as_array(), np.empty(8))
    expected = ins.reference_step(first, 1.0, 2, site.as_array(), ERRORS.as_array(), np.empty(8))
    np.testing.assert_array_equal(child["state"], expected)  # the same numpy, the same BLAS environment


FRESH = r'''
import json, os, sys, time
sys.modules["ginscal"] = None  # as inside an FMU: only the bundled copy
sys.path.insert(0, sys.argv[1])
from ginscal_fmu.components import compiled
from ginscal_fmu.components.models import warm as kernels
cache = compiled.cache_dir("ginscal_fmu.components")
def listing():
    return sorted([f.name, f.stat().st_size, f.stat().st_mtime_ns] for f in cache.rglob("*") if f.is_file()) if cache.is_dir() else []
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
    """The FMU's numpy reference against the same reference here (the same numpy, the same BLAS environment)."""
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
    monkeypatch.setattr(ins, "stepper", lambda: ins.reference_step)
    monkeypatch.setattr(ins, "output_writer", lambda: ins.reference_outputs)
    model = MODELS["GinsPlatform"]()
    for k in range(50):
        model.do_step(k * 1.0, 1.0)
    for row in child["outputs"]:
        np.testing.assert_array_equal(row, model.output_array())


def test_build_warms_the_cache_of_the_direct_backend_and_of_the_bundled_copy(built_fmus):
    """After ``warm_kernels``, fresh processes of either package load every kernel from the cache."""
    from ginscal.fmus import build

    build.warm_kernels(built_fmus["GinsPlatform"])  # compiles whatever is missing
    fmu = build.warm_kernels(built_fmus["GinsPlatform"])["fmu"]  # the bundled copy, in a child process
    done = subprocess.run([sys.executable, "-c", "import json; from ginscal.components.models.warm import warm; "
                           "print(json.dumps(warm()))"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    direct = json.loads(done.stdout)
    assert fmu.keys() == direct.keys() and {"ins_rk4", "filter_step", "covariance_kernel"} <= fmu.keys()
    assert all(n >= 1 for n in (*fmu.values(), *direct.values())), (fmu, direct)


# --- the estimators' kernels against their numpy reference ------------------------------------------

from ginscal.components.estimation import batch, filters, observability
from ginscal.components.physics import ins_tangent
from ginscal.components.models.calibration_filter import CalibrationFilterModel  # noqa: E402
from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel


def paper_inputs(steps, gins_parameters):
    """The filter's input arrays (steps, 23) along the paper's test: GINS and true-model outputs at t_k."""
    gins, truth = GinsPlatformModel(gins_parameters), TrueModelModel()
    names = CalibrationFilterModel.input_names()
    rows = []
    for k in range(steps):
        g, r = gins.outputs(), truth.outputs()
        rows.append([g[n[5:]] if n.startswith("gins_") else r[n[4:]] for n in names])
        gins.do_step(float(k), 1.0)
        truth.do_step(float(k), 1.0)
    return np.array(rows)


def run_filter(model, inputs, step, site):
    """``step`` (the reference filters.filter_step or filters.filter_step_kernel) over the inputs, the model's
    :class:`~ginscal.components.estimation.filters.FilterConfig` with ``site``; (x, P) after."""
    x, p, f, innovation = model.x.copy(), model.P.copy(), model._F.copy(), np.zeros(4)
    config = model._configuration(1.0)._replace(site=site)
    if step is filters.filter_step_kernel:  # it takes the configuration as a plain tuple
        config = filters.plain_config(config)
    for k, u in enumerate(inputs):
        status, _ = step(config, np.ascontiguousarray(u), x, p, f, innovation)
        assert status == 0, (k, status)
    return x, p


@pytest.mark.usefixtures("same_products")
@pytest.mark.parametrize("case", [1, 2, 3])
@pytest.mark.parametrize("noise", [0.0, 1.0])
@pytest.mark.parametrize("instability", [0.0, 1.0])
def test_filter_kernel_matches_the_reference_after_100_steps(case, noise, instability):
    """x̂ and P after 100 steps of the paper's test (Table 1 errors 3σ, quantization; with noise: the
    GINS's white noise and the filter's Q; with instability: the filter's five Gauss–Markov states)
    through the compiled step and the numpy reference."""
    walks = {"gyro_random_walk": noise * 1e-3 * DEG / 60.0, "accel_random_walk": noise * 3e-5}
    gins_parameters = {**{n: getattr(ERRORS, n) for n in SENSOR_ERROR_NAMES}, "seed": 3, **walks}
    inputs = paper_inputs(100, gins_parameters)
    biases = {"gyro_bias_instability": instability * 0.005 * DEG / 3600.0,
              "accel_bias_instability": instability * 1e-4, "gyro_bias_correlation_time": 600.0}
    model = CalibrationFilterModel({"case": case, **walks, **biases})
    assert len(model.gauss_markov) == 5 * instability
    x_ref, p_ref = run_filter(model, inputs, filters.filter_step, model.site)
    x_k, p_k = run_filter(model, inputs, filters.filter_step_kernel, ins.site_tuple(model.site.as_array()))
    np.testing.assert_array_equal(x_k, x_ref)
    np.testing.assert_array_equal(p_k, p_ref)
    n = model.n_nav
    assert np.all(np.diag(p_ref)[n:] < np.diag(model.P)[n:])  # the filter learned something on every state
    assert np.count_nonzero(x_ref[n:]) == 11 + 5 * instability


def test_filter_model_runs_the_kernel():
    assert CalibrationFilterModel({"case": 2})._step is filters.filter_step_kernel


def test_no_kernel_takes_more_than_eight_arguments():
    """Issue #23: a filter's configuration and output slots are named tuples, so no kernel, compiled or its
    numpy reference, has a long positional signature."""
    import inspect
    from ginscal.components.estimation import gain_sequence, kalman
    from ginscal.components.models.warm import KERNELS
    functions = [getattr(k, "py_func", k) for name, k in KERNELS.items() if not name.startswith(("ins", "tangent",
                                                                                                 "sensitivity"))]
    functions += [f for module in (filters, gain_sequence, kalman) for f in vars(module).values()
                  if inspect.isfunction(f) and f.__module__ == module.__name__]
    assert len(functions) > 20
    long = {f.__qualname__: len(inspect.signature(f).parameters) for f in functions
            if len(inspect.signature(f).parameters) > 8}
    assert not long, long


@pytest.mark.usefixtures("same_products")
def test_tangent_kernel_matches_the_reference_after_100_steps():
    """y, Φ, Γ of each of 100 steps (2 sub-steps) along a perturbed paper trajectory."""
    site = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
    theta = ERRORS.as_array()
    x = ins.initial_state(site, 3.0, PAPER_V0_EAST)
    y, phi, gamma = np.empty(8), np.empty((8, 8)), np.empty((8, 11))
    for _ in range(100):
        expected = ins_tangent.step_tangent(x, 1.0, 2, site, theta)
        ins_tangent.tangent_step(x, 1.0, 2, site.as_array(), theta, y, phi, gamma)
        for got, want in zip((y, phi, gamma), expected):
            np.testing.assert_array_equal(got, want)
        x = expected[0]
    assert np.count_nonzero(gamma[4:, :7]) == 28  # every gyro coefficient acts on every δq row


@pytest.mark.usefixtures("same_products")
def test_sensitivity_kernel_and_the_bound_equal_the_reference():
    """x_k, S_k of 300 steps, and the Cramér–Rao σ from them, compiled vs numpy."""
    site = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
    x0 = ins.initial_state(site, 0.0, PAPER_V0_EAST)
    theta = ERRORS.as_array()
    x_k, s_k = observability.sensitivities(site, x0, 1.0, 300, 1, theta)
    x_r, s_r = observability.reference_sensitivities(site, x0, 1.0, 300, 1, theta)
    np.testing.assert_array_equal(x_k, x_r)
    np.testing.assert_array_equal(s_k, s_r)
    r_diag = observability.measurement_noise()
    bound_k = observability.crb_from_sensitivities(s_k[:, :4], r_diag, TABLE1_SIGMA.as_array())
    bound_r = observability.crb_from_sensitivities(s_r[:, :4], r_diag, TABLE1_SIGMA.as_array())
    np.testing.assert_array_equal(bound_k.sigma_bayes, bound_r.sigma_bayes)
    assert np.all(bound_r.sigma_bayes < TABLE1_SIGMA.as_array())


@pytest.mark.usefixtures("same_products")
def test_batch_estimate_is_the_same_through_the_kernels_and_the_reference(monkeypatch):
    site = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
    x0 = ins.initial_state(site, 0.0, PAPER_V0_EAST)
    theta = 0.5 * ERRORS.as_array()
    z = batch.synthetic_record(site, x0, 1.0, 400, 1, theta, rng=np.random.default_rng(5))
    compiled_result = batch.BatchCalibration(site, x0, 1.0, 400).estimate(z)
    monkeypatch.setattr(observability, "sensitivities", observability.reference_sensitivities)
    reference_result = batch.BatchCalibration(site, x0, 1.0, 400).estimate(z)
    assert compiled_result.iterations == reference_result.iterations
    np.testing.assert_array_equal(compiled_result.sigma, reference_result.sigma)
    np.testing.assert_array_equal(compiled_result.theta, reference_result.theta)


@pytest.mark.usefixtures("same_products")
@pytest.mark.parametrize("walks", [{}, {"gyro_random_walk": 1e-5, "accel_random_walk": 1e-4}])
def test_gins_model_through_the_kernel_equals_the_reference_step(monkeypatch, walks):
    """GinsPlatform outputs after 100 steps of 2.5 s (3 sub-steps, white noise drawn per sub-step)."""
    parameters = {**{n: getattr(ERRORS, n) for n in SENSOR_ERROR_NAMES}, "seed": 9, **walks}
    compiled_model = GinsPlatformModel(parameters)
    assert compiled_model._step is ins.ins_rk4
    monkeypatch.setattr(ins, "stepper", lambda: ins.reference_step)
    monkeypatch.setattr(ins, "output_writer", lambda: ins.reference_outputs)
    reference_model = GinsPlatformModel(parameters)
    for k in range(100):
        compiled_model.do_step(2.5 * k, 2.5)
        reference_model.do_step(2.5 * k, 2.5)
    np.testing.assert_array_equal(compiled_model.output_array(), reference_model.output_array())
    assert compiled_model.outputs() == dict(zip(GinsPlatformModel.output_names(),
                                                compiled_model.output_array().tolist()))


FILTER_FALLBACK = r'''
import json, sys
from ginscal.components import compiled
from ginscal.components.models.calibration_filter import CalibrationFilterModel
inputs = json.loads(sys.argv[1])
model = CalibrationFilterModel({"case": int(sys.argv[2])})
for k, u in enumerate(inputs):
    model.set_input_array(u)
    model.do_step(float(k), 1.0)
print(json.dumps({"available": compiled.AVAILABLE, "x": model.x.tolist(), "P": model.P.tolist()}))
'''


@pytest.mark.parametrize("case", [1, 3])
def test_without_numba_the_filter_gives_the_same_estimates(monkeypatch, case):
    """The model without numba (a child process) steps the numpy reference: here, the same reference."""
    inputs = paper_inputs(30, {**{n: getattr(ERRORS, n) for n in SENSOR_ERROR_NAMES}, "seed": 4})
    model = CalibrationFilterModel({"case": case})
    x, p = run_filter(model, inputs, filters.filter_step, model.site)
    monkeypatch.setenv(compiled.DISABLE_VARIABLE, "1")
    done = subprocess.run([sys.executable, "-c", FILTER_FALLBACK, json.dumps(inputs.tolist()), str(case)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    child = json.loads(done.stdout)
    assert child["available"] is False
    np.testing.assert_array_equal(child["x"], x)
    np.testing.assert_array_equal(child["P"], p)


@pytest.mark.parametrize("case", [1, 2, 3])
def test_filter_outputs_kernel_equals_the_reference_with_a_zero_variance(case):
    """Every output after 100 steps of the paper's test, one sensor error with prior 0 (its correlations
    are 0, its σ 0), through the compiled output call and the numpy reference."""
    inputs = paper_inputs(100, {**{n: getattr(ERRORS, n) for n in SENSOR_ERROR_NAMES}, "seed": 2})
    model = CalibrationFilterModel({"case": case, "prior_accel_scale_x": 0.0})
    assert model._outputs is filters.filter_outputs_kernel
    for k, u in enumerate(inputs):
        model.set_input_array(u)
        model.do_step(float(k), 1.0)
    compiled_out = model.output_array().copy()
    reference_out = np.full_like(compiled_out, np.nan)
    filters.filter_outputs(model.x, model.P, model.innovation, model.nis, model._slots, reference_out)
    slots = model._slots
    written = np.concatenate([slots.est, slots.sigma, slots.innovation, [slots.nis], slots.corr])
    np.testing.assert_array_equal(compiled_out[written], reference_out[written])
    names = CalibrationFilterModel.output_names()
    out = dict(zip(names, compiled_out))
    zero = [name for name, pair in zip(CORRELATION_NAMES, CORRELATION_PAIRS)
            if SENSOR_ERROR_NAMES.index("accel_scale_x") in pair]
    assert len(zero) == 10 and all(out[name] == 0.0 for name in zero)
    assert out["sigma_accel_scale_x"] == 0.0
    assert np.count_nonzero([out[name] for name in CORRELATION_NAMES]) == 45
    i, j = model.n_nav, model.n_nav + 1
    assert out[CORRELATION_NAMES[0]] == pytest.approx(model.P[i, j] / math.sqrt(model.P[i, i] * model.P[j, j]),
                                                      rel=1e-14)
    assert [out[f"sigma_{n}"] for n in model.state_names] == np.sqrt(np.maximum(np.diag(model.P), 0.0)).tolist()
    assert [out[f"est_{n}"] for n in model.state_names] == model.x.tolist()
