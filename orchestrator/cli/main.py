"""The ``ginscal`` argument parser, with every subcommand named, and the one-line error policy."""
from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

from ...fmus import build as build_fmus
from ... import __version__
from . import calibrate, export_ssp, host_env, info, mc, observability, run, validate
from .common import CommandError, check_output, fail, warn

SUBCOMMANDS = (
    ("run", run, "run a scenario once and write its result files"),
    ("validate", validate, "check a scenario file"),
    ("mc", mc, "run a scenario's Monte Carlo batch on Dask workers and summarize it"),
    ("observability", observability, "compute the Cramér-Rao bound of a scenario's test, without Monte Carlo"),
    ("calibrate", calibrate, "calibrate a recorded test: its GINS outputs against the scenario's estimators"),
    ("export-ssp", export_ssp, "export a scenario as an SSP 1.0 archive for third-party FMI masters"),
    ("build-fmus", build_fmus, "build the co-simulation FMUs"),
    ("host-env", host_env, "print the environment (LD_PRELOAD, PYTHONHOME, PYTHONPATH) a host loading a plain "
                           "pythonfmu binary needs; ginscal's own FMUs need none"),
    ("info", info, "list the models, or one model's variables with units, defaults and ranges"),
)
"""Name, module (with ``add_arguments(parser)`` and ``run(args) -> int``) and help of each subcommand."""
FILE_OUTPUT = {"export-ssp"}
"""The commands whose ``-o`` names a file (the others': a folder)."""


class _Parser(argparse.ArgumentParser):
    """argparse with ginscal's one-line errors: ``ginscal: error: COMMAND: what is wrong (see --help)``."""

    def error(self, message: str):
        command = self.prog.removeprefix("ginscal").strip()
        help_ = f"{self.prog} --help"
        raise CommandError(f"{command + ': ' if command else ''}{message} (see {help_})")


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` for the command: one line, no source line."""
    warn(f"{category.__name__}: {message} ({Path(filename).name}:{lineno})")


def build_parser() -> argparse.ArgumentParser:
    """The ``ginscal`` argument parser."""
    parser = _Parser(
        prog="ginscal", description="System-level calibration of a gimballed INS by co-simulation.")
    parser.add_argument("--version", action="version", version=f"ginscal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, module, help_ in SUBCOMMANDS:
        command = sub.add_parser(name, help=help_, description=help_)
        module.add_arguments(command)
        command.set_defaults(handler=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ginscal``; returns the exit status (:mod:`ginscal.orchestrator.cli`)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            try:
                args = build_parser().parse_args(argv)
            except SystemExit as exit_:  # argparse: --help or --version (0), already printed
                return int(exit_.code or 0)
            if getattr(args, "output", None) is not None:  # every -o, before anything runs (exit 2)
                check_output(args.output, "file" if args.command in FILE_OUTPUT else "folder")
            return args.handler(args)
        except CommandError as error:
            return fail(str(error), error.status)
        except KeyboardInterrupt:
            return fail("interrupted", 130)
        except BrokenPipeError:  # the reader of stdout has gone (`ginscal info | head`): not an error of ours
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
            return 128 + 13  # as if ended by SIGPIPE
        except Exception as error:  # a bug: one line, the traceback on request
            if os.environ.get("GINSCAL_TRACEBACK"):
                raise
            return fail(f"internal error: {type(error).__name__}: {error} "
                        f"(set GINSCAL_TRACEBACK=1 to see the traceback)", 3)
