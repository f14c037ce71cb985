"""``ginscal validate SCENARIO.yaml``: check a scenario file and say what it holds."""
from __future__ import annotations

import argparse

from .common import CommandError, add_set_argument, load


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Validate a scenario file."
    parser.add_argument("scenario", metavar="SCENARIO.yaml")
    add_set_argument(parser)


def run(args) -> int:
    """Load the scenario and print one line on what it holds."""
    from ..scenario import ScenarioError
    from ..scenario.sweep import load_file_scenarios

    s = load(args.scenario, args.set)
    try:
        points = load_file_scenarios(args.scenario, args.set).points
    except ScenarioError as error:  # a sweep point that does not resolve
        raise CommandError(str(error)) from None
    random = f", {len(s.random.normal) + len(s.random.seeds) + len(s.random.uniform) + len(s.random.fixed)} drawn parameters" if s.random else ""
    print(f"{args.scenario}: valid: {s.name}, {len(s.instances)} instances, "
          f"{len(s.connections)} connections, {s.n_steps} steps of {s.step:g} s{random}"
          + (f", a sweep of {len(points)} points" if points else ""))
    return 0
