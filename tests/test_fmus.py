"""The built FMUs in a real master (fmpy), against the direct component models.

Every FMU result is compared bit for bit with the same :class:`Model` run
directly: the FMU layer adds no arithmetic, so any difference is a bug in
the wrapping (value references, step semantics, state handling). Anything
that may end in fmi2Fatal, or must prove something about a fresh process,
runs in a child process so that a crash fails the test, not pytest.
"""
import functools
import json
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

import ginscal
from ginscal.components import MODELS
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from ginscal.components.units import DISPLAY_UNITS, FOOT, SI_UNITS, base_unit_exponents
from ginscal.fmus import build

H = 1.0  # communication step [s] (docs/design.md §5)
GINS_ERRORS = {name: (-1.0) ** i * getattr(TABLE1_SIGMA, name) for i, name in enumerate(SENSOR_ERROR_NAMES)}
"""1σ of Table 1 with alternating signs: every sensor error coefficient non-zero."""
PARAMETERS = {
    "GinsPlatform": ({**GINS_ERRORS, "seed": 7, "gyro_random_walk": 1e-6, "accel_random_walk": 1e-4},
                     {**{k: -v for k, v in GINS_ERRORS.items()}, "seed": 8, "v0_north": 50 * FOOT}),
    "TrueModel": ({"v0_north": 30 * FOOT}, {"v0_east": -1000 * FOOT}),
    "CalibrationFilter": ({"case": 3}, {"case": 1}),
}
"""Two different parameter sets per model (quantization on by default for the GINS; the first with sensor white noise)."""
SOURCES = {"gins": ("GinsPlatform", PARAMETERS["GinsPlatform"][0]), "ref": ("TrueModel", {})}
"""Input prefix → the model (and parameters) whose direct run feeds inputs ``<prefix>_<output>``."""


@pytest.fixture(params=list(build.SLAVE_SCRIPTS))
def name(request, built_fmus):
    assert request.param in built_fmus, f"{request.param} FMU was not built (see the build's warning)"
    return request.param


@pytest.fixture(scope="session")
def unzipped(built_fmus, tmp_path_factory):
    """Model identifier → (model description, extracted FMU folder)."""
    root = tmp_path_factory.mktemp("fmus")
    return {n: (read_model_description(str(p)), str(extract(str(p), str(root / n)))) for n, p in built_fmus.items()}


def start_inputs(name, k):
    """The declared start values of the inputs (what they hold when a master sets none)."""
    return {v.name: v.start for v in MODELS[name].of_causality("input")}


def inputs_at(name, k):
    """Inputs at communication point k as the Jacobi master sets them (docs/design.md §5).

    ``gins_x`` / ``ref_x`` are the output x at t = k h of the direct GINS /
    true-model run of :data:`SOURCES`; any other input keeps its start value.
    """
    values = start_inputs(name, k)
    for key in values:
        prefix, _, output = key.partition("_")
        if prefix in SOURCES:
            values[key] = source_outputs(prefix)[k][output]
    return values


@functools.cache
def source_outputs(prefix, n_steps=400):
    """Outputs (dicts) of the direct run feeding inputs ``<prefix>_…``, at t = 0 … n_steps h."""
    model = MODELS[SOURCES[prefix][0]](SOURCES[prefix][1])
    rows = [model.outputs()]
    for k in range(n_steps):
        model.do_step(k * H, H)
        rows.append(model.outputs())
    return rows


def direct_run(name, params, n_steps, inputs=inputs_at):
    """Outputs of the direct Model after construction and after each step, shape (n_steps + 1, n_outputs)."""
    model = MODELS[name](params)
    names = [v.name for v in MODELS[name].of_causality("output")]
    rows = [[model.outputs()[n] for n in names]]
    for k in range(n_steps):
        model.set_inputs(inputs(name, k))
        model.do_step(k * H, H)
        rows.append([model.outputs()[n] for n in names])
    return np.array(rows)


