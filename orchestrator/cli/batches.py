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

Each batch's NEES verdict lines are printed under its label (a sweep
point's with its values, ``point-000 (v0_east=-1000 ft/s)``), as ``ginscal
mc`` prints them for one. Ctrl-C or SIGTERM stops them all as it stops one
batch: exit 130 / 143, one line with the runs saved over every batch and
the command that continues them. ``--dry-run`` prints one line per batch
and their sum.

A file that does not load, a batch that cannot run or whose runs fail does
not stop the others: each is one line ``ginscal: error: LABEL: why`` at the
end, and the exit status is 1 (2 for a command line that cannot work:
two files of one stem).
"""
from __future__ import annotations

import argparse
import copy
import shlex
import signal
import sys
from pathlib import Path
from typing import Callable

from .common import CommandError, backend_problem, ensure_fmus, fail, signals_received, warn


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


def resume_command(args: argparse.Namespace, out: Path, many: bool = False) -> str:
    """The command line that continues the batches of ``args`` in ``out`` (every file, its --set options).

    ``many`` (several files or a sweep): with the --runs given, which a batch that never started (no
    ``batch.json`` yet) would not know otherwise.
    """
    paths = [args.scenario] if isinstance(args.scenario, str) else list(args.scenario)
    words = ["ginscal", "mc", *paths, "-o", str(out), "--resume"]
    words += ["--runs", str(args.runs)] if many and getattr(args, "runs", None) is not None else []
    for assignment in getattr(args, "set", None) or ():  # the batch's identity: without them the resume is refused
        words += ["--set", assignment]
    words += ["--scheduler", args.scheduler] if getattr(args, "scheduler", None) else []
    words += ["--backend", args.backend] if args.backend != "fmu" else []
    return " ".join(shlex.quote(w) for w in words)


def stop_line(signals: list[int], saved: int, total: int, command: str, batches: int = 1) -> tuple[str, int]:
    """The one line of a stopped batch (or of several: ``over B batches``) and the exit status (130 / 143)."""
    name = "SIGTERM" if signals[-1:] == [signal.SIGTERM] else "Ctrl-C"
    over = f" over {batches} batches" if batches > 1 else ""
    return (f"batch stopped by {name}: {saved} of {total} runs saved{over}; `{command}` continues the batch",
            128 + (signals[-1] if signals else signal.SIGINT))


def saved_runs(items) -> int:
    """Finished run files of the items' batches (run indices below each batch's size)."""
    from ..montecarlo.runs import RUNS_DIR, scan_runs

    return sum(sum(1 for k in scan_runs(i.out_dir / RUNS_DIR).finished if k < i.runs) for i in items)


def dry_run_mc(args: argparse.Namespace, defaults: Callable, estimate: Callable) -> int:
    """``ginscal mc --dry-run`` of several files or a sweep: a line per batch, then their sum; writes nothing.

    ``estimate(args, scenario, out_dir, runs, record_every)`` -> (todo, runs, cost) of one batch
    (:func:`ginscal.orchestrator.cli.mc.estimate`).
    """
    from ..cosim.progress import clock
    from ..montecarlo.multi import described

    out, items, _ = _expand(args, defaults)
    failures = {i.label: i.problem for i in items if i.problem}
    runnable = [i for i in items if i.problem is None]
    total_todo = total_runs = 0
    total_wall = total_disk = 0.0
    where = None
    print(f"dry run: {len(items)} batches ({len(runnable)} runnable) -> {out}/, {args.backend} backend")
    for item in runnable:
        try:
            if args.backend == "fmu":
                ensure_fmus(item.scenario, build=not args.no_build)
            todo, cost, where = estimate(args, item.scenario, item.out_dir, item.runs, item.record_every)
        except (ValueError, OSError, RuntimeError) as error:  # BatchError, FmuNotAvailable, ...
            failures[item.label] = " ".join(str(error).split()) or type(error).__name__
            continue
        total_todo, total_runs = total_todo + len(todo), total_runs + item.runs
        total_wall, total_disk = total_wall + cost.wall_seconds, total_disk + cost.disk_bytes
        print(f"  {described(item)}: {len(todo)} of {item.runs} runs to run, {item.scenario.n_steps} steps; "
              f"about {clock(cost.wall_seconds)} wall ({clock(cost.run_seconds)} per run), "
              f"{cost.disk_bytes / 1e6:.3g} MB in {item.out_dir / 'runs'}")
    if where is not None:
        print(f"total: {total_todo} of {total_runs} runs to run, about {clock(total_wall)} wall {where}, "
              f"about {total_disk / 1e6:.3g} MB of run files, plus the summaries")
    return _report_failures(failures) if failures else 0


def run_mc(args: argparse.Namespace, defaults: Callable) -> int:
    """``ginscal mc`` of several files or a sweep (see the module docstring).

    Ctrl-C or SIGTERM stops them all as it stops one batch: one line with the runs saved over every batch
    and the command that continues them, exit 130 / 143.
    """
    if any(getattr(args, name, None) for name in ("rerun_save", "rerun_spawn", "rerun_connect", "rerun_serve")):
        raise CommandError("--rerun-* show one batch: give one scenario file without a sweep")
    out, items, sweeps = _expand(args, defaults)
    runnable = [i for i in items if i.problem is None]
    print(f"{len(items)} batches ({len(runnable)} runnable, {sum(i.runs for i in runnable)} runs) -> {out}/",
          file=sys.stderr)
    with signals_received() as signals:  # Ctrl-C and SIGTERM alike: KeyboardInterrupt, as for one batch
        try:
            return _run_and_compare(args, out, items, sweeps)
        except KeyboardInterrupt:
            message, status = stop_line(signals, saved_runs(runnable), sum(i.runs for i in runnable),
                                        resume_command(args, out, many=True), len(runnable))
            return fail(message, status)


def _run_and_compare(args: argparse.Namespace, out: Path, items: list, sweeps: list) -> int:
    """The batches of ``items``, each one's verdict lines, the sweep and comparison files (:func:`run_mc`)."""
    from ..montecarlo.comparison import comparison_rows, write_comparison, write_sweep
    from ..montecarlo.multi import described, run_batches
    from ..montecarlo.summary import SUMMARY_CSV
    from ..montecarlo.verdict import verdict_lines

    outcomes = run_batches(
        items, workers=args.workers, scheduler=args.scheduler, backend=args.backend, retries=args.retries,
        resume=args.resume, figures=not args.no_figures, scheduler_timeout=args.scheduler_timeout,
        prepare=(lambda s: ensure_fmus(s, build=not args.no_build)) if args.backend == "fmu" else None,
        report=lambda line: print(line, file=sys.stderr, flush=True))
    failures = {o.item.label: o.failure for o in outcomes if o.failure}
    for o in outcomes:  # each batch's verdict lines, as `ginscal mc` prints them for one
        if o.result is not None and (o.item.out_dir / SUMMARY_CSV).is_file():
            print(f"{described(o.item)}: {len(o.result.finished)} of {o.item.runs} runs finished "
                  f"in {o.result.wall_time:.1f} s wall time")
            for line in verdict_lines(o.item.out_dir / SUMMARY_CSV):
                print(f"  {line}")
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
