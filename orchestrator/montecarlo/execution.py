"""Where the runs of a batch execute: in this process, or as Dask tasks on worker processes.

Execution: a ``LocalCluster`` of W worker processes (one thread each,
``OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=1``; default W = the number of cores)
or the cluster of ``--scheduler`` — the same code path. Each run is one task
(``client.submit(..., pure=False, retries=R)``); each worker process keeps
one master and resets it between its runs (:mod:`.worker`). ``--workers 0``
runs everything in this process, without Dask. A task that raises is
retried R times (``retries``); a run whose worker process dies (SIGKILL,
segfault inside an FMU) is rescheduled by Dask, which counts the death
against ``distributed.scheduler.allowed-failures`` — set to R on the
scheduler — so a run gets R + 1 attempts before it is recorded as failed. A
run that fails inside the co-simulation (an FMU error) is a result, not
retried.

Submission is bounded: at most :data:`IN_FLIGHT_PER_WORKER` tasks per
worker are submitted at a time, and one more each time one finishes, so runs
start at once and the client's and scheduler's memory does not grow with the
batch size. Ctrl-C (KeyboardInterrupt in this process) cancels the tasks in
flight and kills the local worker processes at once; the local workers
ignore SIGINT themselves (a terminal sends it to the whole process group),
so that only this process reacts to it. A ``--scheduler`` that does not
answer within ``scheduler_timeout`` seconds is a BatchError.

The batch loop polls (every :data:`POLL` s) instead of blocking in Dask:
the results are gathered by the client's event loop (a result lost with
its worker is computed again there), and the loop meanwhile says what the
scheduler's ``all`` events tell (:class:`_ClusterWatch`): a scheduler
without workers (``ginscal: waiting for workers: …``, after
:data:`NO_WORKER_GRACE` s), a worker that joins after that, a worker that
dies or leaves mid-batch with the runs it had and whether they are
re-queued. Each is one line, through ``note`` (the batch's progress line).
"""
from __future__ import annotations

import contextlib
import itertools
import logging
import os
import signal
import sys
import threading
import time as _time
from dataclasses import dataclass
from typing import Iterator

from ..results.recording import Recording
from .identity import BatchError
from .worker import THREAD_ENVIRONMENT, BatchJob, WorkerSetupError, run_one

IN_FLIGHT_PER_WORKER = 2
"""Tasks submitted ahead per worker: one running, one queued, so no worker waits for the client."""
DEFAULT_SCHEDULER_TIMEOUT = 10.0
"""Seconds to wait for a ``--scheduler`` to answer (``--scheduler-timeout``)."""

WORKER_CONFIG = {
    "distributed.scheduler.worker-saturation": 1.0,
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
}
"""Dask settings of a local cluster. One queued run per one-thread worker (see
:func:`_configure_scheduler`). No statistical profiler and a 1 s event-loop
tick in the workers: the profiler samples every thread's stack every 10 ms,
and with the loop's 20 ms tick it makes the run thread, which holds the GIL
almost all the time, hand the GIL over so often that a run takes much more
CPU time in a worker than in a main thread (measured in docs/performance.md)."""


@dataclass(frozen=True)
class Outcome:
    """One run as the batch learns it: a record, or a failure outside the co-simulation."""

    run_index: int
    record: Recording | None
    message: str = ""
    attempts: int | None = 1


def _configure_scheduler(dask_scheduler, retries: int) -> None:
    """Worker deaths allowed per task = ``retries``; one task at a time on a one-thread worker.

    Dask counts a worker's death against every task it was *processing*,
    queued ones included: with the default saturation (1.1) a second run
    waiting on a worker that a crash kills would be charged for that crash.
    """
    dask_scheduler.allowed_failures = retries
    dask_scheduler.WORKER_SATURATION = 1.0


