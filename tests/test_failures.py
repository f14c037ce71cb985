"""Runs that go wrong: failing FMUs, numerical divergence, interruption, result files.

The failing FMU is ``tests/faulty_fmu/Faulty.py`` (pythonfmu), built here; its
parameters choose how (``mode``) and when (``fail_at``) it fails, and it logs
every call it receives to a file in its resources folder, so the tests prove
which calls a failed instance got. Runs that can end in fmi2Fatal run in a
child process: a crash (pythonfmu can segfault when a fatal instance is
called again) fails the test instead of killing pytest.
"""
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

import faulty_fmu
from ginscal.components import MODELS
from ginscal.orchestrator.results import files as result_files
from ginscal.orchestrator.results import write_results as write_run_files
from ginscal.orchestrator.cosim import run_scenario
from ginscal.orchestrator.results import SIGNALS, SUMMARY, read_signals
from ginscal.orchestrator.scenario import ScenarioError, load_scenario, scenario_from_dict
from ginscal.orchestrator.scenario.quantities import format_quantity

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"


@pytest.fixture(scope="session")
def faulty(tmp_path_factory) -> Path:
    """The built faulty FMU."""
    return faulty_fmu.build(tmp_path_factory.getbasetemp() / "faulty_fmu")


def faulty_scenario(mode: str, fail_at: float = 2.0, stop: float = 5.0) -> dict:
    """TrueModel → ``victim`` (faulty) → ``bystander`` (another instance of the same FMU, healthy)."""
    return {
        "name": f"faulty_{mode}",
        "time": {"start": "0 s", "stop": f"{stop} s", "step": "1 s"},
        "instances": {
            "truth": {"model": "TrueModel"},
            "victim": {"fmu": "Faulty.fmu", "parameters": {"mode": faulty_fmu.MODES.index(mode),
                                                          "fail_at": f"{fail_at} s"}},
            "bystander": {"fmu": "Faulty.fmu"},
        },
        "connections": ["truth.v_east -> victim.u", "victim.y -> bystander.u"],
    }


CHILD = '''
import json, sys
from pathlib import Path
from ginscal.orchestrator.cosim import Master
from ginscal.orchestrator.scenario import scenario_from_dict

class Events:
    def __init__(self): self.events = []
    def start(self, info): pass
    def block(self, time, values): pass
    def event(self, time, level, message): self.events.append([time, level, message])
    def finish(self, status): pass

scenario = scenario_from_dict(json.loads(sys.argv[1]), base_dir=sys.argv[2])
out, read = [], {}
with Master(scenario, "fmu") as master:
    logs = {i.name: Path(i.unzip_dir) / "resources" / f"calls-{i.name}.log"
            for i in master.instances if hasattr(i, "unzip_dir") and i.interface.fmu is not None}
    for _ in range(2):  # the second run reuses the instances, the failed one included
        sink = Events()
        r = master.run(0, [sink])
        calls = {}
        for name, log in logs.items():
            lines = log.read_text().splitlines() if log.is_file() else []
            calls[name], read[name] = lines[read.get(name, 0):], len(lines)
        out.append({"status": r.status, "ok": r.ok, "rows": len(r.time),
                    "failure": None if r.ok else [r.failure.instance, r.failure.time, r.failure.message],
                    "values": r.values.tolist(), "columns": list(r.columns),
                    "states": {i.name: getattr(i, "state", None) for i in master.instances},
                    "events": sink.events, "calls": calls})
print(json.dumps(out))
'''


