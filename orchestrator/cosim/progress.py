"""The progress line on stderr, for a run (:class:`ProgressSink`) and for a batch of runs.

:class:`ProgressLine` is the one implementation: on a terminal the line is
redrawn in place; on anything else one line is written each time the work
passes another ``1/lines`` of the whole. A note (a warning, a failed run) is
a line of its own. :class:`ProgressSink` shows a run's simulated time as a
master :class:`~.sinks.Sink`; the Monte Carlo batch shows its runs through
:class:`ProgressLine` too (:class:`ginscal.orchestrator.montecarlo.batch.BatchProgress`).
"""
from __future__ import annotations

import math
import sys
import time as _time
from typing import TextIO

import numpy as np

from .sinks import RunInfo


def clock(seconds: float) -> str:
    """A duration as ``0.042 s``, ``12.3 s``, ``4:05`` or ``1:02:03``; ``?`` when not finite."""
    if not math.isfinite(seconds):
        return "?"
    if seconds < 0.95:
        return f"{seconds:.2g} s"
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


class ProgressLine:
    """A progress line on ``stream`` (default stderr), redrawn in place on a terminal.

    Parameters
    ----------
    stream : where to write.
    interactive : redraw in place (default: whether ``stream`` is a terminal).
    lines : off a terminal, a line is written each time the work done passes
        another ``1/lines`` of the whole (and at the end).
    """

    def __init__(self, stream: TextIO | None = None, interactive: bool | None = None, lines: int = 4):
        self.stream = stream if stream is not None else sys.stderr
        self.interactive = self.stream.isatty() if interactive is None else interactive
        self.lines = lines
        self.next_line = 1
        self.width = 0
        self.started = _time.perf_counter()

    def wall(self) -> float:
        """Wall-clock seconds since the line was made."""
        return _time.perf_counter() - self.started

    def show(self, done: float, text: str) -> None:
        """``text`` for a fraction ``done`` in [0, 1] of the work."""
        if self.interactive:
            self.stream.write("\r" + text.ljust(self.width))
            self.width = len(text)
        elif done >= self.next_line / self.lines - 1e-12:
            while done >= self.next_line / self.lines - 1e-12:
                self.next_line += 1
            self.stream.write(text + "\n")
        self.stream.flush()

    def note(self, message: str) -> None:
        """A line of its own (the progress line is redrawn below it)."""
        self.stream.write(("\n" if self.width else "") + message + "\n")
        self.width = 0
        self.stream.flush()

    def close(self) -> None:
        """End the line drawn in place."""
        if self.width:
            self.stream.write("\n")
            self.width = 0
        self.stream.flush()


class ProgressSink:
    """A run's progress: percent, simulated time, wall time, ETA (a master sink).

    One line at each quarter of the run off a terminal. Warnings are written
    as lines of their own; errors are left to the caller, who reports the
    run's failure (it quotes the FMU's error log).
    """

    def __init__(self, stream: TextIO | None = None, interactive: bool | None = None):
        self.stream, self.interactive = stream, interactive

    def start(self, info: RunInfo) -> None:
        self.info = info
        self.line = ProgressLine(self.stream, self.interactive, lines=4)

    def block(self, time: np.ndarray, values: np.ndarray) -> None:
        info, t = self.info, float(time[-1])
        done = (t - info.t0) / (info.step * info.n_steps) if info.n_steps else 1.0
        wall = self.line.wall()
        eta = clock(wall * (1.0 - done) / done if done > 0 else math.nan)
        self.line.show(done, f"{info.scenario_name}: {100 * done:5.1f} %  t = {t:.0f} s  "
                             f"wall {clock(wall)}  ETA {eta}")

    def event(self, time: float, level: str, message: str) -> None:
        if level == "warning":
            self.line.note(f"{level} at t = {time:g} s: {message}")

    def finish(self, status: str) -> None:
        self.line.close()
