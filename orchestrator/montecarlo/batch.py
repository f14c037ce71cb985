"""A scenario's Monte Carlo batch: run the runs an output folder lacks, then summarize them.

:func:`run_batch` is what ``ginscal mc`` (:mod:`ginscal.orchestrator.cli.mc`) calls.

Run k draws its sensor errors and noise seed from the scenario's ``random``
section with ``SeedSequence(seed, spawn_key=(k,))`` (:mod:`ginscal.orchestrator.scenario.draws`): the
same k gives the same numbers whatever N, W, the backend or the order in
which runs finish, so the run files are byte-identical across all of them.

Where the runs execute (this process, or Dask workers; retries, crashed
workers): :mod:`.execution`. A run that fails is recorded as failed; the
batch always finishes with every other run.

Files (:mod:`.runs`, :mod:`.identity`, :mod:`.summary`): ``OUTDIR/batch.json``,
``OUTDIR/runs/run-XXXXX.parquet`` (or ``.failed.json``) written atomically as
each run finishes, then ``summary.csv``, ``summary.md`` and the figures,
computed from what the run files hold only. Batch layer: as each file is
written, the batch keeps the run's curve columns as read back
(:class:`~.curves.HeldRuns`) and computes its full NEES, and at the first
the Cramér–Rao curves, in a second thread; the figures are drawn in
processes started with the batch (:mod:`.drawing`); a local cluster closes
while the summary is computed — the same files as the summary of the run
files alone, sooner. ``--resume`` continues a batch that was
interrupted (even by SIGKILL): it deletes stray temporary files, keeps every
finished run and runs the missing and the failed ones; it refuses a batch
of another scenario, of other model sources or another record interval, and
a ``--runs`` smaller than the batch's (its summary would silently cover
fewer runs); a larger one extends the batch.
"""
from __future__ import annotations

import datetime as _dt
import os
import sys
import time as _time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from ..cosim.progress import ProgressLine, clock
from ..results.atomic import write_json_atomically
from ..scenario import Scenario
from .drawing import close_pool, figure_pool
from .execution import DEFAULT_SCHEDULER_TIMEOUT, run_in_process, run_on_dask
from .identity import BATCH_FILE, BatchError, check_resumable, model_sources, read_batch, scenario_hash
from .runs import (RUNS_DIR, decimation, drawn_with_units, remove_temporary_files, scan_runs, write_failure,
                   write_run)
from .worker import BatchJob

DEFAULT_RECORD_EVERY = 10.0
"""Record interval of the run files [s]."""
DEFAULT_RETRIES = 2


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class BatchProgress:
    """The batch's progress line: runs done and failed, wall time, estimated time left.

    A :class:`~ginscal.orchestrator.cosim.progress.ProgressLine` (a line at
    every tenth of the batch off a terminal); ``note`` writes a line of its own.
    """

    def __init__(self, total: int, done: int, stream: TextIO | None = None, interactive: bool | None = None):
        self.line = ProgressLine(stream, interactive, lines=10)
        self.total, self.done, self.failed, self.new = total, done, 0, 0

    def text(self) -> str:
        wall = self.line.wall()
        left = self.total - self.done - self.failed
        eta = clock(wall / self.new * left) if self.new else "?"
        return (f"runs {self.done + self.failed}/{self.total}: {self.done} done, {self.failed} failed  "
                f"wall {clock(wall)}  ETA {eta}")

    def update(self, ok: bool) -> None:
        self.new += 1
        self.done, self.failed = self.done + ok, self.failed + (not ok)
        self.line.show((self.done + self.failed) / self.total, self.text())

    def note(self, message: str) -> None:
        self.line.note(message)

    def close(self) -> None:
        self.line.close()


@dataclass
class BatchResult:
    """What :func:`run_batch` did."""

    out_dir: Path
    runs: int
    ran: list[int]
    finished: list[int]
    failed: dict[int, str]
    wall_time: float
    summary_paths: list[Path]
    run_seconds: dict[int, float]
    """wall time of each run of this session inside its worker [s]"""


