"""The Jacobi master: FMU backend against direct backend, coupling timing, sinks, failures, files.

The FMU path is checked bit for bit against the direct path (the FMU layer
adds no arithmetic). The coupling semantics (docs/design.md §5) are checked with
a probe model that outputs its clock and the input value it saw during its
last step, as a built-in model (direct backend) and as a small FMU
(``fmu:`` instance, FMU backend). Runs that end in fmi2Fatal run in a child
process, so that a crash fails the test instead of pytest.
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ginscal.components import MODELS
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES
from ginscal.components.variables import Model, input_, output, parameter
from ginscal.orchestrator.cosim import Master, run_scenario
from ginscal.orchestrator.scenario.quantities import from_si
from ginscal.orchestrator.results import RESOLVED, SIGNALS, SUMMARY, read_signals
from ginscal.orchestrator.results.estimates import estimates
from ginscal.orchestrator.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
TABLE1 = {"gyro_bias_x": "0.01 deg/h", "gyro_bias_y": "0.01 deg/h", "gyro_bias_z": "0.1 deg/h",
          "mass_unbalance_ix": "0.2 deg/h/g", "mass_unbalance_sx": "0.2 deg/h/g",
          "mass_unbalance_iy": "0.2 deg/h/g", "mass_unbalance_sy": "0.2 deg/h/g",
          "accel_bias_x": "100 ug", "accel_bias_y": "100 ug", "accel_scale_x": "300 ppm", "accel_scale_y": "300 ppm"}


def true_model_scenario(stop=600.0):
    """``paper_true_model.yaml`` with Table 1 sensor errors drawn on the GINS, shortened."""
    data = yaml.safe_load((SCENARIOS / "paper_true_model.yaml").read_text())
    data["random"] = {"seed": 11, "normal": {f"gins.{k}": v for k, v in TABLE1.items()}, "seeds": ["gins.seed"]}
    return scenario_from_dict(data, source="paper_true_model+random").with_time(stop=stop)


def run_both(scenario, tmp_path, run_index=0):
    """Signals of the FMU and the direct backend, each written to and read back from its parquet."""
    signals = {}
    for backend in ("fmu", "direct"):
        result = run_scenario(scenario, backend, run_index, out_dir=tmp_path / backend)
        assert result.status == "ok", result.status
        signals[backend] = read_signals(tmp_path / backend / SIGNALS)
    return signals["fmu"], signals["direct"]


# --------------------------------------------------------------------------- FMU == direct

def test_fmu_and_direct_backends_are_bit_identical(built_fmus, tmp_path):
    scenario = true_model_scenario(600.0)
    fmu, direct = run_both(scenario, tmp_path, run_index=3)
    assert fmu.columns == direct.columns and fmu.units == direct.units
    assert np.array_equal(fmu.time, direct.time)
    assert np.array_equal(fmu.values, direct.values)  # bit for bit, not approximately
    assert fmu.values.shape == (601, len(fmu.columns))
    # the sensor errors are there: the GINS leaves the true model by more than its quantization
    drawn = scenario.drawn(3)
    assert all(drawn["gins", name] != 0.0 for name in SENSOR_ERROR_NAMES)
    dv = np.abs(fmu.column("gins.v_north") - fmu.column("truth.v_north"))
    assert dv.max() > 10 * scenario.instances["gins"].parameters["velocity_quantum"]


def test_backends_bit_identical_with_the_filters(built_fmus, tmp_path):
    scenario = load_scenario(SCENARIOS / "paper_east_1500.yaml").with_time(stop=300.0)
    fmu, direct = run_both(scenario, tmp_path)
    assert np.array_equal(fmu.values, direct.values, equal_nan=True)  # the batch's columns: NaN but the last row
    assert {c.split(".")[0] for c in fmu.columns} == {"gins", "truth", "case1", "case2", "case3", "batch"}


# --------------------------------------------------------------------------- Jacobi timing

PROBE_SCRIPT = '''
import sys, types
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

# pythonfmu 0.7.0 releases this namespace once per instantiation (docs/hosts.md): keep one
# reference per execution in a module that outlives the script's re-executions.
_refs = sys.modules.setdefault("_jacobi_probe_refs", types.ModuleType("_jacobi_probe_refs"))
_refs.__dict__.setdefault("namespaces", []).append(globals())


class JacobiProbe(Fmi2Slave):
    """Outputs its clock and the input it saw during its last step."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.clock0 = 0.0
        self.fail_at = -1.0
        self.warn_at = -1.0
        self.u = 7.5
        self.clock = 0.0
        self.seen = 0.0
        for name in ("clock0", "fail_at", "warn_at"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        for name in ("clock", "seen"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, initial="exact", start=0.0))

    def exit_initialization_mode(self):
        self.clock = self.clock0

    def do_step(self, t, h):
        if 0 <= self.fail_at <= t:
            raise RuntimeError(f"probe told to fail at {t}")
        if self.warn_at == t:
            self.log(f"probe warning at {t}", Fmi2Status.warning)
        self.seen = self.u
        self.clock = t + h
        return True
