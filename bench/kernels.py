"""Per-step cost of the compiled kernels and of the FMU slave wrapper (not a test).

::

    .venv/bin/python bench/kernels.py [--repeats 7] [--stop 1000] [--old-slave REV]

Prints medians (and the range) over ``--repeats`` interleaved repeats, all
in this process unless said otherwise:

1. **Per-step cost of each kernel** against its numpy reference, in µs per
   1-s step of the paper's test: the INS step (``ins.reference_step`` vs
   ``ins.ins_rk4``), the tangent-linear step (``ins_tangent.step_tangent``
   vs ``ins_tangent.tangent_step``), the filter step of cases 1, 2, 3
   (``filters.filter_step`` vs ``filters.filter_step_kernel``, on the state after
   50 steps), the filter models' whole ``do_step`` with array I/O and the
   GINS model's ``do_step``.
2. **FMU slave wrapper**, the Python side of one communication step for the
   paper's five instances (gins, truth, case1-3): ``set_real`` of the
   connected inputs + ``do_step`` + ``get_real`` of every output, called on
   the slave objects as pythonfmu's C++ layer calls them, with each model's
   own ``do_step`` replaced by a no-op so that only the wrapper and the
   models' input/output interface are timed; "stub models" also make the
   models' outputs constant and their input setters no-ops, leaving the
   wrapper alone (what the lean slave costs once the models' array
   interface writes into buffers). "old" is ``fmus/slave.py`` of
   git revision ``--old-slave`` (default: the last one before the lean
   slave), "lean" the current one. The C++/ctypes part of an FMI call is
   the same for both and not included (see bench/montecarlo.py for whole
   FMU steps).
3. **First kernel call in a fresh process**: a new Python process with the
   FMUs' bundled package copied to a new folder (as a host unpacks an FMU)
   imports it and makes the first kernel call (loaded from the cache warmed
   by ``ginscal build-fmus``); numba's import time is listed apart.
4. **Whole steps**: the paper's scenario run by the Master on the FMUs
   (lean slave) and on the direct backend, each run in a process of its own, alternately; thread CPU time
   per step, master included, of the third run of the process (the first loads the kernels).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
OLD_SLAVE_REV = "d8bcb81"
"""The last revision whose fmus/slave.py is the per-variable, dictionary-per-step slave."""


def per_call_us(call, n: int) -> float:
    """Mean µs of ``call()`` over n calls (thread CPU time)."""
    start = time.thread_time_ns()
    for _ in range(n):
        call()
    return (time.thread_time_ns() - start) / 1e3 / n


def summary(values: list[float]) -> str:
    return f"{statistics.median(values):8.2f}  [{min(values):.2f}, {max(values):.2f}]"


# --- 1. per-step cost of each kernel against its numpy reference ---------------

def kernel_costs(repeats: int) -> dict[str, list[float]]:
    """µs per call: (reference, kernel) of the INS step, the tangent step, and the filter step of cases
    1, 2, 3 (on the state after 50 steps of the paper's test), and the models' whole do_step."""
    from ginscal.components.estimation import filters
    from ginscal.components.models.calibration_filter import CalibrationFilterModel
    from ginscal.components.physics import ins, ins_tangent
    from ginscal.components.models import warm as kernels
    from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
    from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel
    from ginscal.components.physics.sensors import TABLE1_SIGMA

    kernels.warm()
    site = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
    x = ins.initial_state(site, 0.0, PAPER_V0_EAST)
    site_values, theta, out = site.as_array(), TABLE1_SIGMA.as_array(), np.empty(8)
    y, phi, gamma = np.empty(8), np.empty((8, 8)), np.empty((8, 11))
    calls = {
        "INS step, numpy reference (ins.reference_step)": (
            lambda: ins.reference_step(x, 1.0, 1, site_values, theta, out), 2000),
        "INS step, kernel ins.ins_rk4": (lambda: ins.ins_rk4(x, 1.0, 1, site_values, theta, out), 50000),
        "tangent step, numpy reference (step_tangent)": (
            lambda: ins_tangent.step_tangent(x, 1.0, 1, site, theta), 500),
        "tangent step, kernel ins_tangent.tangent_step": (
            lambda: ins_tangent.tangent_step(x, 1.0, 1, site_values, theta, y, phi, gamma), 20000),
    }
    gins, truth = GinsPlatformModel({n: float(v) for n, v in zip(TABLE1_SIGMA.__dataclass_fields__, theta)}), \
        TrueModelModel()
    inputs = []
    for k in range(2000):
        inputs.append(np.concatenate([gins.output_array()[:4], truth.output_array()[:11]]))
        gins.do_step(float(k), 1.0)
        truth.do_step(float(k), 1.0)

    def filter_run(case, function, site_arg, steps):
        """Mean over ``steps`` consecutive steps of the paper's test, from a new filter each time."""
        def run():
            m = CalibrationFilterModel({"case": case})
            config = m._configuration(1.0)
            config = config._replace(site=m.site) if site_arg is None else filters.plain_config(config)
            start = time.thread_time_ns()
            for u in inputs[:steps]:
                function(config, u, m.x, m.P, m._F, m.innovation)
            return (time.thread_time_ns() - start) / 1e3 / steps
        return run

    def model_run(case, steps):
        """Mean over ``steps`` steps of a new filter model each time."""
        def run():
            m = CalibrationFilterModel({"case": case})
            start = time.thread_time_ns()
            for k, u in enumerate(inputs[:steps]):
                m.set_input_array(u)
                m.do_step(float(k), 1.0)
                m.output_array()
            return (time.thread_time_ns() - start) / 1e3 / steps
        return run

    runs = {}
    for case in (1, 2, 3):
        runs[f"filter case {case}, numpy reference (filters.filter_step)"] = filter_run(case, filters.filter_step,
                                                                                        None, 200)
        runs[f"filter case {case}, kernel filters.filter_step_kernel"] = filter_run(case, filters.filter_step_kernel,
                                                                             site_values, 2000)
        runs[f"filter case {case}, model set_input_array + do_step + output_array"] = model_run(case, 2000)
    calls["GINS model do_step + output_array"] = (lambda: (gins.do_step(50.0, 1.0), gins.output_array()), 20000)
    calls["TrueModel do_step + output_array"] = (lambda: (truth.do_step(50.0, 1.0), truth.output_array()), 20000)
    results = {name: [] for name in [*calls, *runs]}
    for _ in range(repeats):
        for name, (call, n) in calls.items():
            results[name].append(per_call_us(call, n))
        for name, run in runs.items():
            results[name].append(run())
    return results


# --- 2. FMU slave wrapper ----------------------------------------------------

def load_slave_module(rev: str | None):
    """``fmus/slave.py`` now (rev None) or of git revision ``rev``, as a module of ``ginscal.fmus``."""
    import ginscal.fmus

    if rev is None:
        import ginscal.fmus.slave as module
        return module
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:fmus/slave.py"], capture_output=True,
                            text=True, check=True).stdout
    path = Path(tempfile.mkdtemp(prefix="ginscal-old-slave-")) / "slave_old.py"
    path.write_text(source, encoding="utf-8")
    spec = importlib.util.spec_from_file_location("ginscal.fmus.slave_old", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    assert ginscal.fmus.__name__ == module.__package__
    return module


def paper_instances():
    """(instance name, model class, parameters, connected input names) of the paper's scenario."""
    from ginscal.components import MODELS
    from ginscal.orchestrator.cosim.master import Master
    from ginscal.orchestrator.scenario import load_scenario

    scenario = load_scenario(PAPER)
    with Master(scenario, "direct") as master:
        connected = {i.name: i.inputs for i in master.instances}
        identifiers = {i.name: i.interface.identifier for i in master.instances}
    cases = {"case1": {"case": 1}, "case2": {"case": 2}, "case3": {"case": 3}}
    return [(name, MODELS[identifiers[name]], cases.get(name, {}), connected[name]) for name in connected]


def frozen_model(model_class, stub: bool):
    """``model_class`` with a no-op ``do_step``; with ``stub``, also constant outputs and ignored inputs.

    The stub leaves only the wrapper's own work: what the lean slave costs
    once a model's array interface is a buffer (the floor of the wrapper).
    """
    members = {"do_step": lambda self, t, h: None, "__module__": model_class.__module__}
    if stub:
        def __init__(self, parameters=None):
            model_class.__init__(self, parameters)
            self._array = model_class.output_array(self).copy()
            self._dict = dict(zip(model_class.output_names(), self._array.tolist()))
        members.update(__init__=__init__, outputs=lambda self: self._dict, output_array=lambda self: self._array,
                       set_inputs=lambda self, values: None, set_input_array=lambda self, values: None)
    return type(model_class.__name__, (model_class,), members)


def wrapper_stepper(module, model_class, parameters: dict, inputs: tuple[str, ...], stub: bool):
    """A slave of ``module.ModelSlave`` around :func:`frozen_model` → one FMI step as a call."""
    frozen = frozen_model(model_class, stub)
    slave_class = type(model_class.name, (module.ModelSlave,), {"model_class": frozen})
    slave = slave_class(instance_name="bench", resources=None)
    refs = {v.name: v.value_reference for v in slave.vars.values()}
    reals = [n for n in parameters if isinstance(parameters[n], float)]
    integers = [n for n in parameters if n not in reals]
    slave.set_real([refs[n] for n in reals], [parameters[n] for n in reals])
    slave.set_integer([refs[n] for n in integers], [parameters[n] for n in integers])
    slave.exit_initialization_mode()
    in_refs = [refs[n] for n in inputs]
    out_refs = [refs[v.name] for v in model_class.of_causality("output")]
    values = slave.get_real(in_refs)

    def step():
        slave.set_real(in_refs, values)
        slave.do_step(0.0, 1.0)
        return slave.get_real(out_refs)
    return step, slave


def wrapper_costs(repeats: int, old_rev: str) -> tuple[dict[str, list[float]], bool]:
    """µs per step for the five instances: (old | lean) × (today's models | stub models)."""
    instances = paper_instances()
    modules = {"lean": load_slave_module(None)}
    try:
        modules["old"] = load_slave_module(old_rev)
    except subprocess.CalledProcessError as e:
        print(f"(no old slave: git show {old_rev}:fmus/slave.py failed: {e.stderr.strip()})")
    steppers = {(kind, stub): [wrapper_stepper(m, cls, p, inputs, stub)[0] for _, cls, p, inputs in instances]
                for stub in (False, True) for kind, m in modules.items()}
    same = "old" not in modules or all(a() == b() for stub in (False, True)
                                       for a, b in zip(steppers["old", stub], steppers["lean", stub]))
    results = {f"{kind}, {'stub models (wrapper only)' if stub else 'models own I/O (old: dicts, lean: arrays)'}": []
               for kind, stub in steppers}
    for _ in range(repeats):
        for (kind, stub), steps in steppers.items():
            label = f"{kind}, {'stub models (wrapper only)' if stub else 'models own I/O (old: dicts, lean: arrays)'}"
            results[label].append(per_call_us(lambda: [s() for s in steps], 5000))
    return results, same


# --- 3. first call in a fresh process ---------------------------------------

FRESH = r'''
import json, sys, time
t0 = time.perf_counter()
import numba
t1 = time.perf_counter()
sys.modules["ginscal"] = None
sys.path.insert(0, sys.argv[1])
from ginscal_fmu.components.models import warm as kernels
t2 = time.perf_counter()
hits = kernels.warm()
t3 = time.perf_counter()
print(json.dumps({"numba_import": t1 - t0, "package_import": t2 - t1, "first_call": t3 - t2, "hits": hits}))
'''


def fresh_process_costs(repeats: int) -> dict[str, list[float]]:
    from ginscal.fmus.build import ensure_built

    fmu = ensure_built(["TrueModel"])["TrueModel"]
    results = {"numba import": [], "bundled package import": [], "first kernel call": []}
    for _ in range(repeats):
        with tempfile.TemporaryDirectory(prefix="ginscal-fresh-") as tmp, zipfile.ZipFile(fmu) as z:
            z.extractall(tmp, [m for m in z.namelist() if m.startswith("resources/ginscal_fmu/")])
            done = subprocess.run([sys.executable, "-c", FRESH, str(Path(tmp) / "resources")],
                                  capture_output=True, text=True, check=True)
        r = json.loads(done.stdout)
        if not all(n >= 1 for n in r["hits"].values()):
            print(f"warning: a kernel was compiled in the fresh process, not loaded: {r['hits']}")
        results["numba import"].append(1e3 * r["numba_import"])
        results["bundled package import"].append(1e3 * r["package_import"])
        results["first kernel call"].append(1e3 * r["first_call"])
    return results


# --- 4. whole steps through fmpy, old and lean FMUs ---------------------------

WHOLE = r'''
import json, sys, time
from ginscal.orchestrator.cosim.master import Master
from ginscal.orchestrator.scenario import load_scenario
scenario = load_scenario(sys.argv[1])
scenario = scenario.with_time(stop=float(sys.argv[2]))
with Master(scenario, sys.argv[3]) as master:
    master.run(0)  # warm-up: the first calls of the kernels
    master.run(1)
    cpu = time.thread_time()
    master.run(2)
    cpu = time.thread_time() - cpu
print(json.dumps({"us_per_step": 1e6 * cpu / scenario.n_steps}))
'''


def build_fmu_set(folder: Path, slave_source: Path | None) -> Path:
    """The three FMUs built into ``folder`` (with ``slave_source`` as the bundled slave, if given),
    and the paper's scenario pointing at them → the scenario file."""
    import yaml

    from ginscal.fmus import build

    bundled = build._bundled_files
    if slave_source is not None:
        build._bundled_files = lambda name: {**bundled(name), f"{build.PACKAGE}/slave.py": slave_source}
    try:
        for name in build.select_models():
            build.build_fmu(name, folder)
    finally:
        build._bundled_files = bundled
    from ginscal.components import MODELS

    data = yaml.safe_load(PAPER.read_text(encoding="utf-8"))
    for spec in data["instances"].values():
        if MODELS[spec["model"]].kind == "cosim":  # a post-run analysis is no FMU
            spec["fmu"] = f"{spec.pop('model')}.fmu"
    scenario = folder / "paper_fmus.yaml"
    scenario.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return scenario


def whole_step_costs(repeats: int, stop: float) -> dict[str, list[float]]:
    """µs per step (thread CPU, master included) of one run through fmpy (lean FMUs) and on the direct
    backend alternately, each in a process of its own."""
    root = Path(tempfile.mkdtemp(prefix="ginscal-bench-fmus-"))
    # FMUs with the old slave no longer build valid model descriptions (it predates the
    # half-integer-power units of the noise parameters): the lean FMUs and the direct backend only
    scenarios = {"lean FMUs": build_fmu_set(root / "lean", None)}
    runs = {f"{name}, fmu backend": (scenario, "fmu") for name, scenario in scenarios.items()}
    runs["direct backend"] = (PAPER, "direct")
    results = {name: [] for name in runs}
    for _ in range(repeats):
        for name, (scenario, backend) in runs.items():
            done = subprocess.run([sys.executable, "-c", WHOLE, str(scenario), str(stop), backend],
                                  capture_output=True, text=True, check=True)
            results[name].append(json.loads(done.stdout.splitlines()[-1])["us_per_step"])
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--stop", type=float, default=1000.0, help="run length of the whole-step runs [s]")
    parser.add_argument("--old-slave", default=OLD_SLAVE_REV, metavar="REV",
                        help=f"git revision of the old fmus/slave.py (default {OLD_SLAVE_REV})")
    args = parser.parse_args(argv)
    from ginscal.components import compiled

    print(f"ginscal kernel benchmark, {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, nproc {os.cpu_count()}, "
          f"load average {' '.join(Path('/proc/loadavg').read_text().split()[:3])}")
    print(f"numba {compiled.numba.__version__ if compiled.AVAILABLE else compiled.UNAVAILABLE_REASON}, "
          f"numpy {np.__version__}; median [min, max] of {args.repeats} repeats, thread CPU time")
    print("\nPer-step cost, µs per 1 s step (paper's test):")
    for name, values in kernel_costs(args.repeats).items():
        print(f"  {name:55s} {summary(values)}")
    print("\nFMU slave wrapper, Python side, µs per communication step (models' do_step a no-op):")
    costs, same = wrapper_costs(args.repeats, args.old_slave)
    for name, values in costs.items():
        print(f"  {name:45s} {summary(values)}")
    print(f"  old and lean return the same outputs: {same}")
    print("\nFresh process, FMU package unpacked in a new folder, ms (wall):")
    for name, values in fresh_process_costs(max(3, args.repeats // 2)).items():
        print(f"  {name:45s} {summary(values)}")
    print(f"\nWhole communication step through fmpy (Master, paper scenario, {args.stop:g} s), "
          f"µs per step incl. the master:")
    for name, values in whole_step_costs(max(3, args.repeats // 2), args.stop).items():
        print(f"  {name:45s} {summary(values)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
