"""Several Monte Carlo batches on one Dask cluster: the scenarios of a batch of files, or a sweep's points.

:func:`run_batches` runs the batch of each :class:`BatchItem` in turn, each
with its own scenario, runs and record interval, in its own folder, with
:func:`~.batch.run_batch` — resumable like one batch. One local cluster
(:data:`~.execution.WORKER_CONFIG`, one thread per worker) is started for
them all, unless a ``scheduler`` is given or ``workers`` is 0; each batch
then uses it by its address; one figure pool (:mod:`.drawing`) draws the
figures of them all. An item that cannot run (a scenario that does
not load, a folder that cannot be used, FMUs that are not built) or whose
runs fail is reported in one line and the others still run.

A stop (Ctrl-C, SIGTERM: KeyboardInterrupt) ends them all as it ends one
batch: the local workers start with SIGINT ignored (a terminal sends it to
the whole process group) and are killed at once, the cluster is closed
without waiting for them, the figure pool is shut down before this
function returns; the finished run files of every batch stay.
"""
from __future__ import annotations

import contextlib
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from .batch import MonteCarloResult, run_batch
from .drawing import close_pool, figure_pool
from .execution import DEFAULT_SCHEDULER_TIMEOUT, WORKER_CONFIG, _kill_local_workers, _sigint_ignored_in_children, _silence_teardown_logs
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
    result: MonteCarloResult | None = None
    failure: str | None = None


def failure_line(result: MonteCarloResult) -> str | None:
    """One line for a batch whose runs did not all finish, or None."""
    missing = result.runs - len(result.finished)
    if not missing:
        return None
    first = next(iter(result.failed.items()), None)
    why = f" (run {first[0]}: {first[1]})" if first else ""
    return f"{missing} of {result.runs} runs did not finish{why}"


def described(item: BatchItem) -> str:
    """The item's label with a sweep point's values: ``point-000 (v0_east=-1000 ft/s)``."""
    if not item.values:
        return item.label
    return f"{item.label} (" + ", ".join(f"{path.rsplit('.', 1)[-1]}={' '.join(str(value).split())}"
                                        for path, value in item.values.items()) + ")"


@contextlib.contextmanager
def shared_cluster(workers: int | None, scheduler: str | None) -> Iterator[tuple[str | None, Any]]:
    """(the scheduler address every batch uses, the LocalCluster or None): ``scheduler``, a local cluster's,
    or None (``workers`` 0). On a stop its workers are killed and it is closed without waiting for them."""
    if scheduler is not None or workers == 0:
        yield scheduler, None
        return
    import dask
    from distributed import LocalCluster

    with dask.config.set(WORKER_CONFIG), _sigint_ignored_in_children():  # the workers ignore SIGINT
        cluster = LocalCluster(n_workers=workers, processes=True, threads_per_worker=1,
                               dashboard_address="127.0.0.1:0", env=THREAD_ENVIRONMENT,
                               silence_logs=logging.CRITICAL)
    try:
        yield cluster.scheduler_address, cluster
    except BaseException:
        _silence_teardown_logs()
        _kill_local_workers(cluster)
        with contextlib.suppress(Exception):  # the workers are dead: nothing left to wait for
            cluster.close(timeout=1)
        raise
    else:
        cluster.close()


def run_batches(items: list[BatchItem], *, workers: int | None = None, scheduler: str | None = None,
                backend: str = "fmu", retries: int = 2, resume: bool = False, figures: bool = True,
                scheduler_timeout: float = DEFAULT_SCHEDULER_TIMEOUT,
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
    pool = figure_pool() if figures else None  # before the cluster's threads: forked from this process
    try:
        with shared_cluster(workers, scheduler) as (address, cluster):
            for n, outcome in enumerate(runnable, start=1):
                item = outcome.item
                report(f"[{n}/{len(runnable)}] {described(item)}: {item.runs} runs -> {item.out_dir}/")
                try:
                    if prepare is not None:
                        prepare(item.scenario)
                    outcome.result = run_batch(
                        item.scenario, item.out_dir, item.runs, workers=0 if address is None else None,
                        scheduler=address, scheduler_timeout=scheduler_timeout, backend=backend, retries=retries,
                        record_every=item.record_every, resume=resume, figures=figures, cluster=cluster,
                        drawing=pool)
                except (ValueError, OSError, RuntimeError) as error:  # BatchError, FmuNotAvailable, ...
                    outcome.failure = " ".join(str(error).split()) or type(error).__name__
                else:
                    outcome.failure = failure_line(outcome.result)
                report(f"[{n}/{len(runnable)}] {described(item)}: " + (
                    f"failed: {outcome.failure}" if outcome.failure
                    else f"{len(outcome.result.finished)} runs finished ({len(outcome.result.ran)} run now)"))
    finally:
        close_pool(pool, stopped=sys.exc_info()[0] is not None)
    return outcomes

