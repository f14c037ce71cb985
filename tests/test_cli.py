"""The ``ginscal`` command end to end, in child processes (``python -m ginscal``)."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ginscal.components import MODELS
from ginscal.orchestrator.results import RESOLVED, SIGNALS, SUMMARY, read_signals

ROOT = Path(__file__).resolve().parent.parent
TRUE_MODEL = ROOT / "scenarios" / "paper_true_model.yaml"


def ginscal(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ginscal", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_run_writes_the_three_files(built_fmus, tmp_path):
    out = tmp_path / "tmp"
    child = ginscal("run", TRUE_MODEL, "-o", out)
    assert child.returncode == 0, child.stderr
    assert "Traceback" not in child.stderr
    assert f"to {out}/" in child.stdout and "wall time" in child.stdout
    signals = read_signals(out / SIGNALS)
    declared = [f"{i}.{v.name}" for i, m in (("truth", "TrueModel"), ("gins", "GinsPlatform"))
                for v in MODELS[m].of_causality("output")]
    assert signals.columns == tuple(declared)
    assert signals.units == tuple(v.unit for m in ("TrueModel", "GinsPlatform")
                                  for v in MODELS[m].of_causality("output"))
    assert signals.values.shape == (5001, len(declared)) and np.array_equal(signals.time, np.arange(5001.0))
    assert np.isfinite(signals.values).all()
    summary = json.loads((out / SUMMARY).read_text())
    assert (summary["scenario"], summary["backend"], summary["status"], summary["steps"]) == \
        ("paper_true_model", "fmu", "ok", 5000)
    assert summary["wall_time_s"] > 0
    resolved = yaml.safe_load((out / RESOLVED).read_text())
    assert resolved["instances"]["gins"]["parameters"]["v0_east"] == "-457.2 m/s"


@pytest.mark.parametrize("case, field", [
    ("unknown_key", "instances.gins.modle"),
    ("wrong_dimension", "parameters.v0_east"),
    ("bad_time", "time"),
])
def test_invalid_scenario_exits_2_with_one_line(case, field, tmp_path):
    data = yaml.safe_load(TRUE_MODEL.read_text())
    if case == "unknown_key":
        data["instances"]["gins"]["modle"] = "x"
    elif case == "wrong_dimension":
        data["parameters"]["v0_east"] = "-1500 ft"
    else:
        data["time"]["stop"] = "10.5 s"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    for command in ("run", "validate"):
        child = ginscal(command, bad, cwd=tmp_path)
        assert child.returncode == 2
        assert "Traceback" not in child.stderr
        lines = child.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"ginscal: error: {bad}: {field}: "), child.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("edit, field", [
    (lambda text: text.replace("latitude0: 36.4 deg", "latitude0: !!python/object/apply:os.system ['touch MARKER']"),
     "parameters.latitude0"),
    (lambda text: text.replace("  gins:\n", "  truth:\n    model: TrueModel\n  gins:\n"), "instances.truth"),
    (lambda text: text + "time: {start: 0 s\n", "line "),
])
def test_non_data_yaml_exits_2_with_one_line_and_runs_nothing(edit, field, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(edit(TRUE_MODEL.read_text()))
    for command in ("validate", "run"):
        child = ginscal(command, bad, cwd=tmp_path)
        assert child.returncode == 2 and "Traceback" not in child.stderr
        lines = child.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"ginscal: error: {bad}: {field}"), child.stderr
    assert not (tmp_path / "MARKER").exists() and not (tmp_path / "out").exists()


def test_warnings_are_one_line_each(tmp_path):
    """An FMU input left unconnected is allowed, and said."""
    import faulty_fmu

    fmu = faulty_fmu.build(tmp_path / "fmu")
    path = tmp_path / "fmu" / "loose.yaml"
    path.write_text(yaml.safe_dump({"name": "loose", "time": {"start": "0 s", "stop": "2 s", "step": "1 s"},
                                    "instances": {"f": {"fmu": fmu.name}}}))
    child = ginscal("validate", path)
    assert child.returncode == 0, child.stderr
    assert child.stderr.splitlines() == [f"ginscal: warning: {path}: instances.f: input u is not connected; "
                                         f"it keeps its start value 0.0"]


def test_validate_accepts_a_valid_file():
    child = ginscal("validate", TRUE_MODEL)
    assert child.returncode == 0 and "valid: paper_true_model, 2 instances" in child.stdout


def test_model_refusing_a_parameter_is_an_invalid_scenario(tmp_path):
    """The model's declared range, checked before the run, is one line naming the instance and the field."""
    data = yaml.safe_load(TRUE_MODEL.read_text())
    data["instances"]["gins"]["parameters"]["max_step"] = "0 s"  # the declaration (min > 0) refuses it
    bad = tmp_path / "refused.yaml"
    bad.write_text(yaml.safe_dump(data))
    for command in ("validate", "run"):
        child = ginscal(command, bad, "--backend", "direct", cwd=tmp_path) if command == "run" else \
            ginscal(command, bad, cwd=tmp_path)
        assert child.returncode == 2, child.stderr
        assert child.stderr.splitlines() == [
            f"ginscal: error: {bad}: instances.gins.parameters.max_step: '0 s' is out of range: max_step must "
            f"be > 0 s (GinsPlatform declares it)"]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("backend", ["fmu", "direct"])
