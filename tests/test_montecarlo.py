"""Monte Carlo batches: draws, run files, resume, Dask workers, crashes, interruption, determinism.

The paper's scenario shortened to 400 s (``mc_scenario``); the reference
batch is run once, in this process on the direct backend, and every other
batch — other batch sizes, worker counts, the FMU backend, crashed workers,
a batch killed and resumed — must give byte-identical run files and summary.
"""
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from distributed import WorkerPlugin
from scipy.stats import chi2

from ginscal.components.units import DISPLAY_UNITS
from ginscal.orchestrator import cli
from ginscal.orchestrator.scenario.draws import draw_parameters
from ginscal.orchestrator.montecarlo.identity import BatchError
from ginscal.orchestrator.montecarlo.runs import (decimation, read_run, remove_temporary_files, run_name,
                                                  scan_runs, write_atomically)
from ginscal.orchestrator.montecarlo.summary import SUMMARY_CSV, SUMMARY_MD
from ginscal.orchestrator.montecarlo import run_batch
from ginscal.orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
STOP = 400.0
RUNS = 12
CASES = ("case1", "case2", "case3")


def write_scenario(path: Path, stop: float = STOP, seed: int | None = None) -> Path:
    data = yaml.safe_load(PAPER.read_text())
    data["name"] = "mc_test"
    data["time"]["stop"] = f"{stop:g} s"
    if seed is not None:
        data["random"]["seed"] = seed
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def mc_scenario(tmp_path_factory) -> Path:
    return write_scenario(tmp_path_factory.mktemp("scenario") / "mc_test.yaml")


@pytest.fixture(scope="module")
def reference(mc_scenario, tmp_path_factory) -> Path:
    """RUNS runs, serial, in this process, direct backend: what every other batch must reproduce."""
    out = tmp_path_factory.mktemp("reference") / "batch"
    result = run_batch(load_scenario(mc_scenario), out, RUNS, workers=0, backend="direct", figures=False)
    assert result.finished == list(range(RUNS)) and not result.failed
    return out


def run_files(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "runs").iterdir())}


def assert_same_runs(out: Path, reference: Path, indices) -> None:
    ref = run_files(reference)
    mine = run_files(out)
    assert sorted(mine) == [run_name(k) for k in indices]
    for name in mine:
        assert mine[name] == ref[name], f"{name} differs from the reference batch"


def live_children(pid: int) -> set[int]:
    children = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        children |= {int(c) for c in (task / "children").read_text().split()}
    return children


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"
    except (FileNotFoundError, IndexError):
        return False


# --------------------------------------------------------------------------- draws and files

def test_drawn_sensor_errors_have_the_configured_sigma():
    """Over K runs, Σ (x/σ)² ~ χ²(K) for each drawn error; the mean is 0 within 3.3 σ/√K."""
    spec = load_scenario(PAPER).random
    k = 4000
    draws = [draw_parameters(spec, i) for i in range(k)]
    lower, upper = chi2.ppf([0.0005, 0.9995], k)  # 99.9 % two-sided, per parameter
    for key, sigma in spec.normal:
        x = np.array([d[key] for d in draws]) / sigma
        assert lower < np.sum(x ** 2) < upper, key
        assert abs(x.mean()) < 3.3 / np.sqrt(k), key
    seeds = [d[("gins", "seed")] for d in draws]
    assert len(set(seeds)) == k and min(seeds) >= 0


def test_decimation_keeps_every_interval_and_the_last_row():
    assert decimation(31, 1.0, 10.0).tolist() == [0, 10, 20, 30]
    assert decimation(35, 1.0, 10.0).tolist() == [0, 10, 20, 30, 34]
    assert decimation(11, 0.5, 1.0).tolist() == [0, 2, 4, 6, 8, 10]
    with pytest.raises(ValueError, match="whole number"):
        decimation(31, 1.0, 2.5)


