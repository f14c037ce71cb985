"""What a Monte Carlo worker process does: one reusable master, one run per task.

:func:`run_one` is the task the batch submits (to Dask workers, or called
in-process for ``--workers 0``). The first task of a worker process builds a
:class:`~ginscal.orchestrator.cosim.master.Master` (instantiating the FMUs there)
and keeps it in :data:`_MASTERS`; every later task of the same batch resets
and reuses it (fmi2Reset; a new instantiation costs much more
and, with pythonfmu, adds an entry to ``sys.path`` each time; docs/performance.md). A task returns
a :class:`~ginscal.orchestrator.results.recording.Recording` with the recorded
signals already decimated and without its scenario, so that little travels
back to the client.
"""
from __future__ import annotations

import dataclasses
import time as _time
from dataclasses import dataclass

import numpy as np

from .. import SINGLE_THREAD_BLAS
from ..cosim.master import Master
from ..cosim.records import make_master
from ..results.fit import judge
from ..results.recording import Recording
from ..scenario import Scenario
from .runs import decimation

THREAD_ENVIRONMENT = SINGLE_THREAD_BLAS
"""Set in every local worker process before numpy loads: one BLAS thread per worker."""


@dataclass(frozen=True)
class BatchJob:
    """What every task of a batch needs (sent with each task).

    Attributes
    ----------
    scenario : the validated scenario.
    backend : "fmu", "direct" or "record" (:mod:`~ginscal.orchestrator.cosim.records`: the record master keeps
        records and gain sequences between the runs of its process).
    scenario_hash : :func:`~ginscal.orchestrator.montecarlo.identity.scenario_hash` of it (the cache key).
    record_every : record interval [s] of the run files.
    """

    scenario: Scenario
    backend: str
    scenario_hash: str
    record_every: float


class WorkerSetupError(RuntimeError):
    """The worker could not build its master (e.g. an FMU missing or stale): every run would fail so."""


_MASTERS: dict[tuple[str, str], Master] = {}
"""(scenario hash, backend) → the master of this process (at most one is kept)."""


def worker_master(job: BatchJob) -> Master:
    """This process's master for ``job``, built on first use and then reused."""
    key = (job.scenario_hash, job.backend)
    master = _MASTERS.get(key)
    if master is None:
        for old in _MASTERS.values():
            old.close()
        _MASTERS.clear()
        master = _MASTERS[key] = make_master(job.scenario, job.backend)
    return master


def run_one(job: BatchJob, run_index: int) -> Recording:
    """Run ``run_index`` of the batch in this process; the signals decimated to ``job.record_every``."""
    started = _time.perf_counter()
    try:
        master = worker_master(job)
    except Exception as error:
        raise WorkerSetupError(f"{type(error).__name__}: {' '.join(str(error).split())}") from None
    result = master.run(run_index)
    if result.ok:  # the goodness of fit on the full-rate signals: a misfit is a failed run (status misfit)
        judge(result, f"run {run_index} of {job.scenario.source}")
    rows = decimation(len(result.time), job.scenario.step, job.record_every) if result.ok else []
    return dataclasses.replace(result, time=result.time[rows], values=np.ascontiguousarray(result.values[rows]),
                               parameters={}, scenario=None, fits=(), wall_time=_time.perf_counter() - started)
