"""``ginscal run SCENARIO.yaml``: one run, its result files and its estimates table.

Ctrl-C or SIGTERM asks the master to stop at its next communication point;
the files are written, marked failed, and the exit status is 128 + N; a
second signal ends the command at once.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from .common import (add_backend_argument, add_set_argument, backend_problem, ensure_fmus, fail, load,
                     output_problem, signals_received)
from .rerun_options import add_rerun_arguments, sinks_from_args


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("Run a scenario once; write signals.parquet, scenario.resolved.yaml, "
                          "summary.json (and estimates.*).")
    parser.add_argument("scenario", metavar="SCENARIO.yaml", nargs="+",
                        help="one or several scenario files (several, or a sweep: each once, one folder each)")
    add_set_argument(parser)
    parser.add_argument("-o", "--output", metavar="OUTDIR", help="output folder (default: out/<scenario name>)")
    add_backend_argument(parser)
    parser.add_argument("--run-index", type=int, default=0, metavar="K",
                        help="which draw of the scenario's random parameters (default 0)")
    parser.add_argument("--no-build", action="store_true",
                        help="refuse missing or out-of-date built-in FMUs instead of building them")
    parser.add_argument("--report", action="store_true",
                        help="also write report.md and its figures (estimates, fit, residuals, weakest "
                             "directions; docs/design.md §4a)")
    add_rerun_arguments(parser)


MISFIT_STATUS = 4
"""Exit status of a run or record that does not fit the scenario's model (docs/guarantees.md)."""


def sigma_lines(scenario, table, parameters=None) -> list[str]:
    """What the σ column of each estimator's table means, then a blank line.

    The text is the model's ``sigma_meaning_of(instance parameters)`` where it has one (the meaning
    depends on the scenario's noise, e.g. the batch estimator's, docs/design.md §4c), else its
    ``sigma_meaning``; ``parameters`` is instance → resolved parameters (the run's), the scenario's
    run 0 when not given or empty. Instances of one model with the same meaning share a line.
    """
    from ...components import MODELS

    resolved = parameters or scenario.resolved_parameters(0)
    by_meaning: dict[tuple[str, str], list[str]] = {}
    for instance in dict.fromkeys(row.instance for row in table):
        model = scenario.instances[instance].model
        cls = MODELS.get(model)      # a model loaded from an .fmu file is not in MODELS and says nothing of its σ
        if cls is None:
            continue
        meaning_of = getattr(cls, "sigma_meaning_of", None)
        meaning = meaning_of(resolved.get(instance, {})) if meaning_of else cls.sigma_meaning
        if meaning:
            by_meaning.setdefault((model, meaning), []).append(instance)
    lines = [f"σ of {', '.join(instances)} ({model}): {meaning}." for (model, meaning), instances in by_meaning.items()]
    return lines + [""] if lines else []


def run(args, prepare=None) -> int:
    """Run the scenario once (run index ``--run-index``), write its files, print its estimates.

    ``prepare(scenario) -> (scenario, recorded)``, if given, changes the scenario before the run and
    names the instances played back from records (``ginscal calibrate``; :class:`~..cosim.master.Master`).
    """
    from ..cosim.instance import InstanceFailure
    from ..cosim.records import make_master
    from ..cosim.progress import ProgressSink
    from ..results.estimates import estimates, estimates_markdown
    from ..results.files import write_results
    from ..results.fit import judge
    from ..scenario.builtin_fmus import FmuNotAvailable

    from .batches import run_each, wants_many

    if getattr(args, "scenario_object", None) is not None:  # one of several (cli.batches.run_each)
        scenario = args.scenario_object
    elif wants_many(args.scenario, args.set):
        return run_each(args, run)
    else:
        args.scenario = args.scenario[0]
        scenario = load(args.scenario, args.set)
    if args.run_index < 0:
        return fail(f"--run-index must be >= 0, got {args.run_index}")
    model_scenario = scenario  # before a record replaces an instance: the report's replay and bound
    scenario, recorded = prepare(scenario) if prepare else (scenario, None)
    problem = backend_problem(scenario, args.backend)
    if problem:
        return fail(problem)
    out_dir = Path(args.output) if args.output else Path("out") / scenario.name
    problem = output_problem(out_dir)
    if problem:
        return fail(problem)
    started = time.perf_counter()
    try:
        sinks = [ProgressSink(sys.stderr), *sinks_from_args(args, "run")]
    except ValueError as error:  # RerunOptionError: an output that cannot work here
        return fail(str(error))
    try:
        if args.backend == "fmu":
            ensure_fmus(scenario, build=not args.no_build)
        with make_master(scenario, args.backend, recorded) as master, signals_received(master.request_stop) as signals:
            result = master.run(args.run_index, sinks)
    except FmuNotAvailable as error:
        return fail(str(error))
    except InstanceFailure as error:
        return fail(f"instance {error.instance} failed at instantiation: {error.message}", 1)
    source = getattr(args, "record_source", None) or f"run {args.run_index} of {scenario.source}"
    bad = judge(result, source) if result.ok else None
    truth = getattr(args, "truth_values", None)
    try:
        paths = write_results(result, out_dir, truth=truth)
        if (getattr(args, "report", False) or getattr(args, "always_report", False)) and len(result.time) > 1 \
                and (result.ok or result.misfit):
            from ..results.report import write_report
            from .report_inputs import report_inputs
            paths.update(write_report(result, out_dir, report_inputs(result, model_scenario, args.backend),
                                      truth=truth))
    except OSError as error:
        return fail(f"cannot write results to {out_dir}: {error.strerror or error}", 1)
    table = estimates(result, truth)
    if table or result.failures:
        for line in sigma_lines(result.scenario, table, result.parameters):
            print(line)
        print(estimates_markdown(table, result.failures))
    print(f"wrote {', '.join(sorted(p.name for p in paths.values()))} to {out_dir}/")
    simulated = result.time[-1] - result.time[0] if len(result.time) else 0.0
    print(f"simulated {simulated:g} s in {result.wall_time:.2f} s wall time "
          f"({args.backend} backend; {time.perf_counter() - started:.2f} s with setup and files)")
    if bad is not None:  # the whole run, its files written (status misfit): one line, exit 4
        return fail(result.failure.message, MISFIT_STATUS)
    if not result.ok:
        return fail(str(result.failure), 128 + signals[0] if signals else 1)
    if result.failures:  # estimators that failed while the others ran on: one line each, exit 1
        for failure in result.failures:
            fail(f"{failure}; the other instances ran to the end (estimates.md, summary.json)", 1)
        return 1
    for sink in sinks[1:]:  # --rerun-serve: keep the servers up for late viewers until Ctrl-C
        sink.serve_forever()
    return 0
