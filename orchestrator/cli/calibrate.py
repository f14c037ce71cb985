"""``ginscal calibrate SCENARIO.yaml --gins RECORD.{csv,parquet} [-o OUTDIR]``: calibrate a recorded test.

The GINS outputs recorded elsewhere (:mod:`ginscal.orchestrator.cosim.recorded`:
columns ``time``, ``latitude``, ``longitude``, ``v_north``, ``v_east``, SI or a unit
per column) replace the scenario's GINS instance (``--instance``, default
``gins``); the true model and the estimators run as in ``ginscal run`` (filters
in co-simulation, analyses afterwards) and the same files are written
(docs/design.md §4a). The "true" values of the estimates table are the
scenario's parameters of the replaced instance (run ``--run-index``'s draws):
for a record of ``ginscal run`` the real ones, for a real test whatever the
scenario says. A record that does not fit the scenario is a one-line error,
exit status 2.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import ensure_fmus, fail, load, output_problem
from .run import sigma_lines, stop_on_signals


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Calibrate a recorded test: replay recorded GINS outputs against the scenario's true "
                          "model and estimators; write the files of `ginscal run`.")
    parser.add_argument("scenario", metavar="SCENARIO.yaml")
    parser.add_argument("--gins", required=True, type=Path, metavar="RECORD",
                        help="the recorded outputs (.csv with a header 'name [unit]', or .parquet)")
    parser.add_argument("--instance", default="gins", metavar="NAME",
                        help="the scenario instance the record replaces (default: gins)")
    parser.add_argument("-o", "--output", metavar="OUTDIR", help="output folder (default: out/<scenario>-calibrate)")
    parser.add_argument("--backend", choices=("fmu", "direct"), default="fmu",
                        help="fmu: the built FMUs through fmpy (default); direct: the model classes in-process")
    parser.add_argument("--run-index", type=int, default=0, metavar="K",
                        help="which draw of the scenario's random parameters (default 0)")
    parser.add_argument("--no-build", action="store_true",
                        help="refuse missing or out-of-date built-in FMUs instead of building them")


def run(args) -> int:
    """Read and check the record, run the scenario with it, write the files, print the estimates."""
    from ..cosim.instance import InstanceFailure
    from ..cosim.master import Master
    from ..cosim.progress import ProgressSink
    from ..cosim.recorded import RecordError, read_record, with_record
    from ..results.estimates import estimates, estimates_markdown
    from ..results.files import write_results
    from ..scenario.builtin_fmus import FmuNotAvailable

    scenario = load(args.scenario)
    if args.run_index < 0:
        return fail(f"--run-index must be >= 0, got {args.run_index}")
    try:
        record = read_record(args.gins, scenario, args.instance)
    except RecordError as error:
        return fail(str(error))
    scenario = with_record(scenario, args.instance, record)
    out_dir = Path(args.output) if args.output else Path("out") / f"{scenario.name}-calibrate"
    problem = output_problem(out_dir)
    if problem:
        return fail(problem)
    try:
        if args.backend == "fmu":
            ensure_fmus(scenario, build=not args.no_build)
        with Master(scenario, args.backend, {args.instance: record}) as master, \
                stop_on_signals(master) as signals:
            result = master.run(args.run_index, [ProgressSink(sys.stderr)])
    except FmuNotAvailable as error:
        return fail(str(error))
    except InstanceFailure as error:
        return fail(f"instance {error.instance} failed at instantiation: {error.message}", 1)
    try:
        paths = write_results(result, out_dir)
    except OSError as error:
        return fail(f"cannot write results to {out_dir}: {error.strerror or error}", 1)
    table = estimates(result)
    if table:
        print("\n".join(sigma_lines(result.scenario, table)))
        print(estimates_markdown(table))
    print(f"calibrated {args.gins} ({len(record.time)} samples) as {args.instance}; wrote "
          f"{', '.join(sorted(p.name for p in paths.values()))} to {out_dir}/")
    if not result.ok:
        return fail(str(result.failure), 128 + signals[0] if signals else 1)
    return 0
