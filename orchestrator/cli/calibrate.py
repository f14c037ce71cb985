"""``ginscal calibrate SCENARIO.yaml --gins RECORD.{csv,parquet} [-o OUTDIR]``: calibrate a recorded test.

The GINS outputs recorded elsewhere (:mod:`ginscal.orchestrator.cosim.recorded`:
columns ``time``, ``latitude``, ``longitude``, ``v_north``, ``v_east``, SI or a unit
per column) replace the scenario's GINS instance (``--instance``, default
``gins``); the true model and the estimators run as in ``ginscal run`` (filters
in co-simulation, analyses afterwards; the same options) and the same files
are written (docs/design.md §4a). The "true" values of the estimates table
are the scenario's parameters of the replaced instance (run
``--run-index``'s draws): for a record of ``ginscal run`` the real ones, for
a real test whatever the scenario says. A record that does not fit the
scenario is a one-line error, exit status 2.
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
                        help="the recorded outputs (.csv with a header 'name [unit]', or .parquet)")
    parser.add_argument("--instance", default="gins", metavar="NAME",
                        help="the scenario instance the record replaces (default: gins)")


def run(args) -> int:
    """Read and check the record, then run the scenario with it as ``ginscal run`` does."""
    from ..cosim.recorded import RecordError, read_record, with_record

    def prepare(scenario):
        try:
            record = read_record(args.gins, scenario, args.instance)
        except RecordError as error:
            raise CommandError(str(error)) from None
        print(f"ginscal: {args.instance} played back from {args.gins} ({len(record.time)} samples)",
              file=sys.stderr)
        return with_record(scenario, args.instance, record), {args.instance: record}

    return run_command.run(args, prepare)
