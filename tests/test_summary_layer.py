"""The batch layer around a Monte Carlo summary: the same files however the work is placed.

A batch's summary may take the runs of its session from what the batch kept
as it wrote their files, their full NEES and the Cramér–Rao curves computed
while the runs went on, and draw its figures in other processes
(orchestrator/montecarlo/drawing.py). Each of these must give the files the
serial path gives from the run files alone, byte for byte.
"""
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from ginscal.orchestrator.montecarlo import run_batch
from ginscal.orchestrator.montecarlo.curves import HeldRuns, curve_columns, load_curves
from ginscal.orchestrator.montecarlo.drawing import figure_pool
from ginscal.orchestrator.montecarlo.nees import full_nees, per_run_nees
from ginscal.orchestrator.montecarlo.runs import RUNS_DIR, as_read_back, read_run, run_name, write_run
from ginscal.orchestrator.montecarlo.summary import write_summary
from ginscal.orchestrator.montecarlo.worker import BatchJob, run_one
from ginscal.orchestrator.scenario import load_scenario

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_east_1500.yaml"
RUNS = 4


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    data = yaml.safe_load(PAPER.read_text())
    data["name"], data["time"]["stop"] = "layer_test", "300 s"
    path = tmp_path_factory.mktemp("scenario") / "layer_test.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return load_scenario(path)


@pytest.fixture(scope="module")
def batch(scenario, tmp_path_factory) -> Path:
    """A batch as `ginscal mc` writes it: runs kept, NEES and CRB ahead, figures in drawing processes."""
    out = tmp_path_factory.mktemp("batch") / "batch"
    result = run_batch(scenario, out, RUNS, workers=0, backend="direct", figures=True)
    assert result.finished == list(range(RUNS)) and len(result.summary_paths) == 2 + 7
    return out


def _copy_runs(batch: Path, to: Path) -> Path:
    to.mkdir()
    shutil.copytree(batch / RUNS_DIR, to / RUNS_DIR)
    shutil.copy(batch / "batch.json", to / "batch.json")
    return to


def _files(folder: Path, paths) -> dict[str, bytes]:
    assert all(Path(p).parent == folder for p in paths)
    return {Path(p).name: Path(p).read_bytes() for p in paths}


def test_a_summary_from_the_files_alone_drawn_here_gives_the_same_bytes(batch, scenario, tmp_path):
    serial = _copy_runs(batch, tmp_path / "serial")
    _, _, paths = write_summary(serial, scenario, RUNS, figures=True)  # no pool, nothing kept: read and draw here
    names = [p.name for p in paths]
    assert names[:2] == ["summary.csv", "summary.md"] and len(names) == 9 and all(n.endswith(".png") for n in names[2:])
    assert _files(serial, paths) == {name: (batch / name).read_bytes() for name in names}


def test_figures_drawn_in_other_processes_are_the_files_drawn_here(batch, scenario, tmp_path):
    here, there = _copy_runs(batch, tmp_path / "here"), _copy_runs(batch, tmp_path / "there")
    pool = figure_pool(2)
    try:
        pids = {pool.submit(os.getpid).result() for _ in range(8)}
        _, _, drawn_there = write_summary(there, scenario, RUNS, pool=pool)
    finally:
        pool.shutdown()
    assert os.getpid() not in pids
    _, _, drawn_here = write_summary(here, scenario, RUNS)
    assert [p.name for p in drawn_there] == [p.name for p in drawn_here]
    assert _files(there, drawn_there) == _files(here, drawn_here)
    for p in drawn_here[2:]:  # real PNG files
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000


def test_in_a_process_with_threads_the_pool_starts_beside_the_caller_and_draws_the_same_files(batch, scenario,
                                                                                              tmp_path):
    """With another thread (a notebook, a host application) the drawing processes come from a fork server,
    whose imports take about a second: figure_pool returns before any of them exists, and they draw the
    files drawn here."""
    import threading

    here, there = _copy_runs(batch, tmp_path / "here"), _copy_runs(batch, tmp_path / "there")
    release = threading.Event()
    other = threading.Thread(target=release.wait)
    other.start()
    try:
        pool = figure_pool(2)
        assert pool._mp_context.get_start_method() != "fork" and not pool._processes
    finally:
        release.set()
        other.join()
    try:
        _, _, drawn_there = write_summary(there, scenario, RUNS, pool=pool)
    finally:
        pool.shutdown()
    _, _, drawn_here = write_summary(here, scenario, RUNS)
    assert _files(there, drawn_there) == _files(here, drawn_here)


def test_a_run_kept_as_read_back_is_its_file_read_back(scenario, tmp_path):
    job = BatchJob(scenario, "direct", "h", 10.0)
    record = run_one(job, 1)
    path = write_run(tmp_path, record, scenario, "h", 10.0)
    whole = read_run(path, scenario)
    columns = curve_columns(scenario, whole)
    assert len(columns) > 2 * 11 and all(".corr_" in c for c in columns[-3:])
    for kept, read in ((as_read_back(record, scenario, columns), read_run(path, scenario, columns)),
                       (as_read_back(record, scenario, record.columns), whole)):
        assert kept.columns == read.columns and kept.units == read.units and kept.run_index == read.run_index == 1
        assert np.array_equal(kept.time, read.time) and kept.values.tobytes() == read.values.tobytes()
        assert kept.drawn == read.drawn and kept.parameters == read.parameters
    with pytest.raises(KeyError):
        as_read_back(record, scenario, ["gins.no_such_output"])


def test_the_full_nees_of_each_run_alone_is_its_row_of_the_batch(batch, scenario):
    curves = load_curves(batch, scenario, RUNS)
    whole = full_nees(curves)
    assert [f.instance for f in whole] == ["case1", "case2", "case3", "batch"]
    held, rows = HeldRuns(scenario), {}
    for k in range(RUNS):
        rows[k] = {i: r[0] for i, r in per_run_nees(held.add(read_run(batch / RUNS_DIR / run_name(k), scenario))).items()}
    ahead = full_nees(curves, rows)
    for a, b in zip(whole, ahead):
        assert a.per_run.tobytes() == b.per_run.tobytes() and a.mean.tobytes() == b.mean.tobytes()
        assert (a.final, a.inside, a.bounds) == (b.final, b.inside, b.bounds)
    del rows[2]["case3"]  # a run without its row: computed here, the same numbers
    assert full_nees(curves, rows)[2].per_run.tobytes() == whole[2].per_run.tobytes()