def test_atomic_write_leaves_nothing_behind_when_the_writer_fails(tmp_path):
    def half_written(path):
        path.write_bytes(b"half a file")
        raise OSError("disk full")

    with pytest.raises(OSError):
        write_atomically(tmp_path / run_name(3), half_written)
    assert list(tmp_path.iterdir()) == []
    (tmp_path / f".{run_name(4)}.123.tmp").write_bytes(b"stray")
    (tmp_path / "notes.txt").write_text("not a run")
    assert scan_runs(tmp_path).finished == {}
    assert [p.name for p in remove_temporary_files(tmp_path)] == [f".{run_name(4)}.123.tmp"]
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_run_files_hold_the_decimated_signals_and_the_draws(reference, mc_scenario):
    scenario = load_scenario(mc_scenario)
    for k in (0, RUNS - 1):
        table = pq.read_table(reference / "runs" / run_name(k))
        meta = {key.decode(): value.decode() for key, value in table.schema.metadata.items()}
        assert table.column("time").to_numpy().tolist() == list(np.arange(0.0, STOP + 1, 10.0))
        assert int(meta["ginscal.run_index"]) == k and meta["ginscal.status"] == "ok"
        drawn = {key: v["value"] for key, v in json.loads(meta["ginscal.drawn"]).items()}
        assert drawn == {f"{i}.{p}": v for (i, p), v in draw_parameters(scenario.random, k).items()}
        assert table.num_columns == 1 + sum(len(s.interface.recorded_outputs)
                                            for s in scenario.instances.values())


def test_a_run_file_read_for_some_columns_gives_the_same_arrays_as_read_whole(reference, mc_scenario):
    scenario = load_scenario(mc_scenario)
    path = reference / "runs" / run_name(3)
    whole = read_run(path, scenario)
    some = [whole.columns[-1], whole.columns[0], whole.columns[7]]   # any order
    part = read_run(path, scenario, some)
    assert part.columns == tuple(some) and part.units == tuple(whole.units[whole.columns.index(c)] for c in some)
    assert np.array_equal(part.time, whole.time)
    for c in some:
        assert np.array_equal(part.column(c), whole.column(c), equal_nan=True)  # an analysis: NaN before the end
    assert part.drawn == whole.drawn and part.parameters == whole.parameters and part.run_index == 3
    with pytest.raises(KeyError, match="case1.est_nothing"):
        read_run(path, scenario, [some[0], "case1.est_nothing"])


# --------------------------------------------------------------------------- resume

def test_resume_reruns_exactly_the_deleted_runs(reference, mc_scenario, tmp_path):
    out = tmp_path / "batch"
    shutil.copytree(reference, out)
    for k in (2, 7):
        (out / "runs" / run_name(k)).unlink()
    kept = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    result = run_batch(load_scenario(mc_scenario), out, RUNS, workers=0, backend="direct", resume=True,
                       figures=False)
    assert result.ran == [2, 7]
    assert all((out / "runs" / name).stat().st_mtime_ns == t for name, t in kept.items())
    assert_same_runs(out, reference, range(RUNS))
    for name in (SUMMARY_CSV, SUMMARY_MD):
        assert (out / name).read_bytes() == (reference / name).read_bytes()


def test_resume_refuses_another_scenario_and_a_new_batch_refuses_an_old_folder(reference, mc_scenario, tmp_path,
                                                                               capsys):
    out = tmp_path / "batch"
    shutil.copytree(reference, out)
    other = write_scenario(tmp_path / "other.yaml", seed=7)
    assert cli.main(["mc", str(other), "--runs", "3", "-o", str(out), "--resume", "--backend", "direct"]) == 2
    err = capsys.readouterr().err.strip()
    assert "another scenario" in err and "batch.json" in err and len(err.splitlines()) == 1
    assert cli.main(["mc", str(other), "--runs", "3", "-o", str(out), "--backend", "direct"]) == 2
    assert "--resume" in capsys.readouterr().err
    with pytest.raises(BatchError, match="records every 10 s"):
        run_batch(load_scenario(mc_scenario), out, RUNS, workers=0, backend="direct", resume=True,
                  record_every=20.0)


# --------------------------------------------------------------------------- Dask

