"""``ginscal validate SCENARIO.yaml``: check a scenario file and say what it holds."""
from __future__ import annotations

import argparse

from .common import add_set_argument, load


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Validate a scenario file."
    parser.add_argument("scenario", metavar="SCENARIO.yaml")
    add_set_argument(parser)


def run(args) -> int:
    """Load the scenario and print one line on what it holds."""
    s = load(args.scenario, args.set)
    random = f", {len(s.random.normal) + len(s.random.seeds)} drawn parameters" if s.random else ""
    print(f"{args.scenario}: valid: {s.name}, {len(s.instances)} instances, "
          f"{len(s.connections)} connections, {s.n_steps} steps of {s.step:g} s{random}")
    return 0
