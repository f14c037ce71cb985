"""Run a scenario's Monte Carlo batch on Dask workers and summarize it.

::

    ginscal mc SCENARIO.yaml --runs N [--workers W | --scheduler ADDRESS] [-o OUTDIR]
               [--resume] [--backend fmu|direct] [--retries R] [--record-every SECONDS]
               [--no-build] [--rerun-save PATH.rrd ...]

Run k draws its sensor errors and noise seed from the scenario's ``random``
section with ``SeedSequence(seed, spawn_key=(k,))`` (:mod:`.draws`): the
same k gives the same numbers whatever N, W, the backend or the order in
which runs finish, so the run files are byte-identical across all of them.

Execution: a ``LocalCluster`` of W worker processes (one thread each,
``OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=1``; default W = the number of cores)
or the cluster of ``--scheduler`` — the same code path. Each run is one task
(``client.submit(..., pure=False, retries=R)``); each worker process keeps
one master and resets it between its runs (:mod:`.mc_worker`). ``--workers 0``
runs everything in this process, without Dask. A task that raises is
retried R times (``retries``); a run whose worker process dies (SIGKILL,
segfault inside an FMU) is rescheduled by Dask, which counts the death
against ``distributed.scheduler.allowed-failures`` — set to R on the
scheduler — so a run gets R + 1 attempts before it is recorded as failed. A
run that fails inside the co-simulation (an FMU error) is a result, not
retried. The batch always finishes with every other run.

Files (:mod:`.mc_runs`, :mod:`.mc_summary`): ``OUTDIR/batch.json``,
``OUTDIR/runs/run-XXXXX.parquet`` (or ``.failed.json``) written atomically as
each run finishes, then ``summary.csv``, ``summary.md`` and the figures,
computed from the run files only. ``--resume`` continues a batch that was
interrupted (even by SIGKILL): it deletes stray temporary files, keeps every
finished run and runs the missing and the failed ones; it refuses a batch
of another scenario, of other model sources or another record interval.

Exit status: 0 every run finished, 1 some run failed (the summary covers the
others), 2 an invalid scenario, command line or output folder.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import logging
import os
import sys
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, TextIO

from ..montecarlo.runs import (BATCH_FILE, RUNS_DIR, BatchError, RunRecord, check_resumable, decimation, model_sources,
                      read_batch, remove_temporary_files, scan_runs, scenario_hash, write_failure,
                      write_json_atomically, write_run)
from ..montecarlo.worker import THREAD_ENVIRONMENT, BatchJob, WorkerSetupError, run_one
from ..scenario.resolve import Scenario
from ..cosim.sinks import _clock

DEFAULT_RECORD_EVERY = 10.0
"""Record interval of the run files [s]."""
DEFAULT_RETRIES = 2
WORKER_CONFIG = {
    "distributed.scheduler.worker-saturation": 1.0,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
}
"""Dask settings of a local cluster. One queued run per one-thread worker (see
:func:`_configure_scheduler`). No statistical profiler and a 1 s event-loop
tick in the workers: the profiler samples every thread's stack every 10 ms,
and with the loop's 20 ms tick it makes the run thread, which holds the GIL
almost all the time, hand the GIL over so often that a run took 25-50 % more
CPU time in a worker than in a main thread (measured, 1000-s paper runs)."""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


# --------------------------------------------------------------------------- progress

class BatchProgress:
    """A progress line on stderr: runs done and failed, wall time, estimated time left.

    On a terminal the line is redrawn in place; otherwise a line is written
    at every tenth of the batch. ``note`` writes a line of its own.
    """

    def __init__(self, total: int, done: int, stream: TextIO | None = None, interactive: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.interactive = self.stream.isatty() if interactive is None else interactive
        self.total, self.done, self.failed, self.new = total, done, 0, 0
        self.started = _time.perf_counter()
        self.width, self.next_tenth = 0, 1

    def line(self) -> str:
        wall = _time.perf_counter() - self.started
        left = self.total - self.done - self.failed
        eta = _clock(wall / self.new * left) if self.new else "?"
        return (f"runs {self.done + self.failed}/{self.total}: {self.done} done, {self.failed} failed  "
                f"wall {_clock(wall)}  ETA {eta}")

    def update(self, ok: bool) -> None:
        self.new += 1
        self.done, self.failed = self.done + ok, self.failed + (not ok)
        finished = self.done + self.failed
        if self.interactive:
            text = self.line()
            self.stream.write("\r" + text.ljust(self.width))
            self.width = len(text)
        elif finished * 10 >= self.next_tenth * self.total or finished == self.total:
            while finished * 10 >= self.next_tenth * self.total:
                self.next_tenth += 1
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def note(self, message: str) -> None:
        self.stream.write(("\n" if self.interactive and self.width else "") + message + "\n")
        self.width = 0
        self.stream.flush()

    def close(self) -> None:
        if self.interactive and self.width:
            self.stream.write("\n")
        self.stream.flush()


# --------------------------------------------------------------------------- execution

@dataclass(frozen=True)
class Outcome:
    """One run as the batch learns it: a record, or a failure outside the co-simulation."""

    run_index: int
    record: RunRecord | None
    message: str = ""
    attempts: int | None = 1


def _configure_scheduler(dask_scheduler, retries: int) -> None:
    """Worker deaths allowed per task = ``retries``; one task at a time on a one-thread worker.

    Dask counts a worker's death against every task it was *processing*,
    queued ones included: with the default saturation (1.1) a second run
    waiting on a worker that a crash kills would be charged for that crash.
    """
    dask_scheduler.allowed_failures = retries
    dask_scheduler.WORKER_SATURATION = 1.0


def run_in_process(job: BatchJob, todo: list[int]) -> Iterator[Outcome]:
    """Every run of ``todo`` in this process, in order (``--workers 0``)."""
    for k in todo:
        try:
            yield Outcome(k, run_one(job, k))
        except WorkerSetupError as error:
            raise BatchError(f"cannot set up the co-simulation: {error}") from None
        except Exception as error:  # an unforeseen bug
            yield Outcome(k, None, f"{type(error).__name__}: {error}")


def run_on_dask(job: BatchJob, todo: list[int], workers: int | None, scheduler: str | None,
                retries: int) -> Iterator[Outcome]:
    """Every run of ``todo`` as a Dask task, yielded as they finish."""
    import dask
    from distributed import Client, LocalCluster, as_completed
    from distributed.scheduler import KilledWorker

    with dask.config.set({**WORKER_CONFIG, "distributed.scheduler.allowed-failures": retries}):
        cluster = None if scheduler else LocalCluster(
            n_workers=workers, processes=True, threads_per_worker=1, dashboard_address="127.0.0.1:0",
            env=THREAD_ENVIRONMENT, silence_logs=logging.CRITICAL)
        try:
            with Client(scheduler or cluster) as client:
                client.run_on_scheduler(_configure_scheduler, retries=retries)
                futures = {client.submit(run_one, job, k, key=f"ginscal-run-{k:05d}-{os.getpid()}-{_time.time_ns()}",
                                         pure=False, retries=retries): k for k in todo}
                for future in as_completed(futures):
                    k = futures.pop(future)
                    try:
                        yield Outcome(k, future.result())
                    except WorkerSetupError as error:
                        raise BatchError(f"cannot set up the co-simulation in a worker: {error}") from None
                    except KilledWorker:
                        yield Outcome(k, None, f"the worker process died {retries + 1} times while running "
                                               f"it (killed, or crashed inside an FMU)", retries + 1)
                    except Exception as error:
                        yield Outcome(k, None, f"{type(error).__name__}: {error}", retries + 1)
                    finally:
                        future.release()
        finally:
            if cluster is not None:
                cluster.close()


# --------------------------------------------------------------------------- the batch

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


def _new_or_resumed(out_dir: Path, resume: bool, identity: str, sources: dict, record_every: float) -> dict | None:
    batch = read_batch(out_dir)
    on_disk = scan_runs(out_dir / RUNS_DIR)
    if not resume and (batch is not None or on_disk.finished or on_disk.failed):
        raise BatchError(f"{out_dir} already holds a Monte Carlo batch: add --resume to continue it, "
                         f"or choose another -o OUTDIR")
    if resume and batch is not None:
        check_resumable(batch, out_dir, identity, sources, record_every)
    elif resume and (on_disk.finished or on_disk.failed):
        raise BatchError(f"{out_dir / BATCH_FILE} is missing: cannot tell which scenario the run files "
                         f"in {out_dir / RUNS_DIR} belong to")
    return batch


def run_batch(scenario: Scenario, out_dir: str | Path, runs: int, *, workers: int | None = None,
              scheduler: str | None = None, backend: str = "fmu", retries: int = DEFAULT_RETRIES,
              record_every: float = DEFAULT_RECORD_EVERY, resume: bool = False,
              progress: BatchProgress | None = None, figures: bool = True, recorder=None) -> BatchResult:
    """Run the runs 0 … ``runs`` − 1 of ``scenario`` that ``out_dir`` lacks, then summarize.

    ``workers=0`` runs in this process; ``workers=None`` means one per core.
    Raises BatchError for an output folder that cannot be used, ValueError
    for a bad argument. See the module docstring for the rest.
    """
    from ..montecarlo.summary import record_curves, write_summary

    if runs < 1:
        raise ValueError(f"--runs must be >= 1, got {runs}")
    if retries < 0:
        raise ValueError(f"--retries must be >= 0, got {retries}")
    decimation(1, scenario.step, record_every)  # refuses an interval that is not whole steps
    if workers is None and scheduler is None:
        workers = os.cpu_count() or 1
    if workers is not None and workers < 0:
        raise ValueError(f"--workers must be >= 0, got {workers}")
    out_dir = Path(out_dir)
    runs_dir = out_dir / RUNS_DIR
    identity, sources = scenario_hash(scenario), model_sources(scenario)
    batch = _new_or_resumed(out_dir, resume, identity, sources, record_every)
    runs_dir.mkdir(parents=True, exist_ok=True)
    remove_temporary_files(runs_dir)
    remove_temporary_files(out_dir)
    write_json_atomically(out_dir / BATCH_FILE, {
        "scenario": scenario.name, "scenario_source": scenario.source, "scenario_hash": identity,
        "model_sources": sources, "seed": scenario.random.seed if scenario.random else None,
        "runs": max(runs, (batch or {}).get("runs", 0)), "record_every_s": record_every,
        "started": (batch or {}).get("started", _now()), "last_session": {
            "started": _now(), "backend": backend, "workers": workers, "scheduler": scheduler,
            "retries": retries, "runs": runs}})
    finished = scan_runs(runs_dir).finished
    todo = [k for k in range(runs) if k not in finished]
    progress = progress or BatchProgress(runs, runs - len(todo))
    started = _time.perf_counter()
    job = BatchJob(scenario, backend, identity, float(record_every))
    outcomes = (run_in_process(job, todo) if workers == 0 and scheduler is None
                else run_on_dask(job, todo, workers, scheduler, retries))
    failed: dict[int, str] = {}
    seconds: dict[int, float] = {}
    try:
        for outcome in outcomes:
            record = outcome.record
            if record is not None:
                seconds[record.run_index] = record.wall_time
            if record is not None and record.ok:
                write_run(runs_dir, record, scenario.name, identity, record_every)
            else:
                k = outcome.run_index
                message = record.status.removeprefix("failed: ") if record is not None else outcome.message
                drawn = record.drawn if record is not None else _drawn(scenario, k)
                write_failure(runs_dir, k, message, outcome.attempts,
                              record.failure_time if record is not None else None, drawn, _now())
                failed[k] = message
                progress.note(f"run {k} failed: {message}")
            progress.update(record is not None and record.ok)
    finally:
        outcomes.close()
        progress.close()
    wall = _time.perf_counter() - started
    on_disk = scan_runs(runs_dir)
    paths = []
    if any(k < runs for k in on_disk.finished):
        curves, _, paths = write_summary(out_dir, scenario, runs, figures=figures)
        if recorder is not None:
            record_curves(recorder, curves)
    return BatchResult(out_dir, runs, todo, sorted(k for k in on_disk.finished if k < runs),
                       failed, wall, paths, seconds)


def _drawn(scenario: Scenario, run_index: int) -> dict:
    from ..montecarlo.worker import drawn_with_units

    return drawn_with_units(scenario, scenario.drawn(run_index))


# --------------------------------------------------------------------------- the command

def _defaults(args, scenario: Scenario, out_dir: Path) -> tuple[int | None, float]:
    """--runs and --record-every: the command line, else the resumed batch, else the scenario's monte_carlo section."""
    section = getattr(scenario, "monte_carlo", None)
    batch = read_batch(out_dir) if args.resume else None
    def first(*values):
        return next((v for v in values if v is not None), None)

    # a resumed batch keeps its own size and interval unless the command line says otherwise
    runs = first(args.runs, (batch or {}).get("runs"), getattr(section, "runs", None))
    every = first(args.record_every, (batch or {}).get("record_every_s"), getattr(section, "record_every", None),
                  DEFAULT_RECORD_EVERY)
    return runs, float(every)