def test_draws_do_not_depend_on_batch_size_or_workers(reference, mc_scenario, tmp_path):
    """N = 3 on 1 worker and N = 10 on 2 workers give the reference's (serial) files for the same k."""
    scenario = load_scenario(mc_scenario)
    for runs, workers in ((3, 1), (10, 2)):
        out = tmp_path / f"n{runs}-w{workers}"
        result = run_batch(scenario, out, runs, workers=workers, backend="direct", figures=False)
        assert result.finished == list(range(runs))
        assert_same_runs(out, reference, range(runs))


def test_fmu_batch_on_a_local_cluster(built_fmus, reference, mc_scenario, tmp_path):
    """The FMU path on a 2-process cluster started here (--scheduler): the direct reference's bytes,
    and a summary equal to the one recomputed here from the run files."""
    from distributed import LocalCluster

    out = tmp_path / "fmu"
    runs = 4
    with LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as cluster:
        assert cli.main(["mc", str(mc_scenario), "--runs", str(runs), "--scheduler", cluster.scheduler_address,
                         "-o", str(out)]) == 0
    assert_same_runs(out, reference, range(runs))
    gins = load_scenario(mc_scenario).instances["gins"].interface
    with open(out / SUMMARY_CSV) as f:
        header, *rows = [line.rstrip("\n").split(",") for line in f]
    summary = {(r[0], r[2]): dict(zip(header, r)) for r in rows}
    full = {c: summary.pop((c, "all")) for c in (*CASES, "batch")}  # the full NEES rows (test_analyses)
    assert {c for c, _ in summary} == {*CASES, "batch"} and len(summary) == 44
    assert all(float(row["nees"]) > 0 for row in full.values())
    tables = [pq.read_table(out / "runs" / run_name(k)) for k in range(runs)]
    bounds = chi2.ppf([0.025, 0.975], runs) / runs
    for (case, parameter), row in summary.items():
        unit = gins.by_name[parameter].display_unit
        factor = DISPLAY_UNITS[unit].factor
        true = np.array([json.loads(t.schema.metadata[b"ginscal.drawn"])[f"gins.{parameter}"]["value"]
                         for t in tables])
        est = np.array([t.column(f"{case}.est_{parameter}").to_numpy()[-1] for t in tables])
        sigma = np.array([t.column(f"{case}.sigma_{parameter}").to_numpy()[-1] for t in tables])
        prior = load_scenario(mc_scenario).resolved_parameters()[case][f"prior_{parameter}"]
        error = (est - true) / factor
        expected = {"unit": unit, "runs": runs, "mean_error": error.mean(),
                    "rms_error": np.sqrt(np.mean(error ** 2)), "mean_sigma": sigma.mean() / factor,
                    "prior_sigma": prior / factor, "rms_over_prior": np.sqrt(np.mean(error ** 2)) * factor / prior,
                    "nees": np.mean((error * factor / sigma) ** 2),
                    "nees_lower_95": bounds[0], "nees_upper_95": bounds[1]}
        for name, value in expected.items():
            if isinstance(value, str):
                assert row[name] == value
            else:  # two ways of summing the same floats: a few ulp apart
                assert float(row[name]) == pytest.approx(value, rel=1e-12, abs=0), (case, parameter, name)


class KillHalfWay:
    """A master sink that sends this process ``signum`` once the run is half done."""

    def __init__(self, signum: int):
        self.signum = signum

    def start(self, info) -> None:
        self.middle = info.t0 + 0.5 * info.step * info.n_steps

    def block(self, time, values) -> None:
        if time[-1] >= self.middle:
            os.kill(os.getpid(), self.signum)

    def event(self, time, level, message) -> None:
        pass

    def finish(self, status) -> None:
        pass


