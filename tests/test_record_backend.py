"""The record backend (``--backend record``): the same records as the stepped master, the gain-sequence reuse.

Tolerance: none. The record backend runs each instance over its whole record
through :meth:`~ginscal.components.variables.Model.simulate`, whose default
makes the direct backend's model calls, and the filter's cases 1–2 reuse
their gain sequence with the stepped filter's operations in its order
(compiled the same way): every column, analyses included, must equal the
direct backend's bit for bit, as the FMU and direct backends do
(tests/test_master.py).
"""
import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from ginscal.components.estimation import gain_sequence
from ginscal.components.models.calibration_filter import CalibrationFilterModel
from ginscal.components.variables import Model, SimulationFailure
from ginscal.orchestrator.cli import main as cli_main
from ginscal.orchestrator.cosim import Master, RecordMaster, make_master, run_scenario
from ginscal.orchestrator.cosim.records import MEMO_ENTRIES, column_runs, record_problem
from ginscal.orchestrator.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
STOP = 200.0


def same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal bit for bit, NaN where the other is NaN (the analyses' columns before the last row)."""
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


@pytest.fixture(scope="module")
def paper():
    return load_scenario(PAPER).with_time(stop=STOP)


@pytest.fixture(scope="module")
def recordings(paper):
    """Runs 0, 1, 2 of the shortened paper scenario on the direct backend and, in one master, the record one."""
    out = {}
    for backend in ("direct", "record"):
        with make_master(paper, backend) as master:
            out[backend] = [master.run(k) for k in range(3)]
            if backend == "record":
                out["kept"] = {name: len(kept) for name, kept in master._records.items()}
                out["truth"] = master._records["truth"][-1][2]
    return out


def test_record_backend_records_equal_the_direct_ones_bit_for_bit(recordings):
    for direct, whole in zip(recordings["direct"], recordings["record"]):
        assert direct.status == whole.status == "ok"
        assert whole.backend == "record" and whole.columns == direct.columns and whole.units == direct.units
        assert any(c.startswith("batch.") for c in whole.columns)  # the analysis `batch`: its columns compared too
        assert np.array_equal(whole.time, direct.time)
        assert same(whole.values, direct.values)
    assert not same(recordings["record"][0].values, recordings["record"][1].values)  # the draws differ


@pytest.mark.parametrize("slots, sources, runs", [
    ([0, 1, 2, 3, 4, 5], [0, 1, 2, 3, 13, 14], 2),      # consecutive inputs from two sources
    ([0, 1, 3, 4], [7, 8, 9, 10], 2),                  # a gap among the inputs
    ([2, 0, 1], [5, 6, 7], 2),                         # inputs out of order
    ([4], [9], 1), ([], [], 0),
])
def test_column_runs_copy_what_the_index_arrays_gather(slots, sources, runs):
    values = np.random.default_rng(1).standard_normal((50, 16))
    expected, got = np.full((50, 6), np.nan), np.full((50, 6), np.nan)
    expected[:, slots] = values[:, sources]
    found = column_runs(slots, sources)
    for input_columns, source_columns in found:
        got[:, input_columns] = values[:, source_columns]
    assert len(found) == runs and same(got, expected)


@pytest.mark.parametrize("gyro_bias_x, failure", [
    # a model exception of an estimator (case 3 at t = 1 s): it fails, the others run on until the GINS's
    # own output goes non-finite (docs/guarantees.md); case 2's failure on that NaN gives way to it
    ("1e5 rad/s", "failed: instance gins failed at t = 2 s: output latitude is not finite"),
    ("1e150 rad/s", "failed: instance gins failed at t = 0 s: output latitude is not finite"),  # a non-finite output
])
def test_a_failed_run_fails_as_on_the_direct_backend(gyro_bias_x, failure):
    data = yaml.safe_load(PAPER.read_text())
    data.pop("random")
    data["instances"]["gins"]["parameters"] = {"gyro_bias_x": gyro_bias_x}
    scenario = scenario_from_dict(data, source="absurd.yaml").with_time(stop=50.0)
    direct, whole = (run_scenario(scenario, backend) for backend in ("direct", "record"))
    assert whole.status == direct.status and whole.status.startswith(failure)
    assert whole.failure == direct.failure and whole.failures == direct.failures and whole.columns == direct.columns
    assert [(f.instance, f.time) for f in direct.failures] == ([("case3", 1.0)] if gyro_bias_x == "1e5 rad/s" else [])
    assert np.array_equal(whole.time, direct.time) and same(whole.values, direct.values)


def test_the_true_model_is_run_once_per_master_and_the_memo_is_bounded(recordings, paper):
    # the truth's parameters and (empty) inputs are those of every run: one record kept, reused
    assert recordings["kept"]["truth"] == 1
    assert all(n <= MEMO_ENTRIES for n in recordings["kept"].values())
    columns = [i for i, c in enumerate(recordings["record"][2].columns) if c.startswith("truth.")]
    assert np.array_equal(recordings["record"][2].values[:, columns], recordings["truth"])


def test_the_record_backend_refuses_a_cycle(paper):
    data = yaml.safe_load(PAPER.read_text())
    data["instances"] = {k: v for k, v in data["instances"].items() if k in ("truth", "case1", "case2")}
    data["connections"] = [
        {"from": "truth", "to": ["case1", "case2"], "variables": {
            **{v: f"ref_{v}" for v in ("latitude", "longitude", "v_north", "v_east", "q0", "q1", "q2", "q3",
                                      "f_x", "f_y", "f_z")}}},
        {"from": "truth", "to": ["case1", "case2"], "variables": {"longitude": "gins_longitude",
                                                                  "v_north": "gins_v_north",
                                                                  "v_east": "gins_v_east"}},
        {"from": "case1", "to": "case2", "variables": {"est_d_latitude": "gins_latitude"}},
        {"from": "case2", "to": "case1", "variables": {"est_d_latitude": "gins_latitude"}},
    ]
    data.pop("random")
    scenario = scenario_from_dict(data, source="cyclic.yaml")
    assert record_problem(scenario) == ("cyclic.yaml: the record backend runs feed-forward scenarios only; instances "
                                        "case1, case2 are connected in a cycle (or fed by one; use --backend direct)")
    with pytest.raises(ValueError, match="feed-forward"):
        RecordMaster(scenario, "record")
    with Master(scenario, "direct") as master:  # the stepped master runs it
        assert len(master.run(0).time) > 1


def run_cli(args) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        status = cli_main(args)
    return status, err.getvalue()


def test_the_cli_refuses_an_fmu_file_instance_in_one_line(built_fmus, tmp_path):
    data = yaml.safe_load(PAPER.read_text())
    data["instances"]["truth"] = {"fmu": str(built_fmus["TrueModel"])}
    path = tmp_path / "with_fmu.yaml"
    path.write_text(yaml.safe_dump(data))
    for command in (["run", str(path), "-o", str(tmp_path / "run")], ["mc", str(path), "--runs", "2", "-o",
                                                                      str(tmp_path / "mc")]):
        status, err = run_cli([*command, "--backend", "record"])
        assert status == 2
        assert err.count("\n") == 1 and "instances.truth.fmu: the record backend runs built-in models only" in err
    assert not (tmp_path / "run").exists() and not (tmp_path / "mc").exists()


def test_mc_on_the_record_backend_writes_the_run_files_and_summary_of_the_direct_backend(tmp_path):
    folders = {}
    for backend in ("direct", "record"):
        folders[backend] = tmp_path / backend
        status, err = run_cli(["mc", str(PAPER), "--set", f"time.stop={STOP:g} s", "--runs", "3", "--workers", "0",
                               "--no-figures", "--backend", backend, "-o", str(folders[backend])])
        assert status == 0, err
    assert json.loads((folders["record"] / "batch.json").read_text())["last_session"]["backend"] == "record"
    runs = sorted(p.name for p in (folders["direct"] / "runs").iterdir())
    assert runs == sorted(p.name for p in (folders["record"] / "runs").iterdir()) and len(runs) == 3
    for name in runs:
        direct, whole = (pq.read_table(folders[b] / "runs" / name) for b in ("direct", "record"))
        assert direct.column_names == whole.column_names
        assert same(np.column_stack([c.to_numpy() for c in whole.columns]),
                    np.column_stack([c.to_numpy() for c in direct.columns]))
    summaries = [(folders[b] / "summary.csv").read_text() for b in ("direct", "record")]
    assert summaries[0] == summaries[1] and summaries[0].count("\n") > 3


RENAMED = "ginscal: warning: --backend batch is now --backend record"
"""The one line ``--backend batch`` (the record backend's former name) prints."""


def test_the_former_name_batch_runs_the_record_backend_with_one_warning_line(tmp_path):
    """``ginscal run --backend batch`` still works for users' scripts: one warning line, then the files of
    ``--backend record`` byte for byte (summary.json: the same but its wall time), the backend written as
    "record"; ``ginscal mc --backend batch`` records "record" in batch.json."""
    errors, folders = {}, {}
    for name in ("batch", "record"):
        folders[name] = tmp_path / name
        status, errors[name] = run_cli(["run", str(PAPER), "--set", "time.stop=20 s", "--backend", name,
                                        "-o", str(folders[name])])
        assert status == 0, errors[name]
    assert [line for line in errors["batch"].splitlines() if "warning" in line] == [RENAMED]
    assert "warning" not in errors["record"]
    files = sorted(p.name for p in folders["record"].iterdir())
    assert files == sorted(p.name for p in folders["batch"].iterdir()) and "signals.parquet" in files
    for name in files:
        if name != "summary.json":
            assert (folders["batch"] / name).read_bytes() == (folders["record"] / name).read_bytes(), name
    summaries = [json.loads((folders[b] / "summary.json").read_text()) for b in ("batch", "record")]
    assert summaries[0]["backend"] == summaries[1]["backend"] == "record"
    assert {k for k in summaries[0] if summaries[0][k] != summaries[1][k]} <= {"wall_time_s"}
    status, err = run_cli(["mc", str(PAPER), "--set", "time.stop=20 s", "--runs", "1", "--workers", "0",
                           "--no-figures", "--backend", "batch", "-o", str(tmp_path / "mc")])
    assert status == 0, err
    assert [line for line in err.splitlines() if "warning" in line] == [RENAMED]
    assert json.loads((tmp_path / "mc" / "batch.json").read_text())["last_session"]["backend"] == "record"


def test_the_former_name_batch_from_python_is_the_record_backend_with_a_deprecation_warning(paper):
    with pytest.warns(DeprecationWarning, match="'batch' is now 'record'"):
        master = make_master(paper, "batch")
    with master:
        assert type(master) is RecordMaster and master.backend == "record"
    with pytest.raises(ValueError, match="unknown backend 'batch'"):  # the class itself takes the name now only
        RecordMaster(paper, "batch")


# --------------------------------------------------------------------------- the gain sequence


@pytest.fixture(scope="module")
def filter_inputs(recordings):
    """The inputs (steps, 23) of a filter in runs 0 and 1 (GINS of each run, the same truth)."""
    names = CalibrationFilterModel.input_names()
    out = []
    for rec in recordings["direct"][:2]:
        index = {c: i for i, c in enumerate(rec.columns)}
        u = np.tile([v.start for v in CalibrationFilterModel.of_causality("input")], (len(rec.time) - 1, 1))
        for j, name in enumerate(names):
            source, _, variable = name.partition("_")
            u[:, j] = rec.values[:-1, index[f"{'truth' if source == 'ref' else 'gins'}.{variable}"]]
        out.append(u)
    return out


def stepped(case: int, inputs: np.ndarray, h: float = 1.0, **parameters) -> np.ndarray:
    """The record of the filter stepped: the default :meth:`Model.simulate`, the direct backend's calls."""
    return Model.simulate(CalibrationFilterModel({"case": case, **parameters}), 0.0, h, len(inputs), inputs)


@pytest.fixture
def counted(monkeypatch):
    """The number of covariance-path steps computed (the kernel itself runs)."""
    calls = []
    kernel = gain_sequence.covariance_kernel

    def counting(*args):
        calls.append(1)
        return kernel(*args)

    monkeypatch.setattr(gain_sequence, "covariance_kernel", counting)
    return calls


@pytest.mark.parametrize("case", [1, 2])
def test_the_gain_sequence_is_reused_across_runs_and_recomputed_where_the_reference_differs(case, filter_inputs,
                                                                                            counted):
    first, second = filter_inputs
    steps = len(first)
    memo = {}
    assert same(CalibrationFilterModel({"case": case}).simulate(0.0, 1.0, steps, first, memo), stepped(case, first))
    assert len(counted) == steps
    sequence = memo[gain_sequence.SEQUENCE_KEY]
    # another run (other GINS data, same truth): no covariance step computed, the stepped filter's record
    assert same(CalibrationFilterModel({"case": case}).simulate(0.0, 1.0, steps, second, memo),
                stepped(case, second))
    assert len(counted) == steps and memo[gain_sequence.SEQUENCE_KEY] is sequence
    # one reference input perturbed at step 100: recomputed from the checkpoint before it, still equal
    perturbed = second.copy()
    k = 100
    perturbed[k, CalibrationFilterModel.input_names().index("ref_f_x")] += 1e-6
    record = CalibrationFilterModel({"case": case}).simulate(0.0, 1.0, steps, perturbed, memo)
    assert len(counted) == steps + steps - (k - k % gain_sequence.CHECKPOINT)
    assert same(record, stepped(case, perturbed))
    assert not same(record, stepped(case, second))
    # another step h: another sequence
    other = CalibrationFilterModel({"case": case}).simulate(0.0, 0.5, 50, second, memo)
    assert memo[gain_sequence.SEQUENCE_KEY] is not sequence
    assert same(other, Model.simulate(CalibrationFilterModel({"case": case}), 0.0, 0.5, 50, second))


def test_the_model_is_left_where_stepping_leaves_it(filter_inputs):
    inputs = filter_inputs[0]
    whole, step = CalibrationFilterModel({"case": 2}), CalibrationFilterModel({"case": 2})
    whole.simulate(0.0, 1.0, len(inputs), inputs, {})
    Model.simulate(step, 0.0, 1.0, len(inputs), inputs)
    assert np.array_equal(whole.x, step.x) and np.array_equal(whole.P, step.P) and whole.nis == step.nis
    whole.do_step(float(len(inputs)), 1.0)  # and continues as the stepped one
    step.do_step(float(len(inputs)), 1.0)
    assert np.array_equal(whole.output_array(), step.output_array())


def test_what_the_stepped_filter_refuses_fails_the_same_way(filter_inputs):
    names = CalibrationFilterModel.input_names()
    reference = filter_inputs[0].copy()
    reference[37, names.index("ref_v_east")] = np.nan  # the covariance path fails at step 37
    data = filter_inputs[0].copy()
    data[60:, names.index("gins_latitude")] = np.nan  # the sequence holds, the state update fails at step 60
    for inputs, step in ((reference, 37), (data, 60)):
        with pytest.raises(SimulationFailure) as whole:
            CalibrationFilterModel({"case": 1}).simulate(0.0, 1.0, len(inputs), inputs, {})
        with pytest.raises(SimulationFailure) as stepping:
            stepped(1, inputs)
        assert whole.value.step == step and whole.value.stage == "do_step"
        assert str(whole.value.error) == str(stepping.value.error) and "measurement" in str(whole.value.error)
        assert whole.value.step == stepping.value.step and same(whole.value.outputs, stepping.value.outputs)


def test_case_3_in_one_compiled_call_is_the_stepped_filter(filter_inputs):
    """Case 3's whole record (:func:`~ginscal.components.estimation.filters.filter_record`): the stepped record bit for
    bit, the filter left where stepping leaves it; a step that fails is raised as stepping raises it."""
    inputs = filter_inputs[0]
    whole, step = CalibrationFilterModel({"case": 3}), CalibrationFilterModel({"case": 3})
    assert same(whole.simulate(0.0, 1.0, len(inputs), inputs, {}), Model.simulate(step, 0.0, 1.0, len(inputs), inputs))
    assert whole.get_state() == step.get_state()
    whole.do_step(float(len(inputs)), 1.0)
    step.do_step(float(len(inputs)), 1.0)
    assert np.array_equal(whole.output_array(), step.output_array())
    broken = inputs.copy()
    broken[60:, CalibrationFilterModel.input_names().index("gins_latitude")] = np.nan
    with pytest.raises(SimulationFailure) as whole:
        CalibrationFilterModel({"case": 3}).simulate(0.0, 1.0, len(broken), broken, {})
    with pytest.raises(SimulationFailure) as stepping:
        stepped(3, broken)
    assert whole.value.step == stepping.value.step == 60 and str(whole.value.error) == str(stepping.value.error)
    assert same(whole.value.outputs, stepping.value.outputs)


def test_a_5000_step_sequence_takes_tens_of_megabytes():
    from ginscal.components.models.platform import TrueModelModel

    steps = 5000
    ref = TrueModelModel().simulate(0.0, 1.0, steps, np.empty((steps, 0)))
    model = CalibrationFilterModel({"case": 2})
    names = model.input_names()
    inputs = np.tile(model._u, (steps, 1))
    for j, name in enumerate(names):
        if name.startswith("ref_"):
            inputs[:, j] = ref[:-1, TrueModelModel.output_names().index(name[4:])]
    memo = {}
    model.simulate(0.0, 1.0, steps, inputs, memo)
    sequence = memo[gain_sequence.SEQUENCE_KEY]
    assert sequence.length == steps
    size = sum(a.nbytes for a in vars(sequence).values() if isinstance(a, np.ndarray))
    assert 1e6 < size < 30e6, size