def _new_or_resumed(out_dir: Path, resume: bool, identity: str, sources: dict, record_every: float,
                    runs: int, sets=None) -> dict | None:
    batch = read_batch(out_dir)
    on_disk = scan_runs(out_dir / RUNS_DIR)
    if not resume and (batch is not None or on_disk.finished or on_disk.failed):
        raise BatchError(f"{out_dir} already holds a Monte Carlo batch: add --resume to continue it, "
                         f"or choose another -o OUTDIR")
    if resume and batch is not None:
        check_resumable(batch, out_dir, identity, sources, record_every, sets)
        if runs < batch.get("runs", 0):  # the summary would silently drop the runs from `runs` on
            raise BatchError(f"{out_dir} holds a batch of {batch['runs']} runs: --runs {runs} would replace its "
                             f"summary by one of runs 0-{runs - 1} only; resume with --runs {batch['runs']} "
                             f"(or more, to extend it), or without --runs")
    elif resume and (on_disk.finished or on_disk.failed):
        raise BatchError(f"{out_dir / BATCH_FILE} is missing: cannot tell which scenario the run files "
                         f"in {out_dir / RUNS_DIR} belong to")
    return batch


def pending_runs(scenario: Scenario, out_dir: str | Path, runs: int, resume: bool = False,
                 record_every: float = DEFAULT_RECORD_EVERY, sets=None) -> list[int]:
    """The run indices :func:`run_batch` would run now, after the same checks; writes nothing."""
    out_dir = Path(out_dir)
    _new_or_resumed(out_dir, resume, scenario_hash(scenario), model_sources(scenario), record_every, runs, sets)
    finished = scan_runs(out_dir / RUNS_DIR).finished
    return [k for k in range(runs) if k not in finished]


def run_batch(scenario: Scenario, out_dir: str | Path, runs: int, *, workers: int | None = None,
              scheduler: str | None = None, scheduler_timeout: float = DEFAULT_SCHEDULER_TIMEOUT,
              backend: str = "fmu", retries: int = DEFAULT_RETRIES,
              record_every: float = DEFAULT_RECORD_EVERY, resume: bool = False,
              progress: BatchProgress | None = None, figures: bool = True, recorder=None,
              sets=None, cluster=None, drawing=None) -> BatchResult:
    """Run the runs 0 … ``runs`` − 1 of ``scenario`` that ``out_dir`` lacks, then summarize.

    ``workers=0`` runs in this process; ``workers=None`` means one per core.
    Raises BatchError for an output folder that cannot be used, ValueError
    for a bad argument. ``sets``: the ``--set`` overrides the scenario was loaded with, recorded in
    ``batch.json`` so that a refused ``--resume`` can say which one differs (None: not known).
    See the module docstring for the rest.

    ``cluster``: the LocalCluster of ``scheduler`` when this process started it for several batches
    (:mod:`.multi`; its workers are killed on a stop). ``drawing``: their figure pool
    (:func:`~.drawing.figure_pool`), used and left open; None: the batch starts its own and closes it.
    """
    if runs < 1:
        raise ValueError(f"--runs must be >= 1, got {runs}")
    if retries < 0:
        raise ValueError(f"--retries must be >= 0, got {retries}")
    if not scheduler_timeout > 0:
        raise ValueError(f"--scheduler-timeout must be > 0, got {scheduler_timeout:g}")
    decimation(1, scenario.step, record_every)  # refuses an interval that is not whole steps
    if workers is None and scheduler is None:
        workers = os.cpu_count() or 1
    if workers is not None and workers < 0:
        raise ValueError(f"--workers must be >= 0, got {workers}")
    out_dir = Path(out_dir)
    runs_dir = out_dir / RUNS_DIR
    identity, sources = scenario_hash(scenario), model_sources(scenario)
    batch = _new_or_resumed(out_dir, resume, identity, sources, record_every, runs, sets)
    runs_dir.mkdir(parents=True, exist_ok=True)
    remove_temporary_files(runs_dir)
    remove_temporary_files(out_dir)
    write_json_atomically(out_dir / BATCH_FILE, {
        "scenario": scenario.name, "scenario_source": scenario.source, "scenario_hash": identity,
        **({} if sets is None else {"sets": list(sets)}),
        "model_sources": sources, "seed": scenario.random.seed if scenario.random else None,
        "runs": max(runs, (batch or {}).get("runs", 0)), "record_every_s": record_every,
        "started": (batch or {}).get("started", _now()), "last_session": {
            "started": _now(), "backend": backend, "workers": workers, "scheduler": scheduler,
            "retries": retries, "runs": runs}})
    finished = scan_runs(runs_dir).finished
    todo = [k for k in range(runs) if k not in finished]
    progress = progress or BatchProgress(runs, runs - len(todo))
    started = _time.perf_counter()
    own_pool = drawing is None and figures
    pool = figure_pool() if own_pool else (drawing if figures else None)  # before any thread: forked
    closing: list = []  # the local cluster closing while the summary is computed
    job = BatchJob(scenario, backend, identity, float(record_every))
    try:
        outcomes = (run_in_process(job, todo) if workers == 0 and scheduler is None
                    else run_on_dask(job, todo, workers, scheduler, retries, scheduler_timeout, closing,
                                     note=progress.note, shared=cluster))
        return _write_and_summarize(scenario, out_dir, runs, todo, batch, progress, started, pool, figures,
                                    recorder, job, outcomes)
    finally:
        for thread in closing:
            thread.join()
        if own_pool:  # joined here, not left to the interpreter's exit (whose hook would race its pipes)
            close_pool(pool, stopped=sys.exc_info()[0] is not None)