def run_child(data: dict, folder: Path) -> list[dict]:
    """Two runs of ``data`` on one master, in a child process (which must exit cleanly)."""
    child = subprocess.run([sys.executable, "-c", CHILD, json.dumps(data), str(folder)],
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == 0, f"child process died ({child.returncode}): {child.stderr[-2000:]}"
    return json.loads(child.stdout.strip().splitlines()[-1])


def calls_named(lines: list[str]) -> list[str]:
    return [line.split()[0] for line in lines]


# (mode, fail_at, failure time [s], rows recorded, backend state, words of the FMU's message)
FAILURES = [
    ("step_discard", 2.0, 2.0, 3, "error", "fmi2DoStep returned discard: Faulty refuses the step from t = 2.0 s"),
    ("step_raise", 2.0, 2.0, 3, "fatal", "fmi2DoStep returned fatal: "),
    ("init_raise", 0.0, 0.0, 0, "fatal", "fmi2ExitInitializationMode returned fatal: "),
    ("get_raise", 2.0, 1.0, 2, "fatal", "fmi2GetReal returned fatal: "),
    ("set_raise", 2.0, 2.0, 3, "fatal", "fmi2SetReal returned fatal: "),
    ("terminate_raise", 2.0, 5.0, 6, "fatal", "fmi2Terminate returned fatal: "),
]
FAILING_CALL = {"step_discard": "do_step", "step_raise": "do_step", "init_raise": "exit_initialization_mode",
                "get_raise": "get_real", "set_raise": "set_real", "terminate_raise": "terminate"}


@pytest.mark.parametrize("mode, fail_at, time, rows, state, words", FAILURES, ids=[f[0] for f in FAILURES])
def test_failing_fmu_stops_the_run_and_is_never_called_after_a_fatal_error(
        mode, fail_at, time, rows, state, words, faulty, built_fmus):
    first, second = run_child(faulty_scenario(mode, fail_at), faulty.parent)
    assert not first["ok"] and first["failure"][:2] == ["victim", time]
    message = first["failure"][2]
    assert message.startswith(words), message
    if state == "fatal":  # pythonfmu's log of the Python exception reaches the message
        assert f"Faulty told to fail in {FAILING_CALL[mode]} at t = " in message
    assert first["status"] == f"failed: instance victim failed at t = {time:g} s: {message}"
    assert "\n" not in first["status"]
    assert first["rows"] == rows and np.isfinite(np.array(first["values"], dtype=float)).all()
    bystander = "instantiated" if mode == "init_raise" else "terminated"  # never initialized: never terminated
    assert first["states"] == {"truth": "terminated", "victim": state, "bystander": bystander}
    # the victim's last call is the one that failed: nothing after it in this run, not even terminate
    victim = calls_named(first["calls"]["victim"])
    assert victim[-1] == FAILING_CALL[mode], victim
    assert victim.count(FAILING_CALL[mode]) >= 1 and "terminate" not in victim[:-1]
    # the other instance of the same FMU ran to the failure and was terminated normally
    assert calls_named(first["calls"]["bystander"])[-1] == ("terminate" if bystander == "terminated" else "instantiate")
    # the next run: a failed instance is reset (discard) or replaced (fatal), never called as it was
    assert calls_named(second["calls"]["victim"])[0] == "instantiate"
    assert second["status"] == first["status"] and second["values"] == first["values"]


@pytest.fixture(scope="session")
def native(tmp_path_factory) -> Path:
    """The built C FMU that returns any fmi2Status (and aborts when called against FMI 2.0)."""
    return faulty_fmu.build_native(tmp_path_factory.getbasetemp() / "faulty_native")


def native_scenario(status: str) -> dict:
    data = faulty_scenario("none")
    data["instances"]["victim"] = {"fmu": "FaultyNative.fmu", "parameters": {
        "status": faulty_fmu.NATIVE_STATUS[status], "fail_at": "2 s"}}
    data["instances"]["bystander"] = {"fmu": "FaultyNative.fmu"}
    return data


@pytest.mark.parametrize("status, state", [("discard", "error"), ("error", "error"), ("fatal", "fatal")])
def test_fmi2_error_and_fatal_from_a_native_fmu(status, state, native, built_fmus):
    """fmi2Error itself (pythonfmu cannot return it); the FMU aborts the child if the master breaks FMI 2.0."""
    first, second = run_child(native_scenario(status), native.parent)
    assert first["failure"] == ["victim", 2.0, f"fmi2DoStep returned {status}: FaultyNative returns its status "
                                               f"from the step at t = 2 s"]
    assert first["rows"] == 3
    assert first["states"] == {"truth": "terminated", "victim": state, "bystander": "terminated"}
    assert second == first  # after fmi2Reset (error) or in a new instance (fatal)


def test_fmi2_warning_from_a_native_fmu_is_an_event(native, built_fmus):
    first, _ = run_child(native_scenario("warning"), native.parent)
    assert first["ok"] and first["rows"] == 6
    assert [e for e in first["events"] if e[1] == "warning"] == [
        event for t in (2.0, 3.0, 4.0) for event in ([t + 1.0, "warning", f"victim: FaultyNative warns at t = {t:g} s"],
                                                     [t + 1.0, "warning", "victim: fmi2DoStep returned warning"])]


def test_the_native_fmu_catches_a_host_that_calls_it_after_fmi2_fatal(native):
    """The check the tests above rely on is real: calling the instance after fmi2Fatal aborts."""
    script = f"""
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description({str(native)!r})
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract({str(native)!r}), modelIdentifier="FaultyNative",
                instanceName="misused")
fmu.instantiate()
fmu.setupExperiment(startTime=0.0)
fmu.setInteger([0], [4])
fmu.enterInitializationMode()
fmu.exitInitializationMode()
try:
    fmu.doStep(0.0, 1.0)
except Exception as error:
    print("doStep:", error.status)
fmu.terminate()
"""
    child = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert child.stdout.strip().splitlines()[-1] == "doStep: 4"
    assert child.returncode == -signal.SIGABRT
    assert "FaultyNative misused: fmi2Terminate called after the instance returned status 4" in child.stderr


def test_nan_output_ends_the_recording_before_it(faulty, built_fmus):
    """A NaN from an FMU is the failure (the bystander's NaN that follows is its consequence)."""
    first, second = run_child(faulty_scenario("nan_output"), faulty.parent)
    assert first["failure"] == ["victim", 1.0, "output y is not finite (nan) at t = 2 s (after the step from 1 s)"]
    assert first["rows"] == 2 and np.isfinite(first["values"]).all()
    assert first["states"] == {"truth": "terminated", "victim": "terminated", "bystander": "terminated"}
    assert second == first


def test_fmu_warnings_are_events_and_the_run_goes_on(faulty, built_fmus):
    first, _ = run_child(faulty_scenario("warning", fail_at=2.0, stop=5.0), faulty.parent)
    assert first["ok"] and first["rows"] == 6
    warnings = [e for e in first["events"] if e[1] == "warning"]
    assert warnings == [[t + 1.0, "warning", f"victim: Faulty warns at t = {t!r} s"] for t in (2.0, 3.0, 4.0)]


def test_declared_ranges_of_an_fmu_refuse_scenario_values(faulty):
    data = faulty_scenario("none")
    data["instances"]["victim"]["parameters"]["latitude0"] = "100 deg"  # the FMU declares [-pi/2, pi/2] rad
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, source="s.yaml", base_dir=faulty.parent)
    assert str(info.value) == ("s.yaml: instances.victim.parameters.latitude0: '100 deg' is out of range: latitude0 "
                               "must be in [-1.5707963267948966 rad, 1.5707963267948966 rad] (Faulty declares it)")
    data = faulty_scenario("none")
    data["instances"]["victim"]["parameters"]["mode"] = len(faulty_fmu.MODES)
    with pytest.raises(ScenarioError, match=rf"^s\.yaml: instances\.victim\.parameters\.mode: {len(faulty_fmu.MODES)} "
                                            rf"is out of range: mode must be in \[0, {len(faulty_fmu.MODES) - 1}\]"):
        scenario_from_dict(data, source="s.yaml", base_dir=faulty.parent)
    data["instances"]["victim"]["parameters"]["mode"] = len(faulty_fmu.MODES) - 1  # the bound itself is in range
    assert scenario_from_dict(data, base_dir=faulty.parent).instances["victim"].parameters["mode"] == 8