def test_failed_run_exits_1_naming_instance_time_and_reason(backend, built_fmus, tmp_path):
    """A step the linear filters cannot discretize fails them at their first step: exit 1, one line each,
    files written and marked; they are estimators, so the others (GINS, truth, case 3, batch) run to the end
    (docs/guarantees.md)."""
    data = yaml.safe_load((ROOT / "scenarios" / "paper_east_1500.yaml").read_text())
    data["time"].update(step="300 s", stop="600 s")
    bad = tmp_path / "fails.yaml"
    bad.write_text(yaml.safe_dump(data))
    child = ginscal("run", bad, "-o", tmp_path / "out", "--backend", backend)
    assert child.returncode == 1, child.stderr
    assert "Traceback" not in child.stderr
    errors = [line for line in child.stderr.splitlines() if line.startswith("ginscal: error:")]
    assert len(errors) == 2
    for case, line in zip(("case1", "case2"), errors):
        assert line.startswith(f"ginscal: error: instance {case} failed at t = 0 s: ")
        assert "step 300 s is too long" in line
        assert line.endswith("; the other instances ran to the end (estimates.md, summary.json)")
    summary = json.loads((tmp_path / "out" / SUMMARY).read_text())
    assert summary["status"] == "partial: " + "; ".join(
        line.removeprefix("ginscal: error: ").removesuffix("; the other instances ran to the end "
                                                           "(estimates.md, summary.json)") for line in errors)
    assert summary["failure"] is None
    assert [(f["instance"], f["time_s"]) for f in summary["failed_instances"]] == [("case1", 0.0), ("case2", 0.0)]
    assert summary["rows"] == 3  # every row: the others ran on
    signals = read_signals(tmp_path / "out" / SIGNALS)
    assert np.isnan(signals.column("case1.est_gyro_bias_x")[1:]).all()
    assert np.isfinite(signals.column("case3.est_gyro_bias_x")).all()


def test_run_index_changes_the_draws(tmp_path):
    data = yaml.safe_load(TRUE_MODEL.read_text())
    data["time"]["stop"] = "10 s"
    data["random"] = {"seed": 1, "normal": {"gins.accel_bias_x": "100 ug"}, "seeds": ["gins.seed"]}
    path = tmp_path / "drawn.yaml"
    path.write_text(yaml.safe_dump(data))
    drawn = []
    for k in (0, 1, 0):
        child = ginscal("run", path, "-o", tmp_path / f"k{k}", "--backend", "direct", "--run-index", k)
        assert child.returncode == 0, child.stderr
        drawn.append(json.loads((tmp_path / f"k{k}" / SUMMARY).read_text())["drawn"])
    assert drawn[0] == drawn[2] != drawn[1]
    assert set(drawn[0]) == {"gins.accel_bias_x", "gins.seed"}


def test_usage_errors_exit_2_and_build_fmus_is_passed_through():
    child = ginscal("frobnicate")
    assert child.returncode == 2 and "Traceback" not in child.stderr
    child = ginscal("build-fmus", "--help")
    assert child.returncode == 0 and "ginscal build-fmus" in child.stdout


@pytest.mark.parametrize("stop", ["600s", "600 s", "10min", "1e1 min"])
def test_set_takes_a_quantity_with_or_without_the_space(stop):
    child = ginscal("validate", ROOT / "scenarios" / "paper_east_1500.yaml", "--set", f"time.stop={stop}")
    assert child.returncode == 0, child.stderr
    assert "600 steps of 1 s" in child.stdout


def test_set_with_an_unknown_unit_exits_2_with_one_line():
    child = ginscal("validate", ROOT / "scenarios" / "paper_east_1500.yaml", "--set", "time.stop=600sec")
    assert child.returncode == 2 and "Traceback" not in child.stderr
    assert child.stderr.splitlines() == [f"ginscal: error: {ROOT / 'scenarios' / 'paper_east_1500.yaml'}: "
                                         f"time.stop: unknown unit 'sec' in '600sec' (did you mean 'arcsec'?)"]


@pytest.mark.parametrize("every, seconds", [("5 s", 5.0), ("5s", 5.0), ("5", 5.0), ("2.5e1 s", 25.0),
                                            ("1 min", 60.0), ("1min", 60.0)])
def test_record_every_takes_a_duration_or_seconds(every, seconds):
    from ginscal.orchestrator.cli.main import build_parser  # the parser of the command, in this process
    args = build_parser().parse_args(["mc", "x.yaml", "--record-every", every])
    assert args.record_every == seconds and type(args.record_every) is float


@pytest.mark.parametrize("every, words", [("5 ft", "unit 'ft' converts to 'm'"),
                                          ("5 sec", "unknown unit 'sec'"), ("five", "is not '<number> [<unit>]'")])
def test_record_every_that_is_no_duration_is_a_usage_error(every, words):
    child = ginscal("mc", "x.yaml", "--record-every", every)
    assert child.returncode == 2 and "Traceback" not in child.stderr
    error, = child.stderr.splitlines()  # one line, not argparse's usage text (docs/guarantees.md)
    assert error.startswith("ginscal: error: mc: argument --record-every: ") and words in error
    assert error.endswith("(see ginscal mc --help)")