class Instance:
    """One FMU instance in fmpy's FMU2Slave, driven as a Jacobi master drives it."""

    def __init__(self, unzipped, name, instance_name, params):
        self.md, folder = unzipped[name]
        self.name = name
        self.var = {v.name: v for v in self.md.modelVariables}
        self.outputs = [v.valueReference for v in self.md.modelVariables if v.causality == "output"]
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=folder, modelIdentifier=name,
                             instanceName=instance_name)
        self.fmu.instantiate()
        self.initialize(params)

    def set(self, values):
        for key, value in values.items():
            v = self.var[key]
            (self.fmu.setInteger if v.type == "Integer" else self.fmu.setReal)([v.valueReference], [value])

    def initialize(self, params):
        self.fmu.setupExperiment(startTime=0.0)
        self.set(params)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def get(self):
        return self.fmu.getReal(self.outputs)

    def run(self, first, n_steps):
        """Outputs after each of the steps first → first + n_steps, shape (n_steps, n_outputs)."""
        rows = []
        for k in range(first, first + n_steps):
            self.set(inputs_at(self.name, k))
            self.fmu.doStep(k * H, H)
            rows.append(self.get())
        return np.array(rows)

    def free(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


CHILD = r'''
import json, os, sys
sys.modules["ginscal"] = None  # the FMUs must run without the installed ginscal
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
task = json.loads(sys.argv[1])

def instance(folder, instance_name, parameters, logging=False):
    md = read_model_description(folder)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=instance_name)
    fmu.instantiate(loggingOn=logging)
    fmu.setupExperiment(startTime=0.0)
    fmu.var = {v.name: v for v in md.modelVariables}
    set_values(fmu, parameters)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, [v.valueReference for v in md.modelVariables if v.causality == "output"]

def set_values(fmu, values):
    for key, value in values.items():
        v = fmu.var[key]
        (fmu.setInteger if v.type == "Integer" else fmu.setReal)([v.valueReference], [value])

if task["do"] == "instantiate":  # instantiate, step and free, many times in one process
    for i in range(task["n"]):
        fmu, outputs = instance(task["folder"], f"i{i}", {})
        fmu.doStep(0.0, 1.0)
        fmu.doStep(1.0, 1.0)
        fmu.getReal(outputs)
        fmu.terminate()
        fmu.freeInstance()
    print(json.dumps({"instances": task["n"]}))
elif task["do"] == "resume":  # a default instance continues from a serialized state
    fmu, outputs = instance(task["folder"], "resumed", {})
    with open(task["state"], "rb") as f:
        state = fmu.deSerializeFMUstate(f.read())
    fmu.setFMUstate(state)
    fmu.freeFMUstate(state)
    rows = []
    for k, inputs in enumerate(task["inputs"], start=task["first"]):
        set_values(fmu, inputs)
        fmu.doStep(k * 1.0, 1.0)
        rows.append(fmu.getReal(outputs))
    print(json.dumps({"outputs": rows}))
elif task["do"] == "fast io":  # a CalibrationFilter stepped on the given inputs, in order, every output read
    import gc
    fmu, outputs = instance(task["folder"], "probe", {})
    names = task["input_names"]
    vrs = [fmu.var[n].valueReference for n in names]
    rows = [fmu.getReal(outputs)]
    for k, inputs in enumerate(task["inputs"]):
        fmu.setReal(vrs, [inputs[n] for n in names])
        fmu.doStep(k * 1.0, 1.0)
        rows.append(fmu.getReal(outputs))
    slave, = [o for o in gc.get_objects() if type(o).__name__ == "CalibrationFilter" and o.instance_name == "probe"]
    print(json.dumps({"outputs": rows, "inputs": fmu.getReal(vrs), "fast_io": slave.fast_io}))
    os._exit(0)  # a plain pythonfmu binary corrupts the heap at exit (docs/hosts.md)
elif task["do"] == "fail":  # instantiate each (folder, parameters) with logging on until one fails
    try:
        for i, (folder, parameters) in enumerate(task["instances"]):
            instance(folder, f"i{i}", parameters, logging=True)
        print("no failure", flush=True)
    except Exception as e:
        print("raised", type(e).__name__, flush=True)
    os._exit(0)  # no clean-up calls into an instance that returned fmi2Fatal
'''


def child(task, timeout=120):
    """Run CHILD with ``task`` in a new Python process → its stdout (the test fails if it crashes)."""
    done = subprocess.run([sys.executable, "-c", CHILD, json.dumps(task)], capture_output=True,
                          text=True, timeout=timeout)
    assert done.returncode == 0, f"child process exited with {done.returncode}:\n{done.stderr[-3000:]}"
    return done.stdout


# --- model description ---------------------------------------------------

def test_fmu_validates(name, built_fmus):
    assert validate_fmu(str(built_fmus[name])) == []


def test_model_description_declares_the_model(name, unzipped):
    md, _ = unzipped[name]
    model = MODELS[name]
    assert (md.coSimulation.modelIdentifier, md.description) == (name, model.description)
    assert md.version == ginscal.__version__ and md.author == "ginscal"
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    de = md.defaultExperiment
    assert (float(de.startTime), float(de.stopTime), float(de.stepSize)) == (0.0, 5000.0, 1.0)
    t0 = MODELS[name]().outputs()
    sv = {v.name: v for v in md.modelVariables}
    assert list(sv) == [v.name for v in model.variables]  # value references in declaration order
    for v in model.variables:
        s = sv[v.name]
        assert (s.causality, s.type, s.description) == (v.causality, v.type, v.description)
        if v.causality == "output":
            assert (s.variability, s.initial) == ("continuous", "exact")
            assert float(s.start) == t0[v.name]  # the t = 0 values of the default parameters, exactly
        elif v.causality == "parameter":
            assert s.variability == "fixed"
            assert float(s.start) == v.start  # exact: 17 significant digits where needed
        if v.type == "Real":
            assert (s.unit, s.displayUnit) == (v.unit, None if v.display_unit == v.unit else v.display_unit)


def test_units_and_display_units_declared(name, unzipped):
    md, _ = unzipped[name]
    units = {u.name: u for u in md.unitDefinitions}
    assert set(units) == {v.unit for v in MODELS[name].variables if v.type == "Real"}
    for u in units.values():
        base = u.baseUnit
        if base_unit_exponents(u.name) is None:  # a half-integer power (rad/√s): FMI 2.0 exponents are integers
            assert base is None
        else:
            assert (base.m, base.s, base.rad, base.kg, base.A, base.K, base.mol, base.cd) == (*SI_UNITS[u.name], 0, 0, 0, 0, 0)
        for d in u.displayUnits:
            # FMI: display = factor * SI; the table: SI = factor_table * display (two roundings)
            assert DISPLAY_UNITS[d.name].si == u.name and d.offset == 0.0
            assert d.factor * DISPLAY_UNITS[d.name].factor == pytest.approx(1.0, rel=1e-15)
    for v in md.modelVariables:
        if v.displayUnit is not None:
            assert v.displayUnit in [d.name for d in units[v.unit].displayUnits]


def test_east_velocity_in_ft_per_s(unzipped):
    md, _ = unzipped["GinsPlatform"]
    v_east = next(v for v in md.modelVariables if v.name == "v_east")
    assert (v_east.unit, v_east.displayUnit) == ("m/s", "ft/s")
    ft_s = next(d for u in md.unitDefinitions if u.name == "m/s" for d in u.displayUnits if d.name == "ft/s")
    assert ft_s.factor == 1.0 / 0.3048


# --- stepping semantics ----------------------------------------------------

def test_simulate_fmu_gives_the_direct_run(name, built_fmus):
    stop = 1000 if name == "TrueModel" else 200
    params = PARAMETERS[name][0]
    result = simulate_fmu(str(built_fmus[name]), stop_time=stop, output_interval=H, start_values=params)
    expected = direct_run(name, params, stop, inputs=start_inputs)  # simulate_fmu sets no inputs
    assert np.array_equal(result["time"], np.arange(stop + 1) * H)
    for i, v in enumerate(MODELS[name].of_causality("output")):  # e.g. the TrueModel tilt at 1000 s
        assert np.array_equal(result[v.name], expected[:, i]), v.name


def test_outputs_at_t0_after_initialization_and_at_t_plus_h_after_each_step(name, unzipped):
    params = PARAMETERS[name][0]
    fmu = Instance(unzipped, name, "a", params)
    rows = np.vstack([fmu.get(), fmu.run(0, 300)])
    fmu.free()
    assert np.array_equal(rows, direct_run(name, params, 300))


def test_two_instances_in_one_process_are_independent(name, unzipped):
    pa, pb = PARAMETERS[name]
    a, b = Instance(unzipped, name, "a", pa), Instance(unzipped, name, "b", pb)
    rows_a, rows_b = [a.get()], [b.get()]
    for k in range(100):  # interleaved, as a master steps them
        rows_a.append(a.run(k, 1)[0])
        rows_b.append(b.run(k, 1)[0])
    a.free()
    b.free()
    assert np.array_equal(rows_a, direct_run(name, pa, 100))
    assert np.array_equal(rows_b, direct_run(name, pb, 100))
    assert not np.array_equal(rows_a, rows_b)


def test_200_instantiations_in_one_process(name, unzipped):
    out = child({"do": "instantiate", "folder": unzipped[name][1], "n": 200})
    assert json.loads(out) == {"instances": 200}


def test_reset_gives_a_fresh_run(name, unzipped):
    params = PARAMETERS[name][0]
    fmu = Instance(unzipped, name, "a", params)
    fmu.run(0, 50)
    fmu.fmu.reset()
    fmu.initialize(params)
    rows = np.vstack([fmu.get(), fmu.run(0, 100)])
    fmu.free()
    fresh = Instance(unzipped, name, "b", params)
    fresh_rows = np.vstack([fresh.get(), fresh.run(0, 100)])
    fresh.free()
    assert np.array_equal(rows, fresh_rows)
    assert np.array_equal(rows, direct_run(name, params, 100))


# --- FMU state ---------------------------------------------------------------

def test_fmu_state_get_set_and_serialize(name, unzipped, tmp_path):
    params = PARAMETERS[name][0]  # the GINS runs with quantization noise: its RNG state is in the FMU state
    fmu = Instance(unzipped, name, "a", params)
    fmu.run(0, 200)
    at_200 = fmu.get()
    state = fmu.fmu.getFMUstate()
    first = fmu.run(200, 200)
    fmu.fmu.setFMUstate(state)
    assert fmu.get() == at_200
    again = fmu.run(200, 200)
    (tmp_path / "state.bin").write_bytes(fmu.fmu.serializeFMUstate(state))
    fmu.fmu.freeFMUstate(state)
    fmu.free()
    assert np.array_equal(first, again)
    assert np.array_equal(first, direct_run(name, params, 400)[201:])
    # a new process, an instance with the default parameters: the state carries the parameters too
    out = child({"do": "resume", "folder": unzipped[name][1], "state": str(tmp_path / "state.bin"),
                 "first": 200, "inputs": [inputs_at(name, k) for k in range(200, 400)]})
    assert np.array_equal(json.loads(out)["outputs"], first)


# --- fast I/O through the loader (docs/hosts.md) ------------------------------

def live_slave(name, instance_name):
    """The Python slave behind an FMU instance of this process (pythonfmu runs it in this interpreter)."""
    import gc

    gc.collect()
    found = [o for o in gc.get_objects() if type(o).__name__ == name and o.instance_name == instance_name]
    assert len(found) == 1, f"{len(found)} live slaves named {instance_name!r}"
    return found[0]


def test_a_filter_after_another_fmu_whose_folder_is_gone_instantiates(built_fmus):
    """pythonfmu shares the bundled package between FMUs of a process: after a GINS run by fmpy's simulate_fmu,
    which deletes the folder it unpacked, a CalibrationFilter must find every module it needs loaded."""
    script = ("import sys; sys.modules['ginscal'] = None\n"  # the FMUs alone, as a host runs them
              "from fmpy import simulate_fmu\n"
              "for path in sys.argv[1:]:\n"
              "    print(len(simulate_fmu(path, stop_time=5.0, step_size=1.0, output_interval=1.0)))")
    fmus = [str(built_fmus[name]) for name in ("GinsPlatform", "CalibrationFilter")]
    done = subprocess.run([sys.executable, "-c", script, *fmus], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split() == ["6", "6"]


def test_the_loader_reads_outputs_and_writes_inputs_in_the_slave_arrays(unzipped):
    """Every output read in order (served by the loader), a read with a parameter in it (served by the
    slave), the inputs read back (served by the slave, written by the loader after the first step):
    all equal to the direct model, bit for bit; after fmi2Reset the new slave is attached too."""
    name = "CalibrationFilter"
    fmu = Instance(unzipped, name, "fast-io", {})
    slave = live_slave(name, "fast-io")
    assert slave.fast_io
    names = MODELS[name].input_names()
    input_vrs = [fmu.var[n].valueReference for n in names]
    parameter = fmu.var["prior_gyro_bias_x"]
    direct = direct_run(name, {}, 30)
    for k in range(30):
        values = [inputs_at(name, k)[n] for n in names]
        fmu.fmu.setReal(input_vrs, values)
        fmu.fmu.doStep(k * H, H)
        read = fmu.get()
        assert read == direct[k + 1].tolist() == slave._outputs.tolist()
        mixed = fmu.fmu.getReal([parameter.valueReference] + fmu.outputs[::-1])
        assert mixed == [float(parameter.start)] + read[::-1]
        assert fmu.fmu.getReal(input_vrs) == values == slave._inputs.tolist()
    del slave
    fmu.fmu.reset()
    assert live_slave(name, "fast-io").fast_io
    fmu.initialize({})
    assert np.array_equal(np.vstack([fmu.get(), fmu.run(0, 30)]), direct)
    fmu.free()


def test_without_the_loader_the_slave_serves_every_call_with_the_same_values(unzipped, tmp_path):
    """The same FMU with pythonfmu's own binary in the loader's place: not attached, the same outputs."""
    name = "CalibrationFilter"
    plain = tmp_path / name
    shutil.copytree(unzipped[name][1], plain)
    binaries = plain / "binaries" / "linux64"
    shutil.copyfile(binaries / f"{name}.pythonfmu.so", binaries / f"{name}.so")
    names = MODELS[name].input_names()
    inputs = [inputs_at(name, k) for k in range(30)]
    runs = {folder: json.loads(child({"do": "fast io", "folder": str(folder), "input_names": names,
                                      "inputs": inputs}))
            for folder in (unzipped[name][1], plain)}
    assert [run["fast_io"] for run in runs.values()] == [True, False]
    for run in runs.values():
        assert np.array_equal(run["outputs"], direct_run(name, {}, 30))
        assert run["inputs"] == [inputs[-1][n] for n in names]


# --- errors ------------------------------------------------------------------

def test_invalid_parameter_is_reported_through_the_fmi_logger(unzipped):
    out = child({"do": "fail", "instances": [[unzipped["TrueModel"][1], {"max_step": 0.0}]]})
    assert "raised FMICallException" in out
    assert "TrueModel exitInitializationMode: ValueError: invalid parameters: max_step must be > 0 s" in out


def test_fmus_of_other_sources_refuse_to_share_a_process(unzipped, tmp_path):
    other = tmp_path / "TrueModel"
    shutil.copytree(unzipped["TrueModel"][1], other)
    record = other / "resources" / "ginscal_build.json"
    record.write_text(json.dumps({**json.loads(record.read_text()), "bundle_hash": "0" * 64}))
    out = child({"do": "fail", "instances": [[unzipped["GinsPlatform"][1], {}], [str(other), {}]]})
    assert "raised" in out and "rebuild all FMUs with `ginscal build-fmus`" in out


# --- the build step ----------------------------------------------------------

def test_build_records_sources_and_bundles_the_package(built_fmus, tmp_path):
    path = built_fmus["TrueModel"]
    assert not build.is_stale("TrueModel")
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
    assert "resources/ginscal_fmu/components/models/platform.py" in names
    assert "resources/ginscal_fmu/slave.py" in names and "resources/ginscal_true_model.py" in names
    assert not any("__pycache__" in n or n.endswith(".pyc") for n in names)
    assert build.build_record(path)["source_hash"] == build.source_hash("TrueModel")
    # a copy elsewhere is up to date; one with another record, or none, is stale
    shutil.copy(path, tmp_path / "TrueModel.fmu")
    assert not build.is_stale("TrueModel", tmp_path)
    with zipfile.ZipFile(path) as z, zipfile.ZipFile(tmp_path / "TrueModel.fmu", "w") as copy:
        for item in z.infolist():
            record = item.filename == f"resources/{build.BUILD_INFO}"
            copy.writestr(item, json.dumps({"source_hash": "0" * 64}) if record else z.read(item))
    assert build.is_stale("TrueModel", tmp_path)
    assert build.is_stale("TrueModel", tmp_path / "missing")
    with pytest.raises(FileNotFoundError, match="ginscal build-fmus"):
        build.fmu_path("TrueModel", tmp_path / "missing")


def test_build_command(tmp_path, capsys):
    assert build.main(["-o", str(tmp_path), "TrueModel"]) == 0
    assert f"built {tmp_path / 'TrueModel.fmu'} (" in capsys.readouterr().out
    assert validate_fmu(str(tmp_path / "TrueModel.fmu")) == []
    assert not build.is_stale("TrueModel", tmp_path)
    assert build.main(["-o", str(tmp_path), "NoSuchModel"]) == 2  # a usage error
    assert "unknown FMU 'NoSuchModel'" in capsys.readouterr().err


def test_every_fmu_is_built_by_default_and_an_unknown_name_is_refused():
    assert build.select_models() == list(build.SLAVE_SCRIPTS) == [n for n, m in MODELS.items() if m.kind == "cosim"]
    assert build.select_models(["CalibrationFilter", "TrueModel"]) == ["TrueModel", "CalibrationFilter"]
    with pytest.raises(ValueError, match="unknown FMU 'NoSuchModel'"):
        build.select_models(["NoSuchModel"])