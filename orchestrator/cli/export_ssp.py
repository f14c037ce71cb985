"""``ginscal export-ssp SCENARIO.yaml -o SYSTEM.ssp [--run K]`` (:mod:`ginscal.orchestrator.export.ssp`)."""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import ensure_fmus, fail, load


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``export-ssp`` arguments to ``parser``."""
    parser.description = ("Export a scenario as an SSP 1.0 archive (SystemStructure.ssd, one parameter "
                          "set in SI, the FMUs with their native loader) for ecos, libcosim and other masters.")
    parser.add_argument("scenario", metavar="SCENARIO.yaml")
    parser.add_argument("-o", "--output", metavar="SYSTEM.ssp", required=True, type=Path,
                        help="the archive to write")
    parser.add_argument("--run", type=int, default=None, metavar="K",
                        help="export the drawn values of Monte Carlo run K (default: the scenario's own values)")


def run(args) -> int:
    """``ginscal export-ssp``: build stale built-in FMUs, export, print a summary."""
    from ..export.ssp import export_ssp, parameter_set_name, parameter_values
    from ..scenario.builtin_fmus import FmuNotAvailable

    scenario = load(args.scenario)
    if args.run is not None and args.run < 0:
        return fail(f"--run must be >= 0, got {args.run}")
    try:
        ensure_fmus(scenario, build=True)
        path = export_ssp(scenario, args.output, args.run)
    except FmuNotAvailable as error:
        return fail(str(error))
    analyses = [n for n, spec in scenario.instances.items() if spec.is_analysis]
    if analyses:
        print(f"note: {', '.join(analyses)} left out: analyses are not FMUs (they run on a run's recording)")
    scenario = scenario.cosim_only()
    n_parameters = sum(len(v) for v in parameter_values(scenario, args.run).values())
    print(f"wrote {path}: {len(scenario.instances)} components, {len(scenario.connections)} connections, "
          f"parameter set {parameter_set_name(scenario, args.run)!r} ({n_parameters} parameters, SI), "
          f"{scenario.start:g} s to {scenario.stop:g} s, step {scenario.step:g} s")
    return 0
