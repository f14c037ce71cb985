"""What a Monte Carlo worker process does: one reusable master, one run per task.

:func:`run_one` is the task the batch submits (to Dask workers, or called
in-process for ``--workers 0``). The first task of a worker process builds a
:class:`~ginscal.orchestrator.cosim.master.Master` (instantiating the FMUs there)
and keeps it in :data:`_MASTERS`; every later task of the same batch resets
and reuses it (fmi2Reset, ≈ 0.2 ms; a new instantiation would cost ≈ 5 ms
and, with pythonfmu, add an entry to ``sys.path`` each time). A task returns
a :class:`~ginscal.orchestrator.montecarlo.runs.RunRecord` with the recorded signals
already decimated, so that little travels back to the client.

Diagnostic hook (for the crash tests only)
------------------------------------------
When the environment variable :data:`DIAGNOSTIC_KILL` is set in a Dask
worker process to ``"RUN:TIMES:DIR[:SIGNAL]"``, the worker sends itself
``SIGNAL`` (``KILL``, default, or ``SEGV``) half-way through run ``RUN``, on
the first ``TIMES`` attempts of that run (attempts are counted with marker
files in the existing folder ``DIR``, so they count across worker
processes). It does nothing in a process that is not a Dask worker, and no
scenario or command-line option can set it.
"""
from __future__ import annotations

import os
import signal
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cosim.master import Master
from ..montecarlo.runs import RunRecord, decimation
from ..scenario.resolve import Scenario

DIAGNOSTIC_KILL = "GINSCAL_DIAGNOSTIC_KILL_WORKER"
"""Environment variable of the diagnostic hook (see the module docstring)."""

THREAD_ENVIRONMENT = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Set in every local worker process before numpy loads: one BLAS thread per worker."""


@dataclass(frozen=True)
class BatchJob:
    """What every task of a batch needs (sent with each task; ≈ 20 kB pickled).

    Attributes
    ----------
    scenario : the validated scenario.
    backend : "fmu" or "direct".
    scenario_hash : :func:`~ginscal.orchestrator.montecarlo.runs.scenario_hash` of it (the cache key).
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
        master = _MASTERS[key] = Master(job.scenario, job.backend)
    return master


def drawn_with_units(scenario: Scenario, drawn: dict) -> dict[str, tuple[float | int, str]]:
    """(instance, parameter) → value  as  "instance.parameter" → (value [SI], SI unit)."""
    return {f"{i}.{p}": (v, scenario.instances[i].interface.by_name[p].unit) for (i, p), v in drawn.items()}


def run_one(job: BatchJob, run_index: int) -> RunRecord:
    """Run ``run_index`` of the batch in this process; the signals decimated to ``job.record_every``."""
    started = _time.perf_counter()
    try:
        master = worker_master(job)
    except Exception as error:
        raise WorkerSetupError(f"{type(error).__name__}: {' '.join(str(error).split())}") from None
    result = master.run(run_index, _diagnostic_sinks(run_index))
    drawn = drawn_with_units(job.scenario, result.drawn)
    if not result.ok:
        return RunRecord(run_index, result.status, np.empty(0), np.empty((0, len(result.columns))),
                         result.columns, result.units, drawn, result.failure.time,
                         _time.perf_counter() - started)
    rows = decimation(len(result.time), job.scenario.step, job.record_every)
    return RunRecord(run_index, "ok", result.time[rows], np.ascontiguousarray(result.values[rows]),
                     result.columns, result.units, drawn, None, _time.perf_counter() - started)


# --------------------------------------------------------------------------- diagnostic hook

class _KillHalfWay:
    """A sink that sends this process ``signum`` once the run is half done."""

    def __init__(self, signum: int):
        self.signum = signum

    def start(self, info) -> None:
        self.middle = info.t0 + 0.5 * info.step * info.n_steps

    def block(self, time, values) -> None:
        if time[-1] >= self.middle:
            os.kill(os.getpid(), self.signum)

    def event(self, time, level, message) -> None:
        pass

    def finish(self, status) -> None:
        pass


def _in_dask_worker() -> bool:
    try:
        from distributed import get_worker

        get_worker()
        return True
    except (ImportError, ValueError):
        return False


def _diagnostic_sinks(run_index: int) -> list:
    """``[_KillHalfWay]`` when the diagnostic hook asks for this attempt of this run, else []."""
    setting = os.environ.get(DIAGNOSTIC_KILL)
    if not setting or not _in_dask_worker():
        return []
    run, times, folder, *name = setting.split(":", 3)
    if int(run) != run_index:
        return []
    for attempt in range(int(times)):
        try:
            os.close(os.open(Path(folder) / f"kill-run-{run_index}-{attempt}", os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            continue
        return [_KillHalfWay({"KILL": signal.SIGKILL, "SEGV": signal.SIGSEGV}[(name or ["KILL"])[0]])]
    return []
