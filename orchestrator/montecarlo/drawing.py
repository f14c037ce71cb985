"""Where the Monte Carlo figures are drawn: in this process, or in a small pool of processes beside it.

Drawing the PNG figures is most of the summary's time and uses one core;
the summary's statistics do not need the figures. :func:`figure_pool`
starts, when the batch starts, processes that import matplotlib and the
drawing modules while the runs go on; the summary then sends each figure's
:class:`FigureJob` (plain arrays, :mod:`.figure_data`) to them and computes
its tables meanwhile. The same job gives the same file wherever it is drawn
(:func:`draw`). The processes are forked from this one when it has no other
thread yet (nothing to import again), else started by a fork server; they
ignore SIGINT (the batch's process handles Ctrl-C and shuts them down) and
end when their parent is gone.
"""
from __future__ import annotations

import contextlib
import importlib
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

DRAWING_MODULES = ("figures", "nees_figure")
"""The modules of this package whose functions the jobs name (imported by each drawing process at its start)."""
PROCESSES = 2
"""Drawing processes at most (the figures are four jobs, the largest ≈ half of the drawing time)."""


@dataclass(frozen=True)
class FigureJob:
    """One call that writes figure files: ``module.function(*arguments)`` returns ``{key: path}`` for ``keys``.

    ``module`` is one of :data:`DRAWING_MODULES`; the arguments are paths and numpy arrays (picklable).
    """

    module: str
    function: str
    keys: tuple[str, ...]
    arguments: tuple


def draw(job: FigureJob) -> dict[str, Path]:
    """Draw and write the figures of ``job`` in this process; key → path written."""
    if job.module not in DRAWING_MODULES:
        raise ValueError(f"not a drawing module: {job.module}")
    module = importlib.import_module(f"{__package__}.{job.module}")
    return dict(zip(job.keys, getattr(module, job.function)(*job.arguments)))


ORPHAN_POLL = 0.2
"""Seconds between a drawing process's looks at whether its parent is still there."""


def _exit_when_orphaned(parent: int) -> None:
    """End this process once its parent is gone (killed, even by SIGKILL: nothing else would tell it)."""
    while os.getppid() == parent:
        time.sleep(ORPHAN_POLL)
    os._exit(0)


def _start_drawing_process() -> None:
    """In a drawing process: leave Ctrl-C and SIGTERM to the batch's process, end with it, import matplotlib now."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    threading.Thread(target=_exit_when_orphaned, args=(os.getppid(),), daemon=True).start()
    for name in DRAWING_MODULES:
        importlib.import_module(f"{__package__}.{name}")


def _ready() -> int:
    return os.getpid()


def figure_pool(processes: int | None = None) -> ProcessPoolExecutor | None:
    """Drawing processes (at most :data:`PROCESSES`, one per core), started now; None on one core.

    Forked when this process has a single thread (fork copies what it has imported), else from a fork
    server that imports the drawing modules once (a fork server ends with this process, and its children
    with it), started from a thread of its own so that the caller does not wait for those imports. Shut it
    down with ``shutdown()``.
    """
    processes = min(PROCESSES, os.cpu_count() or 1) if processes is None else processes
    if processes < 2:
        return None
    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        context = multiprocessing.get_context("fork")
    elif "forkserver" in methods:
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload([f"{__package__}.{name}" for name in DRAWING_MODULES])
    else:
        context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(processes, mp_context=context, initializer=_start_drawing_process)

    def start():  # start them all now: they import while the runs go on
        for _ in range(processes):
            try:
                pool.submit(_ready)
            except RuntimeError:  # shut down meanwhile (a stop): nothing to start
                return

    if context.get_start_method() == "fork":
        start()
    else:  # a fork server or spawn imports before the first process exists: not in the batch's way
        pool._ginscal_starter = threading.Thread(target=start, name="ginscal-figure-pool", daemon=True)
        pool._ginscal_starter.start()
    return pool


def close_pool(pool: ProcessPoolExecutor | None, stopped: bool = False) -> None:
    """Shut ``pool`` down now, its processes ended and its manager thread joined; ``stopped``: kill them first.

    Not left to the interpreter's exit: a pool shut down without waiting has a manager thread that closes its
    wake-up pipe while ``concurrent.futures``' exit hook writes to it ("Exception ignored in: <module
    'threading'>", ``OSError: [Errno 9] Bad file descriptor``). After a stop (Ctrl-C) the drawing processes
    are killed first (their figures are not wanted), so that a figure being drawn is not waited for; the
    manager thread then sees them gone and ends; joined, its pipes are closed before the exit hook runs,
    which then writes nothing.
    """
    if pool is None:
        return
    starter = getattr(pool, "_ginscal_starter", None)
    if stopped:
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            with contextlib.suppress(OSError, ValueError, AttributeError):
                process.kill()
    pool.shutdown(wait=True, cancel_futures=True)
    if starter is not None:
        starter.join(timeout=5)  # its next submit fails at once (shut down); one under way was waited for


def start_drawing(pool: ProcessPoolExecutor | None, job: FigureJob) -> Future:
    """``job`` drawn in ``pool``, or at once in this process (None); its future of :func:`draw`'s result."""
    if pool is not None:
        return pool.submit(draw, job)
    done: Future = Future()
    try:
        done.set_result(draw(job))
    except Exception as error:  # raised where the result is asked for, as from a pool
        done.set_exception(error)
    return done
