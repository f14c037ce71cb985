"""The exported SSP in third-party FMI masters, against ``ginscal run``.

- ecos (PyPI ``ecospy``): its ``ecos simulate`` command line, a C++ process
  with no Python of its own (the FMUs' loader starts Python; no LD_PRELOAD),
  and its engine library driven from a small C program, also without Python,
  to read every output at full precision (the CLI's CSV prints 6 decimals).
- libcosim (PyPI ``libcosimpy``): ``CosimExecution.from_ssp_file`` in a child
  Python process.

All of them, like ``ginscal run``, step every FMU t → t+h from inputs taken at
t (Jacobi, docs/design.md §5), so they make the same FMU calls with the same
arguments: the values must agree to 1e-9 relative (they are in fact equal).
Each test runs the paper scenario, Monte Carlo run 0, shortened to 20 steps
(the ecos CLI divides by zero below 10 steps); one runs GINS and true model
for the full 5000 s.
"""
import contextlib
import dataclasses
import csv
import importlib.util
import io
import json
import stat
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ginscal.orchestrator.export import ssp
from ginscal.orchestrator.cli import main as cli_main
from ginscal.orchestrator.results import read_signals
from ginscal.orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
from environment import BARE_ENV  # PATH and the numerics variables (tests/environment.py)
RTOL = 1e-9
CSV_ATOL = 0.5e-6 + 1e-12
"""ecos writes CSV values with std::to_string (printf "%f", 6 decimals): the
printed value is within half a unit of the 6th decimal; parsing it back adds
at most half an ulp (< 1e-13 for |x| < 1000)."""


def ginscal_case(tmp_path_factory, scenario_file, stop, run_index):
    """Run ``ginscal run`` and ``ginscal export-ssp`` on a shortened copy of a scenario."""
    root = tmp_path_factory.mktemp(Path(scenario_file).stem)
    text = Path(scenario_file).read_text().replace("stop: 5000 s", f"stop: {stop} s")
    assert f"stop: {stop} s" in text
    yaml_file = root / "scenario.yaml"
    yaml_file.write_text(text)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert cli_main(["run", str(yaml_file), "-o", str(root / "out"), "--run-index", str(run_index)]) == 0
        assert cli_main(["export-ssp", str(yaml_file), "-o", str(root / "system.ssp"), "--run", str(run_index)]) == 0
    scenario = load_scenario(yaml_file)
    signals = read_signals(root / "out" / "signals.parquet")
    keep = [i for i, c in enumerate(signals.columns)  # other hosts run the FMUs, not the post-run analyses
            if not scenario.instances[c.partition(".")[0]].is_analysis]
    signals = dataclasses.replace(signals, values=signals.values[:, keep], columns=tuple(signals.columns[i] for i in keep),
                                  units=tuple(signals.units[i] for i in keep))
    return SimpleNamespace(root=root, scenario=scenario, signals=signals,
                           ssp=root / "system.ssp", set_name=ssp.parameter_set_name(scenario, run_index))


@pytest.fixture(scope="module")
def paper(built_fmus, tmp_path_factory):
    return ginscal_case(tmp_path_factory, ROOT / "scenarios" / "paper_east_1500.yaml", 20, 0)


@pytest.fixture(scope="module")
def ecos(tmp_path_factory):
    """ecospy's binaries folder, made executable (the wheel may lack the bit)."""
    spec = importlib.util.find_spec("ecospy")
    if spec is None:
        pytest.skip("ecospy is not installed (pip install 'ginscal[masters]')")
    folder = Path(spec.origin).parent / "binaries"
    for exe in ("ecos", "proxyfmu"):
        path = folder / exe
        path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    ldd = subprocess.run(["ldd", str(folder / "libecosc.so")], capture_output=True, text=True).stdout
    missing = [line.split()[0] for line in ldd.splitlines() if "not found" in line]
    if missing:
        pytest.skip(f"ecos cannot run: {', '.join(missing)} missing (Debian: apt-get install libtbb12)")
    return folder


