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

from dataclasses import dataclass, field
from typing import Protocol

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
    analyses: dict[str, str] = field(default_factory=dict)
    """post-run analysis instance name -> model identifier (their outputs come at the end, ``Sink.analysis``)"""


class Sink(Protocol):
    """An observer of one run at a time."""

    def start(self, info: RunInfo) -> None: ...

    def block(self, time: np.ndarray, values: np.ndarray) -> None: ...  # (n,), (n, ncols)

    def event(self, time: float, level: str, message: str) -> None: ...  # level: info|warning|error

    def finish(self, status: str) -> None: ...  # "ok" or "failed: <why>"
