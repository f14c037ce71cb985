"""Several scenario files, or a file with a ``sweep:`` section, for ``ginscal mc`` and ``ginscal run``.

::

    ginscal mc A.yaml B.yaml C.yaml -o OUTDIR [--runs N] [--set PATH=VALUE ...] [--resume] ...
    ginscal mc SWEEP.yaml -o OUTDIR ...
    ginscal run A.yaml B.yaml -o OUTDIR [--run-index K] ...

``mc``: every scenario's Monte Carlo batch (its own ``monte_carlo``
section, or --runs), on one Dask cluster (:mod:`ginscal.orchestrator.montecarlo.multi`);
one folder per file, ``OUTDIR/<file stem>/`` (OUTDIR itself for one sweep
file), one folder per sweep point below its file's, ``point-iii/``. Then
``OUTDIR/comparison.csv``/``.md``/``.png`` over every batch (several
files), and ``sweep.csv``/``.md`` with ``sweep_<estimator>.png`` in each
sweep's folder (:mod:`ginscal.orchestrator.montecarlo.comparison`).
``--resume`` continues every batch as it does one. ``run``: each file (each
point) once, into the same folders. ``--set`` applies to every file.

A file that does not load, a batch that cannot run or whose runs fail does
not stop the others: each is one line ``ginscal: error: LABEL: why`` at the
end, and the exit status is 1 (2 for a command line that cannot work:
two files of one stem).
"""
from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path
from typing import Callable

from .common import CommandError, backend_problem, ensure_fmus, fail, warn


def wants_many(paths: list[str], sets=()) -> bool:
    """Whether ``paths`` need this module: several files, or one with a sweep (its own or by ``--set sweep...``)."""
    from ..scenario.sweep import has_sweep

    return len(paths) > 1 or has_sweep(paths[0], sets)


def _folders(paths: list[str], out: Path) -> list[Path]:
    stems = [Path(p).stem for p in paths]
    twice = next((s for s in stems if stems.count(s) > 1), None)
    if twice is not None:
        raise CommandError(f"two scenario files are named {twice!r}: their folders would clash under {out}/")
    return [out / s for s in stems] if len(paths) > 1 else [out]


def _expand(args, defaults: Callable | None):
    """The batch items of every file (their problems as items), and the sweeps (folder, title, labels, paths)."""
    from ..montecarlo.multi import BatchItem
    from ..scenario import ScenarioError
    from ..scenario.sweep import load_file_scenarios

    out = Path(args.output) if args.output else Path("out") / (
        f"{Path(args.scenario[0]).stem}-{args.command}" if len(args.scenario) == 1 else f"batch-{args.command}")
    items, sweeps = [], []
    for path, folder in zip(args.scenario, _folders(args.scenario, out)):
        stem = Path(path).stem
        try:
            file = load_file_scenarios(path, args.set)
        except ScenarioError as error:
            items.append(BatchItem(stem, folder, problem=str(error)))
            continue
        for warning in file.scenarios[0].warnings:
            warn(warning)
        points = file.points or (None,)
        labels = []
        for scenario, point in zip(file.scenarios, points):
            where = folder / point.label if point else folder
            label = (f"{stem}/{point.label}" if len(args.scenario) > 1 else point.label) if point else stem
            labels.append(label)
            values = dict(point.values) if point else {}
            problem, runs, every = backend_problem(scenario, args.backend), None, None
            if problem is None and defaults is not None and scenario.random is None:
                problem = f"{scenario.source}: random: a Monte Carlo batch needs a 'random' section"
            elif problem is None and defaults is not None:
                try:
                    runs, every = defaults(args, scenario, where)
                except ValueError as error:  # an unreadable batch.json
                    problem = str(error)
                if problem is None and runs is None:
                    problem = "give the number of runs: --runs N (or a monte_carlo section)"
            items.append(BatchItem(label, where, scenario, problem, runs, every, values,
                                   stem if point else None))
        if file.points:
            sweeps.append((folder, file.scenarios[0].name.rsplit("-point-", 1)[0], labels,
                           list(file.points[0].values)))
    return out, items, sweeps


def _report_failures(failures: dict[str, str]) -> int:
    for label, why in failures.items():
        fail(f"{label}: {why}", 1)
    return 1 if failures else 0


def run_mc(args: argparse.Namespace, defaults: Callable) -> int:
    """``ginscal mc`` of several files or a sweep (see the module docstring)."""
    from ..montecarlo.comparison import comparison_rows, write_comparison, write_sweep
    from ..montecarlo.multi import run_batches

    if any(getattr(args, name, None) for name in ("rerun_save", "rerun_spawn", "rerun_connect", "rerun_serve")):
        raise CommandError("--rerun-* show one batch: give one scenario file without a sweep")
    out, items, sweeps = _expand(args, defaults)
    runnable = [i for i in items if i.problem is None]
    print(f"{len(items)} batches ({len(runnable)} runnable, {sum(i.runs for i in runnable)} runs) -> {out}/",
          file=sys.stderr)
    outcomes = run_batches(
        items, workers=args.workers, scheduler=args.scheduler, backend=args.backend, retries=args.retries,
        resume=args.resume, figures=not args.no_figures, prepare=(lambda s: ensure_fmus(s, build=not args.no_build)) if args.backend == "fmu"
        else None, report=lambda line: print(line, file=sys.stderr))
    failures = {o.item.label: o.failure for o in outcomes if o.failure}
    written = []
    for folder, title, labels, swept in sweeps:
        mine = [o for o in outcomes if o.item.label in labels]
        rows = comparison_rows([(o.item.label, o.item.out_dir, o.item.values) for o in mine])
        written += write_sweep(folder, title, rows, {k: v for k, v in failures.items() if k in labels}, swept)
    if len(args.scenario) > 1:
        rows = comparison_rows([(o.item.label, o.item.out_dir, o.item.values) for o in outcomes])
        written += write_comparison(out, rows, failures)
    done = sum(1 for o in outcomes if o.failure is None)
    print(f"{done} of {len(outcomes)} batches complete" + (f"; wrote {', '.join(str(p) for p in written)}"
                                                           if written else ""))
    return _report_failures(failures)


def run_each(args: argparse.Namespace, run_one: Callable[[argparse.Namespace], int]) -> int:
    """``ginscal run`` of several files or a sweep: each scenario once (``run_one`` on a copy of ``args``)."""
    _, items, _ = _expand(args, None)
    failures: dict[str, str] = {item.label: item.problem for item in items if item.problem}
    for item in items:
        if item.problem:
            continue
        one = copy.copy(args)
        one.scenario_object, one.output = item.scenario, str(item.out_dir)
        print(f"{item.label} -> {item.out_dir}/", file=sys.stderr)
        status = run_one(one)
        if status >= 128:  # a signal: stop here
            return status
        if status:
            failures[item.label] = f"exit status {status} (its error is above)"
    return _report_failures(failures)