class KillRun(WorkerPlugin):
    """A Dask worker plugin: the worker kills itself half-way through run ``run`` on its first ``times`` attempts.

    Attempts are counted with marker files in ``folder``, so they count across
    worker processes (Dask runs the plugin in every worker, restarted ones too).
    """

    def __init__(self, run: int, times: int, folder: Path, signum: int):
        self.run, self.times, self.folder, self.signum = run, times, folder, signum

    def setup(self, worker) -> None:
        from ginscal.orchestrator.cosim.master import Master

        plugin, original = self, Master.run

        def run(master, run_index=0, sinks=(), *args, **kwargs):
            return original(master, run_index, [*sinks, *plugin.sinks(run_index)], *args, **kwargs)

        Master.run = run

    def sinks(self, run_index: int) -> list:
        if run_index != self.run:
            return []
        for attempt in range(self.times):
            try:
                os.close(os.open(self.folder / f"kill-run-{run_index}-{attempt}", os.O_CREAT | os.O_EXCL))
            except FileExistsError:
                continue
            return [KillHalfWay(self.signum)]
        return []


def batch_with_crashes(mc_scenario, tmp_path, run: int, times: int, runs: int, retries: int,
                       signum: int = signal.SIGKILL):
    """A batch on a 2-worker cluster whose workers kill themselves in run ``run``; (result, folder, kill markers)."""
    from distributed import Client, LocalCluster

    markers = tmp_path / "markers"
    markers.mkdir()
    out = tmp_path / "batch"
    with LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        client.register_plugin(KillRun(run, times, markers, signum), name="kill-run")
        result = run_batch(load_scenario(mc_scenario), out, runs, scheduler=cluster.scheduler_address,
                           backend="direct", retries=retries, figures=False)
    return result, out, sorted(p.name for p in markers.iterdir())


def test_a_killed_worker_is_retried_and_the_batch_completes(reference, mc_scenario, tmp_path):
    """SIGKILL half-way through run 3 on its first attempt: Dask reschedules it; every file as the reference."""
    result, out, markers = batch_with_crashes(mc_scenario, tmp_path, 3, 1, runs=6, retries=2)
    assert markers == ["kill-run-3-0"]  # the worker did die once
    assert result.finished == list(range(6)) and not result.failed
    assert_same_runs(out, reference, range(6))


def test_a_run_whose_worker_always_crashes_is_recorded_failed(reference, mc_scenario, tmp_path):
    """A segfault on every attempt of run 1: R + 1 attempts, then run-00001.failed.json; the rest finish."""
    result, out, markers = batch_with_crashes(mc_scenario, tmp_path, 1, 99, runs=5, retries=1,
                                              signum=signal.SIGSEGV)
    assert markers == ["kill-run-1-0", "kill-run-1-1"]
    assert list(result.failed) == [1] and result.finished == [0, 2, 3, 4]
    failure = json.loads((out / "runs" / "run-00001.failed.json").read_text())
    assert failure["attempts"] == 2 and "died 2 times" in failure["message"]
    assert failure["drawn"]["gins.gyro_bias_x"]["value"] == \
        draw_parameters(load_scenario(mc_scenario).random, 1)[("gins", "gyro_bias_x")]
    files = run_files(out)
    assert all(files[run_name(k)] == run_files(reference)[run_name(k)] for k in (0, 2, 3, 4))
    assert "run 1: the worker process died" in (out / SUMMARY_MD).read_text()


