"""``ginscal calibrate`` on records made with the project's own GINS, then altered (docs/design.md §4a).

A 1000 s paper test is run once (``ginscal run``, record backend); its GINS
signals are the good record. Each alteration is what goes wrong with a real
record — a sign, a unit label, the quantization mode, the site, a duplicate
column, the time grid — and must end in one line: exit 2 when the record is
refused before anything runs, exit 4 when its estimates do not fit the
scenario's model (the files still written, status misfit). At 1000 s the fit
test still discriminates: its 99.9 % interval of the normalized batch cost is
1 ± 3.3·√(0.8/4004) ≈ 1 ± 0.047; a bias of q/2 is 3 σ² per channel, of which
the sensor errors absorb part: a truncated record gives 2.6.
"""
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
STOP = 1000.0
NAMES = ("latitude", "longitude", "v_north", "v_east")
FT = 0.3048


def ginscal(*args):
    return subprocess.run([sys.executable, "-m", "ginscal", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """(scenario file, run folder, columns of the good record [SI]) of a 1000 s paper test."""
    tmp = tmp_path_factory.mktemp("fit")
    data = yaml.safe_load(PAPER.read_text())
    data["time"]["stop"] = f"{STOP:g} s"
    scenario = tmp / "paper_1000.yaml"
    scenario.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    out = tmp / "run"
    child = ginscal("run", scenario, "--backend", "record", "-o", out)
    assert child.returncode == 0, child.stderr
    from ginscal.orchestrator.results import read_signals

    signals = read_signals(out / "signals.parquet")
    columns = {"time [s]": signals.time, **{f"{n} [{'rad' if n in NAMES[:2] else 'm/s'}]":
                                            signals.column(f"gins.{n}") for n in NAMES}}
    return scenario, out, columns


def write_csv(path, columns):
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(list(columns))
        writer.writerows(zip(*(map(repr, np.asarray(c).tolist()) for c in columns.values())))
    return path


def _floor(values, q):
    return np.floor(values / q) * q


def alter(columns, what):
    c = {k: np.array(v, dtype=float) for k, v in columns.items()}
    qv, qp = 0.15 * FT, 2 * math.pi / 2 ** 32
    if what == "v_east sign flipped":
        c["v_east [m/s]"] = -c["v_east [m/s]"]
    elif what == "ft/s labelled m/s":
        c = {k.replace("[m/s]", "[m/s]"): (v / FT if "m/s" in k else v) for k, v in c.items()}
    elif what == "degrees labelled rad":
        c = {k: (np.degrees(v) if "[rad]" in k else v) for k, v in c.items()}
    elif what == "truncated instead of rounded":
        # the GINS output is x + u, u uniform over a quantum: a rounded x. Truncating x is rounding x − q/2.
        c["v_north [m/s]"] -= qv / 2
        c["v_east [m/s]"] -= qv / 2
        c["latitude [rad]"] -= qp / 2
        c["longitude [rad]"] -= qp / 2
    elif what == "latitude offset by 1 deg":
        c["latitude [rad]"] += math.radians(1.0)
    elif what == "duplicate column":
        c["gins.v_east [m/s]"] = c["v_east [m/s]"]
    elif what == "time grid shifted by 1 s":
        c["time [s]"] = c["time [s]"] + 1.0
    return c


CASES = [
    ("v_east sign flipped", 2, "column 'v_east' row 0"),
    ("ft/s labelled m/s", 2, "column 'v_east' row 0: horizontal speed"),
    ("degrees labelled rad", 2, "column 'latitude' row 0: latitude"),
    ("truncated instead of rounded", 4, "does not fit the scenario's model: normalized cost"),
    ("latitude offset by 1 deg", 2, "column 'latitude' row 0"),
    ("duplicate column", 2, "columns 'v_east', 'gins.v_east' all give 'v_east'"),
    ("time grid shifted by 1 s", 2, "time 1.0 s at row 0 is not the scenario's 0.0 s"),
]


@pytest.mark.parametrize("what, status, message", CASES, ids=[c[0] for c in CASES])
def test_an_altered_record_ends_in_one_line(good, tmp_path, what, status, message):
    scenario, _, columns = good
    record = write_csv(tmp_path / "record.csv", alter(columns, what))
    out = tmp_path / "out"
    child = ginscal("calibrate", scenario, "--gins", record, "--backend", "record", "-o", out)
    print(f"| {what} | {child.returncode} | {child.stderr.splitlines()[-1] if child.stderr else ''} |")
    assert child.returncode == status, child.stderr
    errors = [line for line in child.stderr.splitlines() if line.startswith("ginscal: error:")]
    assert len(errors) == 1 and message in errors[0], child.stderr
    if status == 2:  # refused before anything runs
        assert len(child.stderr.splitlines()) == 1 and not out.exists()
    else:  # the files are written, marked misfit
        assert errors[0].startswith(f"ginscal: error: {record} does not fit the scenario's model: normalized cost ")
        assert errors[0].endswith("likely causes, in order: the sign or unit of a column, the quantization mode, "
                                  "the noise levels, the site or the injection")
        summary = json.loads((out / "summary.json").read_text())
        assert summary["status"] == "misfit"
        assert {f["instance"]: f["verdict"] for f in summary["fit"]}["batch"] == "misfit"
        assert (out / "estimates.csv").is_file() and (out / "report.md").is_file()


def test_a_truncated_record_fits_once_the_scenario_says_floor(good, tmp_path):
    """The cure the misfit line names: the truncated record of the case above, calibrated with
    ``quantization_mode=floor``, fits, and its batch estimates are the good record's within 1e-3 σ.

    Truncating the dithered output x + u (u uniform over a quantum) is x + u − q/2: an error uniform
    over [−q, 0], of mean −q/2 and variance q²/12, the floor model the estimators then assume
    (docs/design.md §3). They subtract the known mean, so the measured differences are the good
    record's up to the round-off of subtracting and adding q/2 to values of ≈ 0.64 rad and ≈ 460 m/s
    (a few ulp: 1e-16 rad, 1e-13 m/s, against quanta of 1.5e-9 rad and 0.046 m/s); θ̂ moves by that
    fraction of a quantum's σ, far below the 1e-3 σ asserted."""
    scenario, run_out, columns = good
    record = write_csv(tmp_path / "record.csv", alter(columns, "truncated instead of rounded"))
    out = tmp_path / "out"
    child = ginscal("calibrate", scenario, "--gins", record, "--backend", "record", "-o", out,
                    "--set", "parameters.quantization_mode=floor")
    assert child.returncode == 0, child.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok"
    assert {f["instance"]: f["verdict"] for f in summary["fit"]}["batch"] == "fits"
    with open(run_out / "estimates.csv", newline="") as f:
        good_rows = {(r["instance"], r["parameter"]): r for r in csv.DictReader(f)}
    with open(out / "estimates.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["instance"] == "batch"]
    assert len(rows) == 11
    for r in rows:
        ref = good_rows[("batch", r["parameter"])]
        assert abs(float(r["estimate"]) - float(ref["estimate"])) < 1e-3 * float(ref["sigma"]), r["parameter"]


def test_a_good_record_fits_gives_the_run_s_estimates_without_invented_truth_and_a_report(good, tmp_path):
    scenario, run_out, columns = good
    record = write_csv(tmp_path / "record.csv", columns)
    out = tmp_path / "out"
    child = ginscal("calibrate", scenario, "--gins", record, "--backend", "record", "-o", out)
    assert child.returncode == 0, child.stderr
    with open(run_out / "estimates.csv", newline="") as f:
        expected = list(csv.DictReader(f))
    with open(out / "estimates.csv", newline="") as f:
        got = list(csv.DictReader(f))
    assert list(got[0]) == ["instance", "model", "parameter", "source", "unit", "time_s", "estimate", "sigma"]
    assert [(r["instance"], r["parameter"], r["estimate"], r["sigma"]) for r in got] == \
        [(r["instance"], r["parameter"], r["estimate"], r["sigma"]) for r in expected]  # bit for bit (repr)
    summary = json.loads((out / "summary.json").read_text())
    fits = {f["instance"]: f for f in summary["fit"]}
    assert summary["status"] == "ok" and fits["batch"]["verdict"] == "fits" and fits["case3"]["verdict"] == "fits"
    assert fits["batch"]["dof"] == 4 * 1001 and fits["case3"]["dof"] == 4 * 1000
    report = (out / "report.md").read_text()
    for name in ("report_corr_batch.png", "report_residuals_batch.png"):
        assert (out / name).is_file() and f"({name})" in report
    assert "Weakest directions" in report and "| estimator | statistic |" in report
    md = (out / "estimates.md").read_text()
    assert "| true |" not in md and "error/σ" not in md


def test_truth_file_gives_the_true_and_error_columns(good, tmp_path):
    scenario, run_out, columns = good
    summary = json.loads((run_out / "summary.json").read_text())
    drawn = {k.split(".", 1)[1]: v for k, v in summary["drawn"].items() if k.startswith("gins.") and "seed" not in k}
    truth = tmp_path / "truth.yaml"
    truth.write_text(yaml.safe_dump({n: f"{v['value'] / (math.pi / 180 / 3600)!r} deg/h" if v["unit"] == "rad/s"
                                     else f"{v['value']!r} {v['unit']}" for n, v in drawn.items()}))
    out = tmp_path / "out"
    child = ginscal("calibrate", scenario, "--gins", write_csv(tmp_path / "r.csv", columns), "--truth", truth,
                    "--backend", "record", "-o", out)
    assert child.returncode == 0, child.stderr
    with open(out / "estimates.csv", newline="") as f:
        got = {(r["instance"], r["parameter"]): r for r in csv.DictReader(f)}
    with open(run_out / "estimates.csv", newline="") as f:
        want = {(r["instance"], r["parameter"]): r for r in csv.DictReader(f)}
    for key, r in want.items():  # deg/h → rad/s round trip: an ulp or so
        assert math.isclose(float(got[key]["true"]), float(r["true"]), rel_tol=1e-12), key


def _mat4(path, matrices):
    """Write MAT v4 matrices as OMSimulator does: little endian, column-major, text as type 51 (uint8
    text), dataInfo as type 20 (int32), data as type 0 (double); header mopt, mrows, ncols, imagf, namlen."""
    import struct

    with open(path, "wb") as f:
        for name, (kind, matrix) in matrices.items():
            m = np.atleast_2d(matrix)
            if kind == "text":
                mopt, data = 51, np.array([[ord(c) for c in row] for row in m], dtype=np.uint8)
            else:
                mopt, data = {"int32": (20, m.astype("<i4")), "double": (0, m.astype("<f8"))}[kind]
            f.write(struct.pack("<5i", mopt, m.shape[0], m.shape[1], 0, len(name) + 1))
            f.write(name.encode() + b"\0")
            f.write(np.asfortranarray(data).tobytes(order="F"))
    return path


def _omsimulator_mat(path, time, named):
    """A result file of OMSimulator's layout (Dymola's binTrans): Aclass, name, description, dataInfo,
    data_1 (constants), data_2 (time series, time first; one column per time)."""
    names = ["time", *named]
    width = max(map(len, names))
    info = np.zeros((4, len(names)), dtype=np.int32)
    info[0, :], info[0, 0] = 2, 0
    info[1, :] = np.arange(1, len(names) + 1)
    aclass = ["Atrajectory", "1.1", "", "binTrans"]
    return _mat4(path, {
        "Aclass": ("text", np.array([list(a.ljust(11)) for a in aclass])),
        "name": ("text", np.array([list(n.ljust(width)) for n in names]).T),  # binTrans: one name per column
        "description": ("text", np.array([list(" ") for _ in names]).T),
        "dataInfo": ("int32", info),
        "data_1": ("double", np.zeros((2, 1))),
        "data_2": ("double", np.vstack([time, *named.values()])),
    })


@pytest.mark.parametrize("host", ["omsimulator csv", "ecos csv", "omsimulator mat"])
def test_a_record_written_by_another_host_for_the_exported_ssp_is_accepted(good, tmp_path, host):
    scenario, run_out, columns = good
    time = columns["time [s]"]
    values = [columns[k] for k in list(columns)[1:]]
    if host == "omsimulator csv":
        record = write_csv(tmp_path / "om_res.csv", {"time": time, **{f"model.root.gins.{n}": v
                                                                         for n, v in zip(NAMES, values)}})
    elif host == "ecos csv":
        record = write_csv(tmp_path / "ecos.csv", {"time": time, **{f"paper_east_1500.gins.{n}": v
                                                                      for n, v in zip(NAMES, values)}})
    else:
        record = _omsimulator_mat(tmp_path / "om_res.mat", time,
                                  {f"model.root.gins.{n}": v for n, v in zip(NAMES, values)})
    out = tmp_path / "out"
    child = ginscal("calibrate", scenario, "--gins", record, "--backend", "record", "-o", out)
    assert child.returncode == 0, child.stderr
    with open(run_out / "estimates.csv", newline="") as f:
        expected = [(r["instance"], r["estimate"]) for r in csv.DictReader(f)]
    with open(out / "estimates.csv", newline="") as f:
        assert [(r["instance"], r["estimate"]) for r in csv.DictReader(f)] == expected


def test_run_with_report_writes_it(good, tmp_path):
    scenario, _, _ = good
    out = tmp_path / "out"
    child = ginscal("run", scenario, "--backend", "record", "--report", "-o", out)
    assert child.returncode == 0, child.stderr
    assert (out / "report.md").is_file() and (out / "report_residuals_batch.png").is_file()
    assert "| true |" in (out / "estimates.md").read_text()  # a run knows its true values