def test_a_drawn_value_outside_the_declared_range_fails_the_run_before_the_fmu_sees_it(faulty, built_fmus):
    data = faulty_scenario("none")
    data["random"] = {"seed": 1, "normal": {"victim.latitude0": "1000 deg"}}
    scenario = scenario_from_dict(data, base_dir=faulty.parent)
    drawn = scenario.drawn(0)["victim", "latitude0"]
    assert abs(drawn) > np.pi / 2  # seeded: this draw is out of range
    first, _ = run_child(data, faulty.parent)
    assert first["failure"] == ["victim", 0.0, f"parameter latitude0 = {drawn!r} drawn for run 0 must be in "
                                "[-1.5707963267948966 rad, 1.5707963267948966 rad] (Faulty declares it)"]
    assert first["rows"] == 0 and calls_named(first["calls"]["victim"]) == ["instantiate"]  # no setupExperiment


def test_cli_failing_fmu_exits_1_with_one_line_and_marked_files(faulty, built_fmus, tmp_path):
    (tmp_path / "Faulty.fmu").write_bytes(faulty.read_bytes())
    path = tmp_path / "faulty.yaml"
    path.write_text(yaml.safe_dump(faulty_scenario("step_raise")))
    child = subprocess.run([sys.executable, "-m", "ginscal", "run", str(path), "-o", str(tmp_path / "out")],
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == 1, child.stderr
    assert "Traceback" not in child.stderr
    errors = [line for line in child.stderr.splitlines() if line.startswith("ginscal: error: ")]
    assert len(errors) == 1 and errors[0].startswith("ginscal: error: instance victim failed at t = 2 s: "
                                                     "fmi2DoStep returned fatal: ")
    summary = json.loads((tmp_path / "out" / SUMMARY).read_text())
    assert summary["status"] == "failed: " + errors[0].removeprefix("ginscal: error: ")
    assert summary["failure"]["instance"] == "victim" and summary["failure"]["time_s"] == 2.0
    signals = read_signals(tmp_path / "out" / SIGNALS)
    assert signals.time.tolist() == [0.0, 1.0, 2.0] and np.isfinite(signals.values).all()
    assert pq.read_schema(tmp_path / "out" / SIGNALS).metadata[b"ginscal.status"].decode() == summary["status"]


# --------------------------------------------------------------------------- numerical health

def absurd_paper(scale: float, stop: float) -> dict:
    """The paper's scenario with every Table 1 sigma times ``scale`` (the filters' prior stays Table 1)."""
    data = yaml.safe_load(PAPER.read_text())
    gins = {v.name: v for v in MODELS["GinsPlatform"].of_causality("parameter")}
    sigmas = load_scenario(PAPER).random.normal  # the filters' priors: Table 1
    for (_, name), sigma in sigmas:
        number, unit = format_quantity(sigma, gins[name].display_unit).split(" ", 1)
        data["random"]["normal"][f"gins.{name}"] = f"{float(number) * scale!r} {unit}"
    del data["random"]["normal"]["gins.*"]
    data["time"]["stop"] = f"{stop} s"
    return data


def check_failed_files(out: Path, instance: str, words: list[str]) -> dict:
    """The files of a failed run: status failed naming ``instance`` and ``words``, no NaN in the signals."""
    summary = json.loads((out / SUMMARY).read_text())
    failure = summary["failure"]
    assert summary["status"].startswith(f"failed: instance {instance} failed at t = {failure['time_s']:g} s: ")
    assert failure["instance"] == instance and all(w in failure["message"] for w in words), failure
    signals = read_signals(out / SIGNALS)
    assert np.isfinite(signals.values).all() and len(signals.time) == summary["rows"]
    assert signals.time[-1] <= failure["time_s"] + summary["step_s"]  # nothing recorded past the failure
    assert all(v["value"] is not None for v in summary["final"].values())  # the final row is finite too
    assert pq.read_schema(out / SIGNALS).metadata[b"ginscal.status"].decode() == summary["status"]
    return summary


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # numpy's overflow warnings on the way to the failure
@pytest.mark.parametrize("backend", ["direct", "fmu"])
def test_filter_divergence_fails_the_run_naming_case_time_and_quantity(backend, built_fmus, tmp_path):
    """Sensor errors 1e6 x Table 1: the case-3 filter's estimate goes bad; the run says so. Case 3 is an
    estimator (nothing reads it): it is marked failed, its outputs NaN from then, and the others run to
    the end (docs/guarantees.md).

    (At 1e4 x Table 1 the filters stay finite and positive semi-definite over
    5000 s, only grossly inconsistent: NIS ~ 1e6 ... 1e13 against a chi-square(4)
    99.9 % bound of 18.5. That is the filter's call, not the master's.)
    """
    scenario = scenario_from_dict(absurd_paper(1e6, 700.0), source="absurd")
    result = run_scenario(scenario, backend, out_dir=tmp_path)
    summary = json.loads((tmp_path / SUMMARY).read_text())
    assert result.ok and summary["failure"] is None and summary["rows"] == 701  # the others ran to the end
    failure, = summary["failed_instances"]
    t = failure["time_s"]
    assert failure["instance"] == "case3" and f"CalibrationFilter case 3 at t = {t:g} s" in failure["message"]
    assert summary["status"] == f"partial: instance case3 failed at t = {t:g} s: {failure['message']}"
    signals = read_signals(tmp_path / SIGNALS)
    own = np.array([c.startswith("case3.") for c in signals.columns])
    analysis = np.array([c.startswith("batch.") for c in signals.columns])  # NaN but in the last row, by design
    assert np.isfinite(signals.values[:, ~own & ~analysis]).all() and np.isfinite(signals.values[-1, analysis]).all()
    assert np.isfinite(signals.values[:int(t) + 1, own]).all() and np.isnan(signals.values[int(t) + 1:, own]).all()
    assert pq.read_schema(tmp_path / SIGNALS).metadata[b"ginscal.status"].decode() == summary["status"]


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_ins_overflow_is_caught_as_a_non_finite_output(built_fmus, tmp_path):
    """Sensor errors 1e8 x Table 1: the GINS itself overflows; the first non-finite output is the failure.

    Without the case-3 filter, whose nonlinear step from such estimates fails first (at t = 1 s).
    """
    data = absurd_paper(1e8, 300.0)
    del data["instances"]["case3"]
    for c in data["connections"]:
        c["to"] = [t for t in c["to"] if t != "case3"]
    scenario = scenario_from_dict(data, source="absurd")
    result = run_scenario(scenario, "direct", out_dir=tmp_path)
    assert not result.ok
    summary = check_failed_files(tmp_path, "gins", ["is not finite", "after the step from"])
    assert len(result.time) == summary["rows"] and np.isfinite(result.values).all()


# --------------------------------------------------------------------------- interruption, files

def test_ctrl_c_stops_at_a_communication_point_and_writes_marked_files(tmp_path):
    path = tmp_path / "long.yaml"
    data = yaml.safe_load((ROOT / "scenarios" / "paper_true_model.yaml").read_text())
    data["time"]["stop"] = "40000 s"  # the first progress line comes at 25 %, long before the end
    path.write_text(yaml.safe_dump(data))
    child = subprocess.Popen([sys.executable, "-m", "ginscal", "run", str(path), "-o", str(tmp_path / "out"),
                              "--backend", "direct"], stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        for line in child.stderr:  # the first progress line: the run is under way
            if "%" in line:
                break
        child.send_signal(signal.SIGINT)
        stdout, stderr = child.communicate(timeout=60)
    finally:
        child.kill()
    assert child.returncode == 130, stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1].startswith("ginscal: error: run stopped at t = ")
    assert stderr.strip().endswith(" s: stop requested")
    summary = json.loads((tmp_path / "out" / SUMMARY).read_text())
    assert summary["failure"]["instance"] is None and summary["failure"]["message"] == "stop requested"
    signals = read_signals(tmp_path / "out" / SIGNALS)
    assert 10000 <= signals.time[-1] < 40000
    assert signals.time[-1] == summary["failure"]["time_s"] and len(signals.time) == summary["rows"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "scenario.resolved.yaml", "signals.parquet", "summary.json"]  # no staging folder left


def short_true_model(stop: float):
    data = yaml.safe_load((ROOT / "scenarios" / "paper_true_model.yaml").read_text())
    data["time"]["stop"] = f"{stop} s"
    return scenario_from_dict(data, source="short")


def test_result_files_are_replaced_as_a_set(tmp_path, monkeypatch):
    out = tmp_path / "out"
    paper = run_scenario(load_scenario(PAPER).with_time(stop=5.0), "direct")
    write_run_files(paper, out)
    assert (out / "estimates.md").is_file()
    first = (out / SUMMARY).read_text()
    # a write that fails half-way leaves the previous set as it was, and no staging folder
    monkeypatch.setattr(result_files, "write_signals", lambda *a, **k: (_ for _ in ()).throw(OSError(28, "No space")))
    with pytest.raises(OSError):
        write_run_files(run_scenario(short_true_model(3.0), "direct"), out)
    assert (out / SUMMARY).read_text() == first
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["signals.parquet", "scenario.resolved.yaml", "summary.json", "estimates.csv", "estimates.md"])
    monkeypatch.undo()
    # another run into the same folder: only its own files remain (its run has no estimates)
    true_model = run_scenario(short_true_model(3.0), "direct")
    paths = write_run_files(true_model, out)
    assert sorted(p.name for p in out.iterdir()) == sorted(paths) == sorted(
        ["signals.parquet", "scenario.resolved.yaml", "summary.json"])
    assert json.loads((out / SUMMARY).read_text())["scenario"] == "paper_true_model"
    assert true_model.out_dir == out


