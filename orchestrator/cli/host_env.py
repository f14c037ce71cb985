"""``ginscal host-env [--format sh|env]`` (:mod:`ginscal.orchestrator.export.hostenv`)."""
from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Print LD_PRELOAD, PYTHONHOME and PYTHONPATH for FMI hosts that load a plain "
                          "pythonfmu binary. ginscal's own FMUs need none of them: their loader starts this "
                          "machine's Python by itself (override: GINSCAL_PYTHON, GINSCAL_LIBPYTHON; docs/hosts.md).")
    parser.add_argument("--format", choices=("sh", "env"), default="sh",
                        help="sh: `export NAME=value` lines with a comment, for eval (default); "
                             "env: bare NAME=value lines, for env files")


def run(args) -> int:
    """Print the environment lines; ``--format env`` for plain NAME=value lines."""
    from ...fmus.native import NativeLoaderError
    from ..export.hostenv import NOTE, format_lines, host_environment

    try:
        env = host_environment()
    except NativeLoaderError as exc:
        print(f"ginscal host-env: {exc}", file=sys.stderr)
        return 1
    if args.format == "sh":
        print(NOTE)
    print("\n".join(format_lines(env, args.format)))
    return 0