def test_a_batch_killed_mid_way_resumes_to_the_uninterrupted_result(reference, mc_scenario, tmp_path):
    """`ginscal mc` SIGKILLed with some runs written; --resume ends with exactly the reference batch."""
    out = tmp_path / "batch"
    child = subprocess.Popen([sys.executable, "-m", "ginscal", "mc", str(mc_scenario), "--runs", str(RUNS),
                              "--workers", "2", "--backend", "direct", "-o", str(out)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(scan_runs(out / "runs").finished) < 2:
        assert child.poll() is None and time.monotonic() < deadline, child.stderr.read().decode()
        time.sleep(0.01)
    workers = live_children(child.pid)
    child.send_signal(signal.SIGKILL)
    child.wait()
    child.stderr.close()
    deadline = time.monotonic() + 30  # the worker processes notice their parent is gone and exit
    while any(alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(p) for p in workers), "worker processes outlived the killed batch"
    before = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir() if not p.name.startswith(".")}
    assert 2 <= len(before) < RUNS, "the batch was not interrupted mid-way"
    (out / "runs" / f".{run_name(RUNS - 1)}.99999.tmp").write_bytes(b"PAR1 half a parquet file")
    assert cli.main(["mc", str(mc_scenario), "--resume", "--workers", "0", "--backend", "direct",
                     "-o", str(out)]) == 0
    assert all((out / "runs" / name).stat().st_mtime_ns == t for name, t in before.items())
    assert_same_runs(out, reference, range(RUNS))  # none lost, none duplicated, no temporary left
    for name in (SUMMARY_CSV, SUMMARY_MD):
        assert (out / name).read_bytes() == (reference / name).read_bytes()


def test_a_co_simulation_that_cannot_be_set_up_stops_the_batch_at_once(mc_scenario, built_fmus, tmp_path):
    """An FMU-file instance on the direct backend: the master cannot be built; one clear error, no runs."""
    data = yaml.safe_load(mc_scenario.read_text())
    shutil.copy(built_fmus["TrueModel"], tmp_path / "TrueModel.fmu")
    data["instances"]["truth"] = {"fmu": "TrueModel.fmu"}
    scenario = tmp_path / "with_fmu.yaml"
    scenario.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(BatchError, match="cannot set up the co-simulation: ValueError: truth: the direct backend"):
        run_batch(load_scenario(scenario), tmp_path / "batch", 3, workers=0, backend="direct")
    assert scan_runs(tmp_path / "batch" / "runs").finished == {}


def test_rerun_recording_of_a_batch(mc_scenario, tmp_path):
    rrd = tmp_path / "mc.rrd"
    child = subprocess.run([sys.executable, "-m", "ginscal", "mc", str(mc_scenario), "--runs", "2", "--workers", "0",
                            "--backend", "direct", "-o", str(tmp_path / "batch"), "--rerun-save", str(rrd)],
                           capture_output=True, text=True, timeout=300)
    assert child.returncode == 0, child.stderr
    assert rrd.stat().st_size > 10_000


def test_rerun_recording_of_a_batch_run_in_process(mc_scenario, tmp_path):
    """`cli.main([...])` in this process takes the --rerun-* options of the argv it is given."""
    rrd = tmp_path / "mc.rrd"
    assert cli.main(["mc", str(mc_scenario), "--runs", "2", "--workers", "0", "--backend", "direct",
                     "-o", str(tmp_path / "batch"), "--rerun-save", str(rrd)]) == 0
    assert rrd.stat().st_size > 10_000
    from test_rerun import read_rrd, series
    recorded = read_rrd(rrd)  # the log-magnitude plots, with the summary's Cramér–Rao bound
    logs = {e.rsplit("/", 1)[1] for e in recorded if e.startswith("/mc_log/gyro_bias_x/")}
    assert "crb" in logs and len(logs) >= 2, logs
    _, bound = series(recorded, "/mc_log/gyro_bias_x/crb")
    assert np.all(np.isfinite(np.array(bound)))


def test_mc_prints_per_estimator_whether_its_sigma_is_usable(reference, mc_scenario, tmp_path, capsys):
    """The verdict lines are read back from summary.csv: one per estimator, with the numbers of its rows."""
    out = tmp_path / "again"
    assert cli.main(["mc", str(mc_scenario), "--runs", str(RUNS), "--workers", "0", "--backend", "direct",
                     "--no-figures", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    with open(out / SUMMARY_CSV) as f:
        rows = list(csv.DictReader(f))
    for instance in (*CASES, "batch"):
        line = next(l for l in printed.splitlines() if l.strip().startswith(f"{instance} ("))
        full = next(r for r in rows if r["instance"] == instance and r["parameter"] == "all")
        inside = sum(r["nees_consistent"] == "yes" for r in rows if r["instance"] == instance
                     and r["parameter"] != "all")
        assert f"{inside} of 11 inside" in line and f"full NEES {float(full['nees']):.3g} " in line
        assert line.endswith("its σ is a valid uncertainty") == (full["nees_consistent"] == "yes")