def cmd_mc(args) -> int:
    """The ``ginscal mc`` command (see the module docstring)."""
    from ..cosim.backends import FmuNotAvailable
    from ..cli.main import _ensure_fmus, _fail, _warn
    from ..scenario.resolve import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        return _fail(str(error))
    for warning in getattr(scenario, "warnings", ()):
        _warn(warning)
    if scenario.random is None:
        return _fail(f"{scenario.source}: random: a Monte Carlo batch needs a 'random' section")
    if args.backend == "direct" and any(s.interface.fmu is not None for s in scenario.instances.values()):
        return _fail(f"{scenario.source}: the direct backend runs built-in models only")
    out_dir = Path(args.output) if args.output else Path("out") / f"{scenario.name}-mc"
    try:
        runs, record_every = _defaults(args, scenario, out_dir)
        if runs is None:
            return _fail("give the number of runs: --runs N")
        recorder = None
        if any(k.startswith("rerun_") for k in vars(args)):
            from ..viz.sink import sinks_from_args

            recorder = (sinks_from_args(args, "mc") or [None])[0]
        if args.backend == "fmu":
            _ensure_fmus(scenario, build=not args.no_build)
        result = run_batch(scenario, out_dir, runs, workers=args.workers, scheduler=args.scheduler,
                           backend=args.backend, retries=args.retries, record_every=record_every,
                           resume=args.resume, recorder=recorder)
    except (BatchError, ValueError, FmuNotAvailable) as error:
        return _fail(str(error))
    print(f"{len(result.finished)} of {runs} runs finished ({len(result.ran)} run now, "
          f"{len(result.failed)} failed) in {result.wall_time:.1f} s wall time")
    if result.summary_paths:
        print(f"wrote {', '.join(p.name for p in result.summary_paths)} to {out_dir}/")
    else:
        print(f"no run finished: no summary written (see {out_dir / RUNS_DIR}/*.failed.json)")
    if recorder is not None:
        recorder.serve_forever()
    return 1 if result.failed or len(result.finished) < runs else 0


