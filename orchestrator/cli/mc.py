"""``ginscal mc SCENARIO.yaml``: a scenario's Monte Carlo batch (:func:`ginscal.orchestrator.montecarlo.run_batch`).

::

    ginscal mc SCENARIO.yaml --runs N [--workers W | --scheduler ADDRESS] [-o OUTDIR]
               [--resume] [--backend fmu|direct|record] [--retries R] [--record-every DURATION]
               [--scheduler-timeout SECONDS] [--dry-run] [--no-build] [--rerun-save PATH.rrd ...]

--runs and --record-every default to a resumed batch's, else to the
scenario's ``monte_carlo`` section. ``--dry-run`` prints the estimated wall
time and disk of the batch (:mod:`ginscal.orchestrator.montecarlo.cost`: a
timed probe runs; several files or a sweep: a line per batch and their
sum) and exits without running it or writing anything. Exit
status: 0 every run finished (or a dry run), 1 some run failed (the summary
covers the others), 2 an invalid scenario, command line or output folder, or
a ``--scheduler`` that does not answer within ``--scheduler-timeout``;
130 / 143 stopped by Ctrl-C / SIGTERM: the runs in flight are dropped at
once, the finished ones are kept, and one line says how many and the
command that continues the batch (``--resume``).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import (add_backend_argument, add_set_argument, backend_problem, ensure_fmus, fail, load, seconds,
                     signals_received)
from .rerun_options import add_rerun_arguments, sinks_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``mc`` options to ``parser``."""
    from ..montecarlo.batch import DEFAULT_RECORD_EVERY, DEFAULT_RETRIES
    from ..montecarlo.execution import DEFAULT_SCHEDULER_TIMEOUT

    parser.description = ("Run the Monte Carlo batch of a scenario on Dask worker processes; write one "
                          "file per run and the summary (summary.csv, summary.md, figures).")
    parser.add_argument("scenario", metavar="SCENARIO.yaml", nargs="+",
                        help="one or several scenario files (several, or a file with a sweep: one batch each; see README.md, 'Other commands')")
    add_set_argument(parser)
    parser.add_argument("--runs", type=int, metavar="N", help="number of runs (run indices 0 … N-1)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, metavar="W",
                       help="local worker processes (default: one per core; 0: run in this process)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="use the Dask cluster of this scheduler (e.g. tcp://host:8786) instead")
    parser.add_argument("--scheduler-timeout", type=float, default=DEFAULT_SCHEDULER_TIMEOUT, metavar="SECONDS",
                        help="give up on a --scheduler that does not answer within this time "
                             "(default %(default)g s; exit 2)")
    parser.add_argument("-o", "--output", metavar="OUTDIR", help="output folder (default: out/<scenario>-mc)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the batch in OUTDIR: run only its missing and failed runs")
    add_backend_argument(parser)
    parser.add_argument("--retries", type=int, default=DEFAULT_RETRIES, metavar="R",
                        help="attempts after the first for a run whose worker dies or raises (default 2)")
    parser.add_argument("--record-every", type=seconds, metavar="DURATION",
                        help=f"record interval of the run files, a whole number of steps: a time such as "
                             f"'5 s' or '1 min', or a number of seconds "
                             f"(default {DEFAULT_RECORD_EVERY:g} s; the final step is always kept)")
    parser.add_argument("--dry-run", action="store_true",
                        help="print the estimated wall time and disk of the batch (from a timed probe run) "
                             "and exit without running it")
    parser.add_argument("--no-figures", action="store_true",
                        help="write each batch's summary tables without its figures (a sweep's and a "
                             "comparison's figures are still written)")
    parser.add_argument("--no-build", action="store_true",
                        help="refuse missing or out-of-date built-in FMUs instead of building them")
    add_rerun_arguments(parser)


def _defaults(args, scenario, out_dir: Path) -> tuple[int | None, float]:
    """--runs and --record-every: the command line, else the resumed batch, else the scenario's monte_carlo section."""
    from ..montecarlo.batch import DEFAULT_RECORD_EVERY
    from ..montecarlo.identity import read_batch

    section = scenario.monte_carlo
    batch = (read_batch(out_dir) if args.resume else None) or {}

    def first(*values):
        return next((v for v in values if v is not None), None)

    # a resumed batch keeps its own size and interval unless the command line says otherwise
    runs = first(args.runs, batch.get("runs"), section.runs if section else None)
    every = first(args.record_every, batch.get("record_every_s"), section.record_every if section else None,
                  DEFAULT_RECORD_EVERY)
    return runs, float(every)


def _resume_command(args, out_dir: Path) -> str:
    """The command line that continues this batch."""
    from .batches import resume_command

    return resume_command(args, out_dir)


def _lanes(args) -> tuple[int, str]:
    """Runs at once and how the dry run says where: the local workers, or the --scheduler's threads now."""
    import os

    if args.scheduler is None:
        lanes = 1 if args.workers == 0 else (args.workers or os.cpu_count() or 1)
        return lanes, ("in this process" if args.workers == 0
                       else f"on {lanes} worker process{'es' if lanes > 1 else ''}")
    from ..montecarlo.execution import _connect

    with _connect(args.scheduler, args.scheduler_timeout) as client:  # BatchError when it does not answer
        threads = sum(client.nthreads().values())
    if threads:
        return threads, f"on the {threads} worker thread{'s' if threads > 1 else ''} of the cluster of {args.scheduler}"
    cores = os.cpu_count() or 1
    return cores, (f"if the cluster of {args.scheduler} (no worker now) runs {cores} at once "
                   f"(this machine's cores)")


def estimate(args, scenario, out_dir: Path, runs: int, record_every: float, lanes: tuple[int, str] | None = None):
    """(the runs to run, their :class:`~ginscal.orchestrator.montecarlo.cost.BatchCost`, where they run)."""
    from ..montecarlo.batch import pending_runs
    from ..montecarlo.cost import estimate_cost

    todo = pending_runs(scenario, out_dir, runs, args.resume, record_every, sets=args.set)
    count, where = lanes or _lanes(args)
    return todo, estimate_cost(scenario, len(todo), count, args.backend, record_every), where


def _dry_run(args, scenario, out_dir: Path, runs: int, record_every: float) -> int:
    """Print the estimated cost of the batch (what would run, wall time, disk); write nothing."""
    from ..cosim.progress import clock

    todo, cost, where = estimate(args, scenario, out_dir, runs, record_every)
    print(f"dry run: {len(todo)} of {runs} runs to run ({runs - len(todo)} already in {out_dir}), "
          f"{scenario.n_steps} steps of {scenario.step:g} s each, {args.backend} backend")
    first = ", ".join(clock(t) for t in cost.first_seconds)
    print(f"time: about {clock(cost.wall_seconds)} wall {where} ({clock(cost.run_seconds)} per run once "
          f"warm, {cost.step_seconds * 1e3:.3g} ms per step; a worker's first two runs {first}; from timed "
          f"probe runs of {cost.probe_steps} steps in this process; {cost.setup_seconds:.2g} s set-up)")
    print(f"disk: about {cost.disk_bytes / 1e6:.3g} MB of run files in {out_dir / 'runs'} "
          f"({cost.bytes_per_run / 1e3:.3g} kB per run, recorded every {record_every:g} s), plus the summary")
    return 0


def run(args) -> int:
    """The ``ginscal mc`` command (see the module docstring)."""
    from ..montecarlo.batch import run_batch
    from ..montecarlo.identity import BatchError
    from ..montecarlo.runs import RUNS_DIR, scan_runs
    from ..montecarlo.summary import SUMMARY_CSV
    from ..montecarlo.verdict import verdict_lines
    from ..scenario.builtin_fmus import FmuNotAvailable

    from .batches import dry_run_mc, run_mc, stop_line, wants_many

    if wants_many(args.scenario, args.set):  # several files or a sweep: one batch each, on one cluster
        if args.dry_run:
            try:
                lanes = _lanes(args)
            except BatchError as error:
                return fail(str(error))
            return dry_run_mc(args, _defaults, lambda *a: estimate(*a, lanes=lanes))
        return run_mc(args, _defaults)
    args.scenario = args.scenario[0]
    scenario = load(args.scenario, args.set)
    if scenario.random is None:
        return fail(f"{scenario.source}: random: a Monte Carlo batch needs a 'random' section")
    problem = backend_problem(scenario, args.backend)
    if problem:
        return fail(problem)
    out_dir = Path(args.output) if args.output else Path("out") / f"{scenario.name}-mc"
    try:
        runs, record_every = _defaults(args, scenario, out_dir)
        if runs is None:
            return fail("give the number of runs: --runs N")
        if args.backend == "fmu":
            ensure_fmus(scenario, build=not args.no_build)
        if args.dry_run:
            return _dry_run(args, scenario, out_dir, runs, record_every)
        recorder = (sinks_from_args(args, "mc") or [None])[0]
        with signals_received() as signals:  # Ctrl-C and SIGTERM alike: KeyboardInterrupt
            try:
                result = run_batch(scenario, out_dir, runs, workers=args.workers, scheduler=args.scheduler,
                                   scheduler_timeout=args.scheduler_timeout, backend=args.backend,
                                   retries=args.retries, record_every=record_every, resume=args.resume,
                                   recorder=recorder, figures=not args.no_figures, sets=args.set)
            except KeyboardInterrupt:
                saved = sum(1 for k in scan_runs(out_dir / RUNS_DIR).finished if k < runs)
                return fail(*stop_line(signals, saved, runs, _resume_command(args, out_dir)))
    except (BatchError, ValueError, FmuNotAvailable) as error:
        return fail(str(error))
    print(f"{len(result.finished)} of {runs} runs finished ({len(result.ran)} run now, "
          f"{len(result.failed)} failed) in {result.wall_time:.1f} s wall time")
    if result.summary_paths:
        print(f"wrote {', '.join(p.name for p in result.summary_paths)} to {out_dir}/")
        for line in verdict_lines(out_dir / SUMMARY_CSV):
            print(f"  {line}")
    else:
        print(f"no run finished: no summary written (see {out_dir / RUNS_DIR}/*.failed.json)")
    if recorder is not None:
        recorder.serve_forever()
    return 1 if result.failed or len(result.finished) < runs else 0