def _write_and_summarize(scenario: Scenario, out_dir: Path, runs: int, todo: list[int], batch: dict | None,
                         progress: BatchProgress, started: float, pool, figures: bool, recorder, job: BatchJob,
                         outcomes) -> BatchResult:
    """Write each run's file as ``outcomes`` yields it, then the summary (:func:`run_batch`)."""
    from .bound import crb_curves
    from .curves import HeldRuns, record_curves
    from .nees import per_run_nees
    from .summary import write_summary

    runs_dir = out_dir / RUNS_DIR
    failed: dict[int, str] = {}
    seconds: dict[int, float] = {}
    held, nees_rows = HeldRuns(scenario), {}
    ahead = ThreadPoolExecutor(1)  # what the summary can compute of each run while the others go on
    bound = None

    def keep(record):  # should it fail, the summary reads that run's file and computes its NEES itself
        nees_rows[record.run_index] = {i: row[0] for i, row in per_run_nees(held.add(record)).items()}

    try:
        for outcome in outcomes:
            record = outcome.record
            if record is not None:
                seconds[record.run_index] = record.wall_time
            if record is not None and record.ok:
                write_run(runs_dir, record, scenario, job.scenario_hash, job.record_every)
                if bound is None:  # the Cramér–Rao curves at the recorded times
                    time = np.array(record.time, dtype=np.float64)
                    bound = time, ahead.submit(crb_curves, scenario, time)
                ahead.submit(keep, record)
                if record.partial:  # an estimator failed, the run went on: its file is kept, and says which
                    progress.note(f"run {record.run_index} finished with a failed estimator (the others ran on): "
                                  f"{record.status.removeprefix('partial: ')}")
            else:
                k = outcome.run_index
                message = (record.failure.message if record is not None and record.misfit  # the fit's one line
                           else record.status.removeprefix("failed: ") if record is not None else outcome.message)
                drawn = drawn_with_units(scenario, record.drawn if record is not None else scenario.drawn(k))
                write_failure(runs_dir, k, message, outcome.attempts,
                              record.failure.time if record is not None else None, drawn, _now(),
                              status="misfit" if record is not None and record.misfit else "failed")
                failed[k] = message
                progress.note(f"run {k} failed: {message}")
            progress.update(record is not None and record.ok)
    except BatchError:  # e.g. no scheduler: a new batch that never ran leaves no batch behind
        if batch is None and not seconds and not failed:
            (out_dir / BATCH_FILE).unlink(missing_ok=True)
        raise
    finally:
        outcomes.close()
        progress.close()
        ahead.shutdown(wait=True, cancel_futures=sys.exc_info()[0] is not None)  # stopped: drop what waits
    wall = _time.perf_counter() - started
    on_disk = scan_runs(runs_dir)
    paths = []
    if any(k < runs for k in on_disk.finished):
        crb = None if bound is None else (bound[0], bound[1].result())
        curves, _, paths = write_summary(out_dir, scenario, runs, figures=figures, held=held, nees_rows=nees_rows,
                                         pool=pool, crb=crb)
        if recorder is not None:  # the bound at the curves' times (computed here when no run of this session had it)
            record_curves(recorder, curves, crb[1] if crb is not None and np.array_equal(crb[0], curves.time)
                          else crb_curves(scenario, curves.time))
    return BatchResult(out_dir, runs, todo, sorted(k for k in on_disk.finished if k < runs),
                       failed, wall, paths, seconds)
