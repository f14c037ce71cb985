"""Sweeps and batches of scenario files (``ginscal mc A.yaml B.yaml ...``, a ``sweep:`` section).

Short scenarios (60 s), 2 runs per batch: a sweep's points draw the same
sensor errors for the same run index, a 3-file batch with a broken file
finishes the other two, says so in one line, exits 1 and resumes.
"""
import csv
from pathlib import Path

import numpy as np
import pytest
import yaml

from ginscal.orchestrator import cli
from ginscal.orchestrator.montecarlo.comparison import sweep_axis
from ginscal.orchestrator.montecarlo.runs import RUNS_DIR, read_run, scan_runs
from ginscal.orchestrator.scenario import ScenarioError
from ginscal.orchestrator.scenario.sweep import load_file_scenarios, sweep_points

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_east_1500.yaml"
SHORT = ["--set", "time.stop=60 s"]


def _file(tmp_path: Path, name: str, **changes) -> Path:
    data = yaml.safe_load(PAPER.read_text())
    data["time"]["stop"] = "60 s"
    data.update(changes)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_product_and_zip_make_the_points_in_order():
    points = sweep_points({"sweep": {"product": {"a.x": [1, 2], "b.y": ["3 s", "4 s", "5 s"]},
                                     "zip": {"c.u": [7, 8], "c.v": [9, 10]}}}, "f")
    assert len(points) == 2 * 3 * 2
    assert points[0].values == {"a.x": 1, "b.y": "3 s", "c.u": 7, "c.v": 9}
    assert points[1].values == {"a.x": 1, "b.y": "3 s", "c.u": 8, "c.v": 10}
    assert points[-1].values == {"a.x": 2, "b.y": "5 s", "c.u": 8, "c.v": 10}
    assert [p.label for p in points[:2]] == ["point-000", "point-001"]
    with pytest.raises(ScenarioError, match=r"f: sweep\.zip: the lists must have one length"):
        sweep_points({"sweep": {"zip": {"a": [1, 2], "b": [1]}}}, "f")


def test_every_point_draws_the_same_sensor_errors_for_the_same_run_index(tmp_path):
    path = _file(tmp_path, "s", sweep={"product": {"parameters.v0_east": ["-250 ft/s", "-6000 ft/s"],
                                                   "gins.gyro_random_walk": ["0 deg/sqrt(h)", "0.001 deg/sqrt(h)"]},
                                       "zip": {"time.stop": ["60 s", "120 s"]}})
    try:
        file = load_file_scenarios(path)
    except ScenarioError as error:  # a unit the table does not know: say which
        pytest.fail(str(error))
    assert len(file.scenarios) == 8
    stops = {s.stop for s in file.scenarios}
    v0 = {s.instances["truth"].parameters["v0_east"] for s in file.scenarios}
    assert stops == {60.0, 120.0} and len(v0) == 2  # the points differ ...
    for k in (0, 1, 5):
        draws = [s.drawn(k) for s in file.scenarios]
        assert all(d == draws[0] for d in draws)  # ... and draw alike
    assert len({s.drawn(0)["gins", "gyro_bias_x"] for s in file.scenarios[:1]} |
               {file.scenarios[0].drawn(1)["gins", "gyro_bias_x"]}) == 2  # the runs differ


def test_a_sweep_batch_writes_each_point_the_table_and_figures(tmp_path, capsys):
    out = tmp_path / "out"
    status = cli.main(["mc", str(PAPER), *SHORT, "--set", "sweep.product.parameters.v0_east=[-250 ft/s, -6000 ft/s]",
                       "--runs", "2", "--workers", "0", "--backend", "direct", "--no-figures", "-o", str(out)])
    printed = capsys.readouterr()
    assert status == 0, printed.err
    # the progress labels show each point's values; each point's verdict lines as one batch prints them
    assert "[1/2] point-000 (v0_east=-250 ft/s): 2 runs -> " in printed.err
    assert "[2/2] point-001 (v0_east=-6000 ft/s): 2 runs finished" in printed.err
    lines = printed.out.splitlines()
    for label in ("point-000 (v0_east=-250 ft/s)", "point-001 (v0_east=-6000 ft/s)"):
        at = lines.index(next(line for line in lines if line.startswith(f"{label}: 2 of 2 runs finished in ")))
        verdicts = lines[at + 1:at + 5]
        assert [v.split(" (")[0].strip() for v in verdicts] == ["case1", "case2", "case3", "batch"], lines
        assert all(v.startswith("  ") and "full NEES" in v and "valid uncertainty" in v for v in verdicts)
    first, second = out / "point-000", out / "point-001"
    for k in (0, 1):  # the run files of both points hold the same drawn sensor errors
        a = read_run(first / RUNS_DIR / f"run-{k:05d}.parquet").drawn
        b = read_run(second / RUNS_DIR / f"run-{k:05d}.parquet").drawn
        assert a == b
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert {r["label"] for r in rows} == {"point-000", "point-001"}
    assert {r["parameters.v0_east"] for r in rows} == {"-250 ft/s", "-6000 ft/s"}
    summary = {(r["instance"], r["parameter"]): r for r in csv.DictReader(open(first / "summary.csv"))}
    for r in rows:
        if r["label"] == "point-000" and r["parameter"] != "all":  # "all": the full NEES, no RMS
            assert float(r["rms_over_prior"]) == float(summary[r["instance"], r["parameter"]]["rms_over_prior"])
    assert {p.name for p in out.glob("sweep_*.png")} == {f"sweep_{e}.png" for e in ("case1", "case2", "case3", "batch")}
    assert "| point-001 | -6000 ft/s |" in (out / "sweep.md").read_text()


