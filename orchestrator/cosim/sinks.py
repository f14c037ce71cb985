"""What the master tells observers while it runs: the sink protocol.

The master calls, in order: :meth:`Sink.start` once with a :class:`RunInfo`;
:meth:`Sink.block` every ``block_steps`` communication steps with the new
rows (the first block starts with the row at t0; the blocks of a run
concatenate to exactly its recorded signals); :meth:`Sink.event` at start,
at the end and on every FMU warning or failure; :meth:`Sink.finish` once with
``"ok"`` or ``"failed: <why>"``. The arrays passed to ``block`` are read-only
views of the recording: copy what must outlive the call only if it must.
"""
from __future__ import annotations

import sys
import time as _time
from dataclasses import dataclass
from typing import Protocol, TextIO

import numpy as np


@dataclass(frozen=True)
class RunInfo:
    """What a sink learns at the start of a run."""

    scenario_name: str
    run_index: int
    t0: float
    step: float
    n_steps: int
    instances: dict[str, str]
    """instance name -> model identifier"""
    parameters: dict[str, dict[str, float]]
    """instance -> parameter -> SI value (resolved)"""
    columns: tuple[str, ...]
    """"instance.variable", recording order (no time)"""
    units: tuple[str, ...]
    """SI unit of each column"""


class Sink(Protocol):
    """An observer of one run at a time."""

    def start(self, info: RunInfo) -> None: ...

    def block(self, time: np.ndarray, values: np.ndarray) -> None: ...  # (n,), (n, ncols)

    def event(self, time: float, level: str, message: str) -> None: ...  # level: info|warning|error

    def finish(self, status: str) -> None: ...  # "ok" or "failed: <why>"


def _clock(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


class ProgressSink:
    """A progress line on a text stream: percent, simulated time, wall time, ETA.

    On a terminal the line is redrawn in place at every block; on anything
    else one line is written at each quarter of the run. Warnings are
    written as lines of their own; errors are left to the caller, who reports
    the run's failure (it quotes the FMU's error log).
    """

    def __init__(self, stream: TextIO | None = None, interactive: bool | None = None):
        self.stream = stream if stream is not None else sys.stderr
        self.interactive = self.stream.isatty() if interactive is None else interactive

    def start(self, info: RunInfo) -> None:
        self.info = info
        self.started = _time.perf_counter()
        self.next_quarter = 1
        self.drawn = False
        self.width = 0

    def _line(self, t: float) -> str:
        info = self.info
        done = (t - info.t0) / (info.step * info.n_steps) if info.n_steps else 1.0
        wall = _time.perf_counter() - self.started
        eta = wall * (1.0 - done) / done if done > 0 else float("nan")
        eta_text = _clock(eta) if np.isfinite(eta) else "?"
        return (f"{info.scenario_name}: {100 * done:5.1f} %  t = {t:.0f} s  "
                f"wall {_clock(wall)}  ETA {eta_text}")

    def block(self, time: np.ndarray, values: np.ndarray) -> None:
        t = float(time[-1])
        if self.interactive:
            line = self._line(t)
            self.stream.write("\r" + line.ljust(self.width))
            self.width = len(line)
            self.drawn = True
        else:
            info = self.info
            done = (t - info.t0) / (info.step * info.n_steps) if info.n_steps else 1.0
            if done >= self.next_quarter / 4 - 1e-12:
                while done >= self.next_quarter / 4 - 1e-12:
                    self.next_quarter += 1
                self.stream.write(self._line(t) + "\n")
        self.stream.flush()

    def event(self, time: float, level: str, message: str) -> None:
        if level != "warning":
            return
        if self.drawn:
            self.stream.write("\n")
            self.drawn = False
        self.stream.write(f"{level} at t = {time:g} s: {message}\n")
        self.stream.flush()

    def finish(self, status: str) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.drawn = False
        self.stream.flush()