def run_in_process(job: BatchJob, todo: list[int]) -> Iterator[Outcome]:
    """Every run of ``todo`` in this process, in order (``--workers 0``)."""
    for k in todo:
        try:
            yield Outcome(k, run_one(job, k))
        except WorkerSetupError as error:
            raise BatchError(f"cannot set up the co-simulation: {error}") from None
        except Exception as error:  # an unforeseen bug
            yield Outcome(k, None, f"{type(error).__name__}: {error}")


@contextlib.contextmanager
def _sigint_ignored_in_children():
    """SIGINT ignored while the local worker processes start (they inherit it); this process's handler after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def _stops_remembered():
    """SIGINT and SIGTERM also remembered here, beside this process's own (Python) handlers, which still run.

    Python raises a handler's KeyboardInterrupt wherever the main thread is. Where that is code whose
    exceptions Python only prints ("Exception ignored in …": a garbage-collection callback, such as the
    one of the Dask scheduler that runs in this process, or a ``__del__``), the stop is lost. Yields
    ``stopped()``, which the batch loop asks before each finished run, to raise it itself; the
    KeyboardInterrupt Python drops is then not printed either (``sys.unraisablehook``).
    """
    seen: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    unraisable = sys.unraisablehook

    def handler(signum, frame):
        seen.append(signum)
        previous[signum](signum, frame)

    def hook(info):
        if not (seen and isinstance(info.exc_value, KeyboardInterrupt)):
            unraisable(info)

    wrapped = [sig for sig, old in previous.items() if callable(old)]
    for sig in wrapped:
        signal.signal(sig, handler)
    sys.unraisablehook = hook
    try:
        yield lambda: bool(seen)
    finally:
        sys.unraisablehook = unraisable
        for sig in wrapped:
            signal.signal(sig, previous[sig])


def _kill_local_workers(cluster) -> None:
    """SIGKILL the worker processes of a LocalCluster (on Ctrl-C: their runs are lost anyway)."""
    for nanny in list(cluster.workers.values()):
        nanny.close_gracefully(reason="ginscal-interrupted")  # do not start a new worker process
        process = getattr(getattr(nanny, "process", None), "process", None)
        pid = getattr(process, "pid", None)
        if pid:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)


def _silence_teardown_logs() -> None:
    """Silence what Dask and asyncio log about a client torn down with work in flight.

    After a stop (Ctrl-C, SIGTERM, a BatchError) the runs in flight are dropped on
    purpose; the closed comms and never-retrieved futures of that teardown are not
    news to the user, whose one line says what was saved.
    """
    for name in ("distributed", "asyncio", "tornado"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def _connect(scheduler: str, timeout: float):
    """A Client of the scheduler at ``scheduler``, or BatchError when it does not answer within ``timeout`` s."""
    from distributed import Client

    try:
        return Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as error:
        raise BatchError(f"cannot reach the Dask scheduler {scheduler} within {timeout:g} s "
                         f"(--scheduler-timeout): {' '.join(str(error).split()) or type(error).__name__}") from None


class _ClusterWatch:
    """What the scheduler says about its workers, as lines for the user (from the client's event loop thread).

    Subscribed to the scheduler's ``all`` events: a worker that joins or leaves. :meth:`lines` (the batch
    loop's thread) gives the lines to print: the scheduler has no worker (once it has had none for
    :data:`NO_WORKER_GRACE` s; again after each time one joined), a worker that joined after that, a worker
    that died or left mid-batch with the runs it had and whether they are re-queued.
    """

    def __init__(self, client, address: str, run_of_key: dict, retries: int):
        import collections

        self.client, self.address, self.run_of_key, self.retries = client, address, run_of_key, retries
        self.events: collections.deque = collections.deque()
        self.deaths: dict[int, int] = {}
        self.workers = set(client.nthreads())
        self.threads = sum(client.nthreads().values())
        self.empty_since = None if self.workers else _time.monotonic()
        self.waiting = False  # the "waiting for workers" line is out, no worker since
        client.subscribe_topic("all", self.events.append)

    def close(self) -> None:
        """Unsubscribe (else the scheduler logs a CRITICAL line when it sends this client's own leaving to it)."""
        with contextlib.suppress(Exception):
            self.client.unsubscribe_topic("all")

    def refresh(self) -> None:
        self.threads = sum(self.client.nthreads().values())

    def lines(self) -> list[str]:
        out = []
        while self.events:
            _, event = self.events.popleft()
            action, worker = event.get("action"), event.get("worker")
            if action == "add-worker" and worker not in self.workers:
                self.workers.add(worker)
                self.refresh()
                if self.waiting:
                    out.append(f"ginscal: worker {worker} joined the scheduler at {self.address}: running")
                    self.waiting = False
                self.empty_since = None
            elif action == "remove-worker" and worker in self.workers:
                self.workers.discard(worker)
                self.refresh()
                out.append(self._removed(worker, event))
                if not self.workers:
                    self.empty_since = _time.monotonic()
        if (self.empty_since is not None and not self.waiting
                and _time.monotonic() - self.empty_since >= NO_WORKER_GRACE):
            out.append(f"ginscal: waiting for workers: the scheduler at {self.address} has none "
                       f"(start one with: dask worker {self.address})")
            self.waiting = True
        return out

    def _removed(self, worker: str, event: dict) -> str:
        runs = sorted(self.run_of_key[k] for k in event.get("processing-tasks", ()) if k in self.run_of_key)
        how = "left the cluster" if event.get("expected") else "died"
        if not runs:
            return f"ginscal: warning: worker {worker} {how} mid-batch (no run of this batch on it)"
        again, lost = [], []
        for k in runs:
            if not event.get("expected"):
                self.deaths[k] = self.deaths.get(k, 0) + 1
            (again if self.deaths.get(k, 0) <= self.retries else lost).append(k)
        text = f"ginscal: warning: worker {worker} {how} mid-batch with {_runs(runs)}"
        if again:
            attempts = sorted({self.deaths.get(k, 0) + 1 for k in again})
            text += (f": {_runs(again)} re-queued (attempt {'/'.join(map(str, attempts))} of {self.retries + 1})"
                     + ("" if self.workers else ", once a worker joins"))
        if lost:
            text += f"{';' if again else ':'} {_runs(lost)} not re-queued (its worker died {self.retries + 1} times)"
        return text


def _runs(indices: list[int]) -> str:
    return ("run " if len(indices) == 1 else "runs ") + ", ".join(map(str, indices))


NO_WORKER_GRACE = 1.0
"""Seconds a scheduler may have no worker before the batch says that it waits for one."""
POLL = 0.02
"""Seconds between the batch loop's looks at its runs, a stop and the cluster's news while none finishes."""


def run_on_dask(job: BatchJob, todo: list[int], workers: int | None, scheduler: str | None,
                retries: int, scheduler_timeout: float = DEFAULT_SCHEDULER_TIMEOUT,
                closing: list[threading.Thread] | None = None, note=None, shared=None) -> Iterator[Outcome]:
    """Every run of ``todo`` as a Dask task, yielded as they finish (at most 2 per worker in flight).

    ``closing``: after the last run, a local cluster is closed by a thread appended to it (join it), so
    that the caller goes on meanwhile (the summary); None: closed before the generator ends.
    ``note(line)``: the cluster's news (no worker, a worker that died and the runs re-queued), one line each;
    None: printed to stderr. ``shared``: the LocalCluster of ``scheduler`` when it is one of this process
    (several batches on one cluster, :mod:`.multi`): its workers are killed on a stop, as this function's own.
    """
    import dask
    from distributed import Client, LocalCluster, as_completed
    from distributed.scheduler import KilledWorker

    if note is None:
        def note(line: str) -> None:
            print(line, file=sys.stderr, flush=True)

    # "Couldn't gather 1 keys, rescheduling": a worker that died with a result; the batch says so itself
    logging.getLogger("distributed.client").setLevel(logging.ERROR)
    with dask.config.set({**WORKER_CONFIG, "distributed.scheduler.allowed-failures": retries}):
        cluster = None
        if not scheduler:
            with _sigint_ignored_in_children():
                cluster = LocalCluster(
                    n_workers=workers, processes=True, threads_per_worker=1, dashboard_address="127.0.0.1:0",
                    env=THREAD_ENVIRONMENT, silence_logs=logging.CRITICAL)
        local = cluster if cluster is not None else shared
        interrupted = False
        try:
            with (_connect(scheduler, scheduler_timeout) if scheduler else Client(cluster)) as client, \
                    _stops_remembered() as stopped:
                client.run_on_scheduler(_configure_scheduler, retries=retries)
                pending = iter(todo)
                futures, run_of_key = {}, {}
                watch = _ClusterWatch(client, scheduler or cluster.scheduler_address, run_of_key, retries)

                def submit(k: int):
                    key = f"ginscal-run-{k:05d}-{os.getpid()}-{_time.time_ns()}"
                    future = client.submit(run_one, job, k, key=key, pure=False, retries=retries)
                    futures[future], run_of_key[key] = k, k
                    return future

                def window() -> int:
                    slots = workers if cluster is not None else watch.threads
                    return IN_FLIGHT_PER_WORKER * max(1, slots)

                # results gathered by the client's loop, not in this thread: a result lost with its worker is
                # computed again there while this loop goes on saying so (Future.result() would block)
                finished = as_completed([submit(k) for k in itertools.islice(pending, window())],
                                        with_results=True, raise_errors=False)
                exhausted = False

                def top_up() -> None:
                    nonlocal exhausted
                    while not exhausted and len(futures) < window():
                        following = next(pending, None)
                        if following is None:
                            exhausted = True
                        else:
                            finished.add(submit(following))

                try:
                    while not finished.is_empty():
                        if stopped():  # a stop whose KeyboardInterrupt was lost (_stops_remembered)
                            raise KeyboardInterrupt
                        for line in watch.lines():
                            note(line)
                        if not finished.has_ready():
                            top_up()  # a worker that joined widens the window
                            _time.sleep(POLL)
                            continue
                        future, result = next(finished)
                        k = futures.pop(future)
                        run_of_key.pop(future.key, None)
                        top_up()
                        try:
                            if future.status == "error":  # (type, exception, traceback)
                                raise result[1]
                            if isinstance(result, BaseException):  # cancelled
                                raise result
                            yield Outcome(k, result)
                        except WorkerSetupError as error:
                            raise BatchError(f"cannot set up the co-simulation in a worker: {error}") from None
                        except KilledWorker:
                            yield Outcome(k, None, f"the worker process died {retries + 1} times while running "
                                                   f"it (killed, or crashed inside an FMU)", retries + 1)
                        except Exception as error:
                            yield Outcome(k, None, f"{type(error).__name__}: {error}", retries + 1)
                        finally:
                            future.release()
                    watch.close()
                except BaseException:  # Ctrl-C, a BatchError, the consumer gone: drop what is in flight
                    interrupted = True
                    _silence_teardown_logs()
                    if local is not None:
                        _kill_local_workers(local)
                    else:
                        client.cancel(list(futures), force=True)
                    raise
        except BaseException:
            if not interrupted and cluster is not None:  # a stop before the runs' loop (connecting, configuring)
                interrupted = True
                _silence_teardown_logs()
                _kill_local_workers(cluster)
            raise
        finally:
            if cluster is not None and interrupted:
                with contextlib.suppress(Exception):  # the workers are dead: nothing left to wait for
                    cluster.close(timeout=1)
            elif cluster is not None and closing is not None:
                closing.append(threading.Thread(target=cluster.close, name="ginscal-close-cluster"))
                closing[-1].start()
            elif cluster is not None:
                cluster.close()