def test_unwritable_output_folder_is_refused_before_the_run(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    child = subprocess.run([sys.executable, "-m", "ginscal", "run", str(ROOT / "scenarios" / "paper_true_model.yaml"),
                            "-o", str(blocker / "out"), "--backend", "direct"],
                           capture_output=True, text=True, timeout=60)
    assert child.returncode == 2
    assert child.stderr.splitlines() == [f"ginscal: error: cannot write {blocker / 'out'}: "
                                         f"{blocker} is not a folder"]


def test_internal_errors_are_one_line_unless_asked(tmp_path):
    """A bug (here: a sink that raises) is one line with exit 3; GINSCAL_TRACEBACK=1 shows the traceback."""
    script = ("import sys; from ginscal.orchestrator import cli; from ginscal.orchestrator.cosim import progress\n"
              "progress.ProgressSink.start = lambda self, info: 1 / 0\n"
              "sys.exit(cli.main(sys.argv[1:]))\n")
    args = [sys.executable, "-c", script, "run", str(ROOT / "scenarios" / "paper_true_model.yaml"),
            "-o", str(tmp_path / "out"), "--backend", "direct"]
    child = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert child.returncode == 3
    assert child.stderr.splitlines() == ["ginscal: error: internal error: ZeroDivisionError: division by zero "
                                         "(set GINSCAL_TRACEBACK=1 to see the traceback)"]
    child = subprocess.run(args, capture_output=True, text=True, timeout=60,
                           env={**os.environ, "GINSCAL_TRACEBACK": "1"})
    assert child.returncode == 1 and "Traceback (most recent call last)" in child.stderr