def _wants_rerun(argv: list[str]) -> bool:
    return any(a.startswith("--rerun") or a in ("-h", "--help") for a in argv)


def configure_cli(parser: argparse.ArgumentParser, rerun: bool | None = None) -> None:
    """Add the ``mc`` options to ``parser`` and set its ``handler``.

    The ``--rerun-*`` options (they import Rerun, ≈ 1 s) are added when
    ``rerun`` is true, or, when it is None, when the command line names one
    or asks for help.
    """
    parser.description = ("Run the Monte Carlo batch of a scenario on Dask worker processes; write one "
                          "file per run and the summary (summary.csv, summary.md, figures).")
    parser.add_argument("scenario", metavar="SCENARIO.yaml")
    parser.add_argument("--runs", type=int, metavar="N", help="number of runs (run indices 0 … N-1)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="W",
                       help="local worker processes (default: one per core; 0: run in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="use the Dask cluster of this scheduler (e.g. tcp://host:8786) instead")
    parser.add_argument("-o", "--output", metavar="OUTDIR", help="output folder (default: out/<scenario>-mc)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the batch in OUTDIR: run only its missing and failed runs")
    parser.add_argument("--backend", choices=("fmu", "direct"), default="fmu",
                        help="fmu: the built FMUs through fmpy (default); direct: the model classes")
    parser.add_argument("--retries", type=int, default=DEFAULT_RETRIES, metavar="R",
                        help="attempts after the first for a run whose worker dies or raises (default 2)")
    parser.add_argument("--record-every", type=float, metavar="SECONDS",
                        help=f"record interval of the run files, a whole number of steps "
                             f"(default {DEFAULT_RECORD_EVERY:g} s; the final step is always kept)")
    parser.add_argument("--no-build", action="store_true",
                        help="refuse missing or out-of-date built-in FMUs instead of building them")
    if rerun if rerun is not None else _wants_rerun(sys.argv[1:]):
        from ..viz.sink import add_rerun_arguments

        add_rerun_arguments(parser)
    parser.set_defaults(handler=cmd_mc)