'''


class ProbeModel(Model):
    """The same probe as a built-in model (direct backend); like every built-in model's, its input must be fed."""

    name = "JacobiProbe"
    description = "clock and last seen input"
    variables = (parameter("clock0", "1", "clock at the start", 0.0),
                 parameter("fail_at", "1", "fail in the step from this time on", -1.0),
                 parameter("warn_at", "1", "unused here", -1.0),
                 input_("u", "1", "anything", 7.5),
                 output("clock", "1", "time of the outputs"), output("seen", "1", "u during the last step"))

    def __init__(self, parameters=None):
        self.p = self.with_defaults(parameters)
        self.inputs, self.clock, self.seen = {}, self.p["clock0"], 0.0

    def do_step(self, t, h):
        if 0 <= self.p["fail_at"] <= t:
            raise RuntimeError(f"probe told to fail at {t}")
        self.seen = self.inputs["u"]
        self.clock = t + h

    def outputs(self):
        return {"clock": self.clock, "seen": self.seen}


@pytest.fixture(scope="module")
def probe_fmu(tmp_path_factory):
    folder = tmp_path_factory.mktemp("probe")
    (folder / "JacobiProbe.py").write_text(PROBE_SCRIPT)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", "JacobiProbe.py", "-d", "."],
                   cwd=folder, check=True, capture_output=True)
    return folder / "JacobiProbe.fmu"


@pytest.fixture
def probe_model(monkeypatch):
    monkeypatch.setitem(MODELS, ProbeModel.name, ProbeModel)


def probe_scenario(kind, order=("a", "b"), fail_at=None, warn_at=None, stop=20.0, start=0.0):
    instances = {name: dict(kind) for name in order}
    if start:
        for name in order:
            instances[name]["parameters"] = {"clock0": start}
    if fail_at is not None:
        instances["a"]["parameters"] = {"fail_at": fail_at}
    if warn_at is not None:
        instances["a"]["parameters"] = {"warn_at": warn_at}
    return {"name": "probe", "time": {"start": f"{start} s", "stop": f"{stop} s", "step": "0.5 s"},
            "instances": instances, "connections": ["a.clock -> b.u", "b.clock -> a.u"]}


@pytest.mark.parametrize("backend", ["fmu", "direct"])
@pytest.mark.parametrize("order", [("a", "b"), ("b", "a")])
def test_input_during_a_step_is_the_source_output_at_its_start(backend, order, probe_fmu, probe_model):
    kind = {"fmu": probe_fmu.name} if backend == "fmu" else {"model": "JacobiProbe"}
    scenario = scenario_from_dict(probe_scenario(kind, order, start=100.0, stop=110.0), base_dir=probe_fmu.parent)
    result = run_scenario(scenario, backend)
    t = 100.0 + 0.5 * np.arange(21)  # computed, not accumulated
    assert np.array_equal(result.time, t)
    assert np.array_equal(result.column("a.clock"), t)  # row k holds the outputs at t_k
    assert np.array_equal(result.column("b.clock"), t)
    # during t_k -> t_k+1, b saw a's output at t_k, whichever instance comes first (Jacobi)
    assert np.array_equal(result.column("b.seen")[1:], t[:-1])
    assert np.array_equal(result.column("a.seen")[1:], t[:-1])


def test_fmu_warning_reaches_the_sinks(probe_fmu):
    scenario = scenario_from_dict(probe_scenario({"fmu": probe_fmu.name}, warn_at=3.0), base_dir=probe_fmu.parent)
    sink = RecordingSink()
    result = run_scenario(scenario, "fmu", sinks=[sink])
    assert result.ok
    warnings = [e for e in sink.events if e[1] == "warning"]
    assert warnings == [(3.5, "warning", "a: probe warning at 3.0")]


FAILURE_SCRIPT = '''
import json, sys
from ginscal.orchestrator.cosim import Master
from ginscal.orchestrator.scenario import scenario_from_dict
{setup}
scenario = scenario_from_dict(json.loads(sys.argv[1]), base_dir=sys.argv[3])
out = []
with Master(scenario, sys.argv[2]) as master:
    for _ in range(2):  # the second run reuses the instances, the failed one included
        r = master.run(0)
        out.append({{"status": r.status, "instance": r.failure.instance, "time": r.failure.time,
                    "rows": len(r.time), "clock": r.column("b.clock").tolist(),
                    "states": [getattr(i, "state", None) for i in master.instances]}})