def test_sweep_axis_is_logarithmic_where_the_values_span_decades():
    x, unit, log = sweep_axis(["-250 ft/s", "-1000 ft/s", "-6000 ft/s"])
    assert unit == "ft/s" and log and np.array_equal(x, [-250.0, -1000.0, -6000.0])
    assert sweep_axis(["0 deg", "35 deg", "70 deg"])[2] is False  # a zero: linear
    assert sweep_axis(["300 s", "600 s"])[2] is False              # a factor 2: linear
    x, unit, log = sweep_axis([[{"time": "0 s"}], [{"time": "1 s"}]])
    assert unit == "point" and list(x) == [0.0, 1.0]


def test_three_files_one_broken_the_others_complete_one_line_exit_1_and_resume(tmp_path, capsys):
    good_a, good_b = _file(tmp_path, "a"), _file(tmp_path, "b", parameters={
        **yaml.safe_load(PAPER.read_text())["parameters"], "v0_east": "-500 ft/s"})
    broken = _file(tmp_path, "c")
    broken.write_text(broken.read_text().replace("-1500 ft/s", "-1500 furlongs"))
    out = tmp_path / "out"
    argv = ["mc", str(good_a), str(good_b), str(broken), "--runs", "2", "--workers", "2", "--no-figures",
            "-o", str(out)]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("ginscal: error:")]
    assert len(errors) == 1 and errors[0].startswith("ginscal: error: c: ") and "furlongs" in errors[0]
    for name in ("a", "b"):
        assert sorted(scan_runs(out / name / RUNS_DIR).finished) == [0, 1]
        assert (out / name / "summary.csv").is_file()
    assert not (out / "c").exists()
    rows = list(csv.DictReader(open(out / "comparison.csv")))
    # 2 files × 4 estimators (case1-3, batch) × (11 parameters + the full-NEES row "all")
    assert {r["label"] for r in rows} == {"a", "b"} and len(rows) == 2 * 4 * 12
    assert "- c: " in (out / "comparison.md").read_text() and (out / "comparison.png").is_file()

    kept = {p: p.stat().st_mtime_ns for name in ("a", "b") for p in (out / name / RUNS_DIR).iterdir()}
    broken.write_text(broken.read_text().replace("-1500 furlongs", "-1500 ft/s"))
    resume = argv[:argv.index("--workers")] + argv[argv.index("--workers") + 2:] + ["--workers", "0", "--resume"]
    assert cli.main(resume) == 0
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # the finished batches ran nothing again
    assert sorted(scan_runs(out / "c" / RUNS_DIR).finished) == [0, 1]
    rows = list(csv.DictReader(open(out / "comparison.csv")))
    assert {r["label"] for r in rows} == {"a", "b", "c"}


def test_run_with_several_files_runs_each_once(tmp_path, capsys):
    a, b = _file(tmp_path, "a"), _file(tmp_path, "b")
    out = tmp_path / "out"
    assert cli.main(["run", str(a), str(b), "--backend", "direct", "-o", str(out)]) == 0
    assert (out / "a" / "summary.json").is_file() and (out / "b" / "summary.json").is_file()


def test_two_files_of_one_stem_are_refused(tmp_path, capsys):
    (tmp_path / "x").mkdir()
    a, b = _file(tmp_path, "a"), _file(tmp_path / "x", "a")
    assert cli.main(["mc", str(a), str(b), "--runs", "1", "-o", str(tmp_path / "o")]) == 2
    assert "two scenario files are named 'a'" in capsys.readouterr().err


def _drawn(monkeypatch):
    """The figures comparison.py draws, kept open for their axes (closed by the test)."""
    from ginscal.orchestrator.montecarlo import comparison

    figures = []
    real = comparison._plt()

    class Kept:
        def __getattr__(self, name):
            return getattr(real, name)

        def close(self, fig):
            figures.append(fig)

    monkeypatch.setattr(comparison, "_plt", lambda: Kept())
    return figures


def _rows(labels, values=None):
    from ginscal.orchestrator.montecarlo.comparison import ComparisonRow

    nan = float("nan")
    return [ComparisonRow(label, {"p.v": v} if values else {}, "case1", "CalibrationFilter", parameter, 2,
                          nan if parameter == "all" else 0.5, nan if parameter == "all" else 0.6, nan,
                          1.0, "yes")
            for label, v in zip(labels, values or labels) for parameter in ("bias_x", "bias_y", "all")]


def test_the_figures_have_no_column_or_legend_entry_for_the_full_nees_row(tmp_path, monkeypatch):
    """"all" (the full NEES) has no RMS: no empty bar group in comparison.png, no line-less legend entry."""
    import matplotlib.pyplot as plt

    from ginscal.orchestrator.montecarlo.comparison import comparison_figure, sweep_figures

    figures = _drawn(monkeypatch)
    comparison_figure(tmp_path / "comparison.png", _rows(["a", "b"]))
    sweep_figures(tmp_path, _rows(["point-000", "point-001"], ["1 s", "2 s"]), ["p.v"])
    comparison, sweep = figures
    assert [t.get_text() for t in comparison.axes[0].get_xticklabels()] == ["bias_x", "bias_y"]
    assert [t.get_text() for t in sweep.axes[0].get_legend().get_texts()] == ["bias_x", "bias_y"]
    for fig in figures:
        plt.close(fig)
