"""``ginscal calibrate SCENARIO.yaml --gins RECORD.{csv,parquet} [-o OUTDIR]``: calibrate a recorded test.

The GINS outputs recorded elsewhere (:mod:`ginscal.orchestrator.cosim.recorded`:
columns ``time``, ``latitude``, ``longitude``, ``v_north``, ``v_east``, SI or a unit
per column) replace the scenario's GINS instance (``--instance``, default
``gins``); the true model and the estimators run as in ``ginscal run`` (filters
in co-simulation, analyses afterwards; the same options) and the same files
are written (docs/design.md §4a), and ``report.md`` with its figures
(:mod:`~ginscal.orchestrator.results.report`). The estimates table has true
values only when they are given: ``--truth FILE`` or constant columns of the
record (nothing is invented from the scenario). A record that does not fit
the scenario's form (columns, time grid, first row, plausible values) is a
one-line error, exit status 2, before anything runs; one whose estimates do
not fit the scenario's model (:mod:`~ginscal.orchestrator.results.fit`) is a
one-line error, exit status 4, its files written with status ``misfit``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import run as run_command
from .common import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    run_command.add_arguments(parser)
    parser.description = ("Calibrate a recorded test: replay recorded GINS outputs against the scenario's true "
                          "model and estimators; write the files of `ginscal run`.")
    parser.add_argument("--gins", required=True, type=Path, metavar="RECORD",
                        help="the recorded outputs (.csv with a header 'name [unit]', .parquet, or an "
                             "OMSimulator MAT v4 result .mat)")
    parser.add_argument("--truth", type=Path, metavar="FILE",
                        help="the true sensor errors, to compare the estimates with (YAML 'gyro_bias_x: 0.01 "
                             "deg/h', or CSV parameter,value,unit)")
    parser.add_argument("--instance", default="gins", metavar="NAME",
                        help="the scenario instance the record replaces (default: gins)")


def run(args) -> int:
    """Read and check the record, then run the scenario with it as ``ginscal run`` does."""
    from ..cosim.recorded import RecordError, read_record, read_truth, with_record

    def prepare(scenario):
        try:
            record = read_record(args.gins, scenario, args.instance, args.run_index)
            truth = dict(record.truth)
            if args.truth is not None:
                truth.update(read_truth(args.truth, scenario, args.instance))
        except RecordError as error:
            raise CommandError(str(error)) from None
        print(f"ginscal: {args.instance} played back from {args.gins} ({len(record.time)} samples)",
              file=sys.stderr)
        args.truth_values = {args.instance: truth}
        args.record_source = str(args.gins)
        return with_record(scenario, args.instance, record), {args.instance: record}

    args.always_report = True
    return run_command.run(args, prepare)