ECOS_HOST = r"""
#include <dlfcn.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
/* ecos_host LIBECOSC SSP STEP_SIZE STEPS PARAMETER_SET ID...: t and each id ("instance::variable") per step */
int main(int argc, char **argv)
{
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 1; }
    void *(*create)(const char *, double) = (void *(*)(const char *, double))dlsym(lib, "ecos_simulation_create_from_ssp");
    bool (*init)(void *, double, const char *) = (bool (*)(void *, double, const char *))dlsym(lib, "ecos_simulation_init");
    double (*step)(void *, size_t) = (double (*)(void *, size_t))dlsym(lib, "ecos_simulation_step");
    double (*now)(void *) = (double (*)(void *))dlsym(lib, "ecos_simulation_get_time");
    bool (*get)(void *, const char *, double *) = (bool (*)(void *, const char *, double *))dlsym(lib, "ecos_simulation_get_real");
    void (*terminate)(void *) = (void (*)(void *))dlsym(lib, "ecos_simulation_terminate");
    void (*destroy)(void *) = (void (*)(void *))dlsym(lib, "ecos_simulation_destroy");
    const char *(*error)(void) = (const char *(*)(void))dlsym(lib, "ecos_last_error_msg");
    void *sim = create(argv[2], strtod(argv[3], NULL));
    long n = strtol(argv[4], NULL, 10);
    if (!sim || !init(sim, 0.0, argv[5])) { fprintf(stderr, "ecos: %s\n", error()); return 2; }
    for (long k = 0; k <= n; k++) {
        if (k > 0) step(sim, 1);
        printf("%.17g", now(sim));
        for (int i = 6; i < argc; i++) {
            double v;
            if (!get(sim, argv[i], &v)) { fprintf(stderr, "%s: %s\n", argv[i], error()); return 3; }
            printf(",%.17g", v);
        }
        printf("\n");
    }
    terminate(sim);
    destroy(sim);
    return 0;
}
"""


@pytest.fixture(scope="module")
def ecos_host(ecos, tmp_path_factory):
    root = tmp_path_factory.mktemp("ecos_host")
    (root / "ecos_host.c").write_text(ECOS_HOST)
    subprocess.run(["gcc", "-std=c11", "-Wall", "-Werror", str(root / "ecos_host.c"), "-o", str(root / "ecos_host"),
                    "-ldl"], check=True)
    return root / "ecos_host"


def assert_matches(case, time, columns, rtol=RTOL, atol=0.0):
    """Every output ``ginscal run`` recorded, against the master's ``columns`` (name → values)."""
    s = case.signals
    np.testing.assert_allclose(time, s.time, rtol=0, atol=1e-9 * case.scenario.step)
    assert set(s.columns) <= set(columns), sorted(set(s.columns) - set(columns))[:5]
    worst = 0.0
    for name in s.columns:
        np.testing.assert_allclose(columns[name], s.column(name), rtol=rtol, atol=atol, err_msg=name)
        worst = max(worst, float(np.max(np.abs(columns[name] - s.column(name)))))
    return worst