print(json.dumps(out))
'''


@pytest.mark.parametrize("backend", ["fmu", "direct"])
def test_a_failing_instance_stops_the_run_and_is_reused_safely(backend, probe_fmu):
    kind = {"fmu": probe_fmu.name} if backend == "fmu" else {"model": "JacobiProbe"}
    setup = ("" if backend == "fmu" else
             f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
             "from test_master import ProbeModel\nfrom ginscal.components import MODELS\n"
             "MODELS['JacobiProbe'] = ProbeModel")
    data = probe_scenario(kind, fail_at=3.0)
    child = subprocess.run([sys.executable, "-c", FAILURE_SCRIPT.format(setup=setup), json.dumps(data), backend,
                            str(probe_fmu.parent)],
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == 0, child.stderr
    first, second = json.loads(child.stdout.strip().splitlines()[-1])
    assert first["instance"] == "a" and first["time"] == 3.0
    assert "probe told to fail at 3.0" in first["status"] and "\n" not in first["status"]
    assert first["status"].startswith("failed: instance a failed at t = 3 s: ")
    assert first["rows"] == 7 and first["clock"] == [0.5 * k for k in range(7)]  # rows up to t = 3 s
    if backend == "fmu":  # the fatal instance was never called again; the other was terminated
        assert first["states"] == ["fatal", "terminated"]
    assert second == first  # after the failure the master runs the same run again


# --------------------------------------------------------------------------- sinks, reuse, files

class RecordingSink:
    """Keeps everything the master tells it (copies: the blocks are views)."""

    def __init__(self):
        self.info, self.blocks, self.events, self.status = None, [], [], None

    def start(self, info):
        self.info = info

    def block(self, time, values):
        assert not values.flags.writeable
        self.blocks.append((time.copy(), values.copy()))

    def event(self, time, level, message):
        self.events.append((time, level, message))

    def finish(self, status):
        self.status = status


@pytest.mark.parametrize("backend", ["fmu", "direct"])
def test_sink_blocks_concatenate_to_the_recording(backend, built_fmus):
    scenario = true_model_scenario(250.0)
    sink = RecordingSink()
    result = run_scenario(scenario, backend, run_index=2, sinks=[sink], block_steps=100)
    assert [len(t) for t, _ in sink.blocks] == [100, 100, 51]
    assert np.array_equal(np.concatenate([t for t, _ in sink.blocks]), result.time)
    assert np.array_equal(np.concatenate([v for _, v in sink.blocks]), result.values)
    info = sink.info
    assert (info.scenario_name, info.run_index, info.t0, info.step, info.n_steps) == \
        (scenario.name, 2, 0.0, 1.0, 250)
    assert info.columns == result.columns and info.units == result.units
    assert info.instances == {"truth": "TrueModel", "gins": "GinsPlatform"}
    assert info.parameters["gins"]["accel_bias_x"] == scenario.drawn(2)["gins", "accel_bias_x"]
    assert [e[1] for e in sink.events] == ["info", "info"]  # start and end
    assert sink.events[0][0] == 0.0 and sink.events[-1][0] == 250.0
    assert sink.status == "ok"


@pytest.mark.parametrize("backend", ["fmu", "direct"])
def test_master_instances_are_reused_across_runs(backend, built_fmus):
    scenario = true_model_scenario(100.0)
    with Master(scenario, backend) as master:
        a, b, again = master.run(0), master.run(1), master.run(0)
    assert np.array_equal(a.values, again.values)
    assert not np.array_equal(a.values, b.values)
    fresh = run_scenario(scenario, backend, run_index=1)
    assert np.array_equal(fresh.values, b.values)


def test_result_files_read_back_and_the_resolved_scenario_repeats_the_run(tmp_path):
    scenario = true_model_scenario(120.0)
    result = run_scenario(scenario, "direct", run_index=4, out_dir=tmp_path / "a")
    signals = read_signals(tmp_path / "a" / SIGNALS)
    assert signals.columns == result.columns and signals.units == result.units
    assert signals.columns[:2] == ("truth.latitude", "truth.longitude")  # instance then declaration order
    assert np.array_equal(signals.values, result.values) and np.array_equal(signals.time, result.time)
    summary = json.loads((tmp_path / "a" / SUMMARY).read_text())
    assert (summary["backend"], summary["run_index"], summary["steps"], summary["status"]) == \
        ("direct", 4, 120, "ok")
    assert summary["final"]["gins.v_east"] == {"value": result.values[-1, result.columns.index("gins.v_east")],
                                               "unit": "m/s"}
    assert summary["drawn"]["gins.seed"] == {"value": scenario.drawn(4)["gins", "seed"], "unit": "1"}
    # the resolved file is a scenario: every parameter in SI, the draws included, same run
    resolved = load_scenario(tmp_path / "a" / RESOLVED)
    assert resolved.random is None and resolved.resolved_parameters(0) == result.parameters
    again = run_scenario(resolved, "direct", out_dir=tmp_path / "b")
    assert np.array_equal(again.values, result.values)
    assert "# drawn" in (tmp_path / "a" / RESOLVED).read_text()


def test_estimates_table_pairs_est_and_sigma_outputs_with_the_feeding_parameter(tmp_path):
    scenario = load_scenario(SCENARIOS / "paper_east_1500.yaml").with_time(stop=60.0)
    result = run_scenario(scenario, "direct", out_dir=tmp_path)
    rows = estimates(result)
    assert [(r.instance, r.parameter) for r in rows] == [
        (case, name) for case in ("case1", "case2", "case3", "batch") for name in SENSOR_ERROR_NAMES]
    drawn = scenario.drawn(0)
    for r in rows:
        declared = MODELS["GinsPlatform"].variables[[v.name for v in MODELS["GinsPlatform"].variables].index(
            r.parameter)]
        assert r.source == "gins" and r.unit == declared.display_unit
        assert r.true == from_si(drawn["gins", r.parameter], r.unit)
        assert r.estimate == from_si(result.column(f"{r.instance}.est_{r.parameter}")[-1], r.unit)
        assert r.sigma == from_si(result.column(f"{r.instance}.sigma_{r.parameter}")[-1], r.unit)
        assert r.error == pytest.approx(r.estimate - r.true, rel=1e-12, abs=1e-12 * abs(r.true))
    text = (tmp_path / "estimates.md").read_text()
    assert text.count("### case") == 3 and text.count("### batch") == 1 and "| gins.accel_bias_y | µg |" in text
    assert len((tmp_path / "estimates.csv").read_text().splitlines()) == 1 + len(rows)


# --------------------------------------------------------------------------- determinism

def bits(signals) -> np.ndarray:
    """The recorded values as their 64-bit patterns (NaN payloads and -0.0 included)."""
    return np.ascontiguousarray(signals.values).view(np.uint64)


def test_same_scenario_and_seed_give_bit_identical_signal_files(built_fmus, tmp_path):
    """Reruns (in other processes) give the same bytes; the two backends the same bits in every column.

    The files of the two backends differ only in the ``ginscal.backend`` entry
    of the schema metadata.
    """
    import hashlib

    import pyarrow.parquet as pq

    data = yaml.safe_load((SCENARIOS / "paper_east_1500.yaml").read_text())
    data["time"]["stop"] = "120 s"
    path = tmp_path / "paper.yaml"
    path.write_text(yaml.safe_dump(data))
    for name, backend in (("fmu_a", "fmu"), ("fmu_b", "fmu"), ("direct_a", "direct")):
        child = subprocess.run([sys.executable, "-m", "ginscal", "run", str(path), "-o", str(tmp_path / name),
                                "--backend", backend, "--run-index", "3"], capture_output=True, text=True, timeout=300)
        assert child.returncode == 0, child.stderr
    run_scenario(load_scenario(path), "direct", run_index=3, out_dir=tmp_path / "direct_b")  # this process
    digest = {name: hashlib.sha256((tmp_path / name / SIGNALS).read_bytes()).hexdigest()
              for name in ("fmu_a", "fmu_b", "direct_a", "direct_b")}
    assert digest["fmu_a"] == digest["fmu_b"] and digest["direct_a"] == digest["direct_b"]
    fmu, direct = (read_signals(tmp_path / name / SIGNALS) for name in ("fmu_a", "direct_a"))
    assert fmu.columns == direct.columns and fmu.values.shape == (121, len(fmu.columns))
    assert np.array_equal(bits(fmu), bits(direct)) and np.array_equal(fmu.time, direct.time)
    schemas = [pq.read_schema(tmp_path / name / SIGNALS) for name in ("fmu_a", "direct_a")]
    metadata = [dict(s.metadata) for s in schemas]
    assert [m.pop(b"ginscal.backend") for m in metadata] == [b"fmu", b"direct"]
    assert metadata[0] == metadata[1]
    assert schemas[0].remove_metadata() == schemas[1].remove_metadata()


@pytest.mark.parametrize("latitude", ["0 deg", "70 deg"])
def test_every_estimator_runs_the_paper_test_through_a_level_crossing_far_from_36_deg(latitude):
    """At 0° and 70° the δq0 variance of case 2 goes to −2e-25 by round-off near t = 2531 s (the tilt's
    first zero); that is not a filter failure (docs/design.md §4.5)."""
    scenario = load_scenario(ROOT / "scenarios" / "paper_east_1500.yaml",
                             sets=[f"parameters.latitude0={latitude}", "time.stop=2700 s"])
    result = run_scenario(scenario, "direct", run_index=0)
    assert result.ok, result.failure
    sigma = result.values[:, result.columns.index("case2.sigma_d_q0")]
    assert np.all(np.isfinite(sigma)) and np.all(sigma >= 0.0)
