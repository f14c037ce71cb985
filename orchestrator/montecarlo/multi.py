"""Several Monte Carlo batches on one Dask cluster: the scenarios of a batch of files, or a sweep's points.

:func:`run_batches` runs the batch of each :class:`BatchItem` in turn, each
with its own scenario, runs and record interval, in its own folder, with
:func:`~.batch.run_batch` — resumable like one batch. One local cluster
(:data:`~.execution.WORKER_CONFIG`, one thread per worker) is started for
them all, unless a ``scheduler`` is given or ``workers`` is 0; each batch
then uses it by its address. An item that cannot run (a scenario that does
not load, a folder that cannot be used, FMUs that are not built) or whose
runs fail is reported in one line and the others still run.
"""
from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from .batch import BatchResult, run_batch
from .execution import WORKER_CONFIG
from .worker import THREAD_ENVIRONMENT


@dataclass(frozen=True)
class BatchItem:
    """One batch to run: a label, its folder, its scenario (or why there is none) and its sizes.

    Attributes
    ----------
    label : how the tables name it (``A`` for ``A.yaml``, ``S/point-003`` for a sweep's point).
    out_dir : its folder.
    scenario : the scenario, or None when ``problem`` says why it cannot run.
    problem : one line, or None.
    runs, record_every : the batch's size and record interval [s] (None when ``problem``).
    values : the swept values of a sweep's point (path → value as in the file), else empty.
    sweep : the label of the sweep it belongs to (its file's), or None.
    """

    label: str
    out_dir: Path
    scenario: Any = None
    problem: str | None = None
    runs: int | None = None
    record_every: float | None = None
    values: dict[str, Any] = field(default_factory=dict)
    sweep: str | None = None


@dataclass
class ItemOutcome:
    """What became of one item: its batch result, and the one-line failure if any."""

    item: BatchItem
    result: BatchResult | None = None
    failure: str | None = None


def failure_line(result: BatchResult) -> str | None:
    """One line for a batch whose runs did not all finish, or None."""
    missing = result.runs - len(result.finished)
    if not missing:
        return None
    first = next(iter(result.failed.items()), None)
    why = f" (run {first[0]}: {first[1]})" if first else ""
    return f"{missing} of {result.runs} runs did not finish{why}"


@contextlib.contextmanager
def shared_cluster(workers: int | None, scheduler: str | None) -> Iterator[str | None]:
    """The scheduler address every batch uses: ``scheduler``, a local cluster's, or None (``workers`` 0)."""
    if scheduler is not None or workers == 0:
        yield scheduler
        return
    import dask
    from distributed import LocalCluster

    with dask.config.set(WORKER_CONFIG):
        cluster = LocalCluster(n_workers=workers, processes=True, threads_per_worker=1,
                               dashboard_address="127.0.0.1:0", env=THREAD_ENVIRONMENT,
                               silence_logs=logging.CRITICAL)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def run_batches(items: list[BatchItem], *, workers: int | None = None, scheduler: str | None = None,
                backend: str = "fmu", retries: int = 2, resume: bool = False, figures: bool = True,
                prepare: Callable[[Any], None] | None = None,
                report: Callable[[str], None] = lambda line: None) -> list[ItemOutcome]:
    """Run the batch of every item that can run, on one cluster; the outcome of each, in order.

    ``workers`` None: one per core; 0: every batch in this process.
    ``prepare(scenario)`` is called before an item's batch (e.g. to build its
    FMUs); the exceptions it and :func:`~.batch.run_batch` raise for an
    item that cannot run (``ValueError`` and its subclasses, ``OSError``,
    ``RuntimeError``) make that item's failure line. ``report`` gets a line
    as each item starts and ends.
    """
    import os

    outcomes = [ItemOutcome(item, failure=item.problem) for item in items]
    runnable = [o for o in outcomes if o.failure is None]
    if not runnable:
        return outcomes
    if workers is None and scheduler is None:
        workers = os.cpu_count() or 1
    with shared_cluster(workers, scheduler) as address:
        for n, outcome in enumerate(runnable, start=1):
            item = outcome.item
            report(f"[{n}/{len(runnable)}] {item.label}: {item.runs} runs -> {item.out_dir}/")
            try:
                if prepare is not None:
                    prepare(item.scenario)
                outcome.result = run_batch(
                    item.scenario, item.out_dir, item.runs, workers=0 if address is None else None,
                    scheduler=address, backend=backend, retries=retries, record_every=item.record_every,
                    resume=resume, figures=figures)
            except (ValueError, OSError, RuntimeError) as error:  # BatchError, FmuNotAvailable, ...
                outcome.failure = " ".join(str(error).split()) or type(error).__name__
            else:
                outcome.failure = failure_line(outcome.result)
            report(f"[{n}/{len(runnable)}] {item.label}: " + (f"failed: {outcome.failure}" if outcome.failure
                   else f"{len(outcome.result.finished)} runs finished ({len(outcome.result.ran)} run now)"))
    return outcomes

