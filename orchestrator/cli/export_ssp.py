"""``ginscal export-ssp SCENARIO.yaml -o SYSTEM.ssp [--run-index K]`` (:mod:`ginscal.orchestrator.export.ssp`).

``--run-index`` is ``ginscal run``'s option, with its default (0): the archive
holds the parameters ``ginscal run`` uses, run 0's draws included. The old
``--run K`` still works, as argparse's abbreviation of ``--run-index``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import add_set_argument, ensure_fmus, fail, load


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``export-ssp`` arguments to ``parser``."""
    parser.description = ("Export a scenario as an SSP 1.0 archive (SystemStructure.ssd, one parameter "
                          "set in SI, the FMUs with their native loader) for ecos, libcosim, OMSimulator and other masters.")
    parser.add_argument("scenario", metavar="SCENARIO.yaml")
    add_set_argument(parser)
    parser.add_argument("-o", "--output", metavar="SYSTEM.ssp", required=True, type=Path,
                        help="the archive to write")
    parser.add_argument("--run-index", type=int, default=0, metavar="K",
                        help="export the parameters of run K, its draws included, as `ginscal run --run-index K` "
                             "uses them (default 0)")


def run(args) -> int:
    """``ginscal export-ssp``: build stale built-in FMUs, export, print a summary."""
    from ..export.ssp import export_ssp, parameter_set_name, parameter_values
    from ..scenario.builtin_fmus import FmuNotAvailable

    scenario = load(args.scenario, args.set)
    if args.run_index < 0:
        return fail(f"--run-index must be >= 0, got {args.run_index}")
    try:
        ensure_fmus(scenario, build=True)
        path = export_ssp(scenario, args.output, args.run_index)
    except FmuNotAvailable as error:
        return fail(str(error))
    analyses = [n for n, spec in scenario.instances.items() if spec.is_analysis]
    if analyses:
        print(f"note: {', '.join(analyses)} left out: analyses are not FMUs (they run on a run's recording)")
    scenario = scenario.cosim_only()
    n_parameters = sum(len(v) for v in parameter_values(scenario, args.run_index).values())
    print(f"wrote {path}: {len(scenario.instances)} components, {len(scenario.connections)} connections, "
          f"parameter set {parameter_set_name(scenario, args.run_index)!r} ({n_parameters} parameters, SI), "
          f"{scenario.start:g} s to {scenario.stop:g} s, step {scenario.step:g} s")
    return 0