def run_ecos_cli(ecos, case, cwd):
    s = case.scenario
    done = subprocess.run([str(ecos / "ecos"), "simulate", "--path", str(case.ssp), "--stepSize", repr(s.step),
                           "--startTime", repr(s.start), "--stopTime", repr(s.stop),
                           "--parameterSet", case.set_name, "-l", "warn"],
                          cwd=cwd, env=BARE_ENV, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    [csv_file] = list(Path(cwd).glob("*.csv"))
    rows = list(csv.reader(csv_file.open(), skipinitialspace=True))
    names = [h.split("[")[0].replace("::", ".") for h in rows[0]]
    data = np.array([[float(x) for x in r if x != ""] for r in rows[1:]])
    return data[:, names.index("time")], {n: data[:, i] for i, n in enumerate(names)}


def test_ecos_cli_runs_the_ssp_without_python(ecos, paper, tmp_path):
    """`ecos simulate` (no Python in the process, no LD_PRELOAD) equals `ginscal run` to its CSV's 6 decimals."""
    time, columns = run_ecos_cli(ecos, paper, tmp_path)
    assert_matches(paper, time, columns, rtol=RTOL, atol=CSV_ATOL)
    assert columns["gins.seed"][0] == paper.scenario.drawn(0)[("gins", "seed")]  # the run's draw was applied


def run_ecos_engine(ecos, ecos_host, case):
    s = case.scenario
    ids = [c.replace(".", "::", 1) for c in case.signals.columns]
    done = subprocess.run([str(ecos_host), str(ecos / "libecosc.so"), str(case.ssp), repr(s.step), str(s.n_steps),
                           case.set_name, *ids], env=BARE_ENV, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    data = np.loadtxt(io.StringIO(done.stdout), delimiter=",", ndmin=2)
    return data[:, 0], {c: data[:, i + 1] for i, c in enumerate(case.signals.columns)}


def test_ecos_engine_matches_ginscal_run_to_1e9(ecos, ecos_host, paper):
    """The ecos engine in a C process (no Python of its own), every output at full precision."""
    time, columns = run_ecos_engine(ecos, ecos_host, paper)
    # every output of every co-simulation instance is compared, none left out
    assert len(paper.signals.columns) == sum(len(spec.interface.recorded_outputs)
                                             for spec in paper.scenario.cosim_only().instances.values())
    assert assert_matches(paper, time, columns) == 0.0  # the same FMU calls give the same bits


def test_ecos_engine_full_length(ecos, ecos_host, built_fmus, tmp_path_factory):
    """GINS and true model for the paper's full 5000 s (the Schuler oscillation over ~1 period)."""
    case = ginscal_case(tmp_path_factory, ROOT / "scenarios" / "paper_true_model.yaml", 5000, 0)
    time, columns = run_ecos_engine(ecos, ecos_host, case)
    assert len(time) == 5001
    assert assert_matches(case, time, columns) == 0.0


LIBCOSIM_RUN = textwrap.dedent("""
    import json, sys
    from ctypes import POINTER, c_double, c_int, c_int64, c_size_t, c_uint32
    from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy._internal import libcosimc, wrap_function

    ssp_dir, step_ns, n, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    log_output_level(CosimLogLevel.WARNING)
    execution = CosimExecution.from_ssp_file(ssp_dir, step_size=step_ns)
    observer = CosimObserver.create_time_series()
    execution.add_observer(observer)
    variables = {}
    for info in execution.slave_infos():
        for v in execution.slave_variables(info.index):
            if v.causality == CosimVariableCausality.OUTPUT.value and v.type == CosimVariableType.REAL.value:
                variables[f"{info.name.decode()}.{v.name.decode()}"] = (info.index, v.reference)
                observer.start_time_series(info.index, v.reference, CosimVariableType.REAL)
    execution.simulate_until(n * step_ns)
    get = wrap_function(lib=libcosimc(), funcname="cosim_observer_slave_get_real_samples",
                        argtypes=[POINTER(CosimObserver), c_int, c_uint32, c_int64, c_size_t,
                                  c_double * (n + 1), c_int64 * (n + 1), c_int64 * (n + 1)], restype=c_int64)
    result = {}
    for name, (slave, ref) in variables.items():
        values, steps, times = (c_double * (n + 1))(), (c_int64 * (n + 1))(), (c_int64 * (n + 1))()
        count = get(observer.ptr(), slave, ref, 0, n + 1, values, steps, times)
        result[name] = list(values[:count])
        result["time"] = [t * 1e-9 for t in times[:count]]
    json.dump(result, open(out, "w"))
""")


def test_libcosim_matches_ginscal_run_to_1e9(paper, tmp_path):
    if importlib.util.find_spec("libcosimpy") is None:
        pytest.skip("libcosimpy is not installed (pip install 'ginscal[masters]')")
    s = paper.scenario
    step_ns = round(s.step * 1e9)
    assert step_ns * 1e-9 == s.step  # libcosim's integer nanoseconds represent the step exactly
    out = tmp_path / "libcosim.json"
    done = subprocess.run([sys.executable, "-c", LIBCOSIM_RUN, str(paper.ssp), str(step_ns), str(s.n_steps), str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    result = {k: np.array(v) for k, v in json.loads(out.read_text()).items()}
    time = result.pop("time")
    assert len(time) == s.n_steps + 1
    assert assert_matches(paper, time, result) == 0.0
