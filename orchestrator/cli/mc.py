"""``ginscal mc SCENARIO.yaml``: a scenario's Monte Carlo batch (:func:`ginscal.orchestrator.montecarlo.run_batch`).

::

    ginscal mc SCENARIO.yaml --runs N [--workers W | --scheduler ADDRESS] [-o OUTDIR]
               [--resume] [--backend fmu|direct] [--retries R] [--record-every SECONDS]
               [--no-build] [--rerun-save PATH.rrd ...]

--runs and --record-every default to a resumed batch's, else to the
scenario's ``monte_carlo`` section. Exit status: 0 every run finished, 1 some
run failed (the summary covers the others), 2 an invalid scenario, command
line or output folder.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import add_set_argument, ensure_fmus, fail, load
from .rerun_options import add_rerun_arguments, sinks_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``mc`` options to ``parser``."""
    from ..montecarlo.batch import DEFAULT_RECORD_EVERY, DEFAULT_RETRIES

    parser.description = ("Run the Monte Carlo batch of a scenario on Dask worker processes; write one "
                          "file per run and the summary (summary.csv, summary.md, figures).")
    parser.add_argument("scenario", metavar="SCENARIO.yaml", nargs="+",
                        help="one or several scenario files (several, or a sweep: see ginscal.orchestrator.cli.batches)")
    add_set_argument(parser)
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


def run(args) -> int:
    """The ``ginscal mc`` command (see the module docstring)."""
    from ..montecarlo.batch import run_batch
    from ..montecarlo.identity import BatchError
    from ..montecarlo.runs import RUNS_DIR
    from ..scenario.builtin_fmus import FmuNotAvailable

    from .batches import run_mc, wants_many

    if wants_many(args.scenario, args.set):  # several files or a sweep: one batch each, on one cluster
        return run_mc(args, _defaults)
    args.scenario = args.scenario[0]
    scenario = load(args.scenario, args.set)
    if scenario.random is None:
        return fail(f"{scenario.source}: random: a Monte Carlo batch needs a 'random' section")
    if args.backend == "direct" and any(s.interface.fmu is not None for s in scenario.instances.values()):
        return fail(f"{scenario.source}: the direct backend runs built-in models only")
    out_dir = Path(args.output) if args.output else Path("out") / f"{scenario.name}-mc"
    try:
        runs, record_every = _defaults(args, scenario, out_dir)
        if runs is None:
            return fail("give the number of runs: --runs N")
        recorder = (sinks_from_args(args, "mc") or [None])[0]
        if args.backend == "fmu":
            ensure_fmus(scenario, build=not args.no_build)
        result = run_batch(scenario, out_dir, runs, workers=args.workers, scheduler=args.scheduler,
                           backend=args.backend, retries=args.retries, record_every=record_every,
                           resume=args.resume, recorder=recorder, figures=not args.no_figures)
    except (BatchError, ValueError, FmuNotAvailable) as error:
        return fail(str(error))
    print(f"{len(result.finished)} of {runs} runs finished ({len(result.ran)} run now, "
          f"{len(result.failed)} failed) in {result.wall_time:.1f} s wall time")
    if result.summary_paths:
        print(f"wrote {', '.join(p.name for p in result.summary_paths)} to {out_dir}/")
    else:
        print(f"no run finished: no summary written (see {out_dir / RUNS_DIR}/*.failed.json)")
    if recorder is not None:
        recorder.serve_forever()
    return 1 if result.failed or len(result.finished) < runs else 0
