"""``ginscal observability SCENARIO.yaml [-o OUTDIR]``: the Cramér–Rao bound of the test, without Monte Carlo.

For every instance whose parameters the scenario's estimators estimate (the
GINS), the posterior bound of its test with every noise of the GINS
(docs/design.md §4b, §4c) — computed by :mod:`ginscal.orchestrator.montecarlo.bound`
— is printed as a table (per parameter: prior, CRB σ at the end, CRB / prior,
the test duration to reach 10 % and 1 % of the prior, with and without the
prior), with the error budget (the bound with each noise source alone and
with all, the source limiting each parameter), the largest correlations, the
weakest parameter combinations and the condition number;
the files of :mod:`ginscal.orchestrator.montecarlo.bound_files` are written
into OUTDIR. No co-simulation is run and no FMU is needed. Exit status 2 when
the scenario has no estimator or its bound cannot be computed (one line).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from .common import CommandError, add_set_argument, fail, load, output_problem


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Compute the posterior Cramér-Rao bound of a scenario's calibration test with every "
                          "noise of the GINS, and its error budget (no Monte Carlo); write observability.json, "
                          ".csv, .md, observability_budget.csv and figures.")
    parser.add_argument("scenario", metavar="SCENARIO.yaml")
    parser.add_argument("-o", "--output", metavar="OUTDIR",
                        help="output folder (default: out/<scenario name>-observability)")
    parser.add_argument("--no-figures", action="store_true", help="write no PNG figures")
    add_set_argument(parser)


def run(args) -> int:
    """Compute the bound, print its table, write its files."""
    from ..cosim.progress import ProgressLine, clock
    from ..montecarlo.bound import scenario_bounds
    from ..montecarlo.bound_files import table, write_files

    scenario = load(args.scenario, args.set)
    out_dir = Path(args.output) if args.output else Path("out") / f"{scenario.name}-observability"
    problem = output_problem(out_dir)
    if problem:
        return fail(problem)
    line = ProgressLine(lines=1)
    started = time.perf_counter()

    def progress(done: float, what: str) -> None:
        if line.interactive:
            line.show(done, f"{scenario.name}: observability: {what} ... (wall {clock(line.wall())})")

    try:
        bounds = scenario_bounds(scenario, progress, budget=True)
    except ValueError as error:
        raise CommandError(f"{scenario.source}: no bound: {error}") from None
    finally:
        line.close()
    if not bounds:
        raise CommandError(f"{scenario.source}: no bound: no instance estimates another's parameters "
                           f"(an est_NAME/sigma_NAME output pair fed by an instance with parameter NAME)")
    wall = time.perf_counter() - started
    for b in bounds:
        print(table(scenario, b))
        print()
    try:
        paths = write_files(out_dir, scenario, bounds, wall, figures=not args.no_figures)
    except OSError as error:
        return fail(f"cannot write results to {out_dir}: {error.strerror or error}", 1)
    print(f"wrote {', '.join(p.name for p in paths)} to {out_dir}/")
    print(f"bound computed in {wall:.2f} s wall time ({time.perf_counter() - started:.2f} s with files)")
    return 0
