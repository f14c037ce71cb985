"""What a batch will cost before it runs (``ginscal mc --dry-run``): wall time and disk.

Time comes from **timed probe runs** in this process: the scenario cut to
its first :data:`PROBE_STEPS` communication steps (all of them when it has
fewer), run 0's to 3's draws, on the batch's backend, four times on one
master, as a worker process runs its first four runs. They differ: the
first pays the first calls of the compiled kernels and, on the record
backend, builds the gain sequences of cases 1–2 in the instances' memos
(docs/design.md §4.5), which the later runs reuse; from the third on, a run
is the steady state of a batch. The steady run (the faster of the third and
fourth probes) is scaled to the scenario's steps; the excess of the first
and second over it is taken as one-off (first calls and loading of
kernels, which dominate it on a short probe; on a long test the building
of the gain sequences past the probe's steps is not counted, once per
worker); building the master
(instantiating the FMUs) is the set-up. A worker's share of
⌈runs / workers⌉ runs then costs set-up + first + second + the rest × the
steady run, each plus the writing of a run file (timed on the probe's file): each
worker process runs its share of the runs one after another, at the speed
of the probe (a worker builds its master once; docs/performance.md), and
every run file is written by the batch's process, on the same cores.

Disk comes from the same probe: its recording is written as a run file
twice, with its first row only and with all its rows, which gives a run
file's fixed size (Parquet's schema and metadata of every column) and its
size per row; a run file of the batch is the fixed size plus its rows kept
(every ``record_every``) times the size per row. The summary and its
figures come on top.
"""
from __future__ import annotations

import dataclasses
import math
import tempfile
import time as _time
from dataclasses import dataclass
from pathlib import Path

from ..cosim.records import make_master
from ..results.recording import Recording
from ..scenario import Scenario
from .runs import decimation, write_run

PROBE_STEPS = 1000
"""Communication steps of the timed probe runs (fewer when the scenario has fewer)."""
PROBE_RUNS = 4
"""Probe runs on one master: the first (first kernel calls; the record backend's gain sequences), the second, two
steady ones."""


@dataclass(frozen=True)
class BatchCost:
    """The estimated cost of running ``runs`` runs.

    Attributes
    ----------
    runs : runs to run.
    lanes : runs that execute at once (worker processes; 1 in this process).
    probe_steps : steps of the probe run.
    setup_seconds : building one master [s].
    step_seconds : wall time per communication step of a steady run (the third of a worker on) [s].
    write_seconds : writing one run file [s].
    run_seconds : one steady run, ``steps × step_seconds + write_seconds`` [s].
    wall_seconds : the batch: per worker, set-up + its first runs + the rest × run_seconds [s].
    bytes_per_run : one run file [B].
    disk_bytes : ``runs × bytes_per_run`` [B].
    """

    runs: int
    lanes: int
    probe_steps: int
    setup_seconds: float
    step_seconds: float
    write_seconds: float
    run_seconds: float
    wall_seconds: float
    bytes_per_run: int
    disk_bytes: int
    first_seconds: tuple[float, ...] = ()
    """the first and second run of a worker, scaled to the scenario, each with its file's writing [s]"""


def run_file_cost(scenario: Scenario, probe: Recording, record_every: float) -> tuple[int, float]:
    """Bytes of one run file of ``scenario``, from the probe's recording written with 1 and all its rows,
    and the seconds the writing of the latter took."""
    rows = len(decimation(scenario.n_steps + 1, scenario.step, record_every))
    sizes = []
    with tempfile.TemporaryDirectory(prefix="ginscal-cost-") as tmp:
        for n in (1, len(probe.time)):
            part = dataclasses.replace(probe, time=probe.time[:n], values=probe.values[:n])
            started = _time.perf_counter()
            sizes.append(write_run(Path(tmp), part, scenario, "probe", record_every).stat().st_size)
            seconds = _time.perf_counter() - started
    per_row = (sizes[1] - sizes[0]) / max(1, len(probe.time) - 1)
    return int(round(sizes[0] + (rows - 1) * per_row)), seconds


def estimate_cost(scenario: Scenario, runs: int, lanes: int, backend: str, record_every: float,
                  probe_steps: int = PROBE_STEPS) -> BatchCost:
    """Time :data:`PROBE_RUNS` probe runs of ``probe_steps`` steps on ``backend``; scale them to ``runs`` on ``lanes``."""
    steps = max(1, min(probe_steps, scenario.n_steps))
    probe = scenario.with_time(stop=scenario.start + steps * scenario.step) if steps < scenario.n_steps else scenario
    started = _time.perf_counter()
    seconds = []
    with make_master(probe, backend) as master:
        built = _time.perf_counter()
        for k in range(PROBE_RUNS):  # as a worker process runs its first runs (see the module docstring)
            before = _time.perf_counter()
            recording = master.run(k)
            seconds.append(_time.perf_counter() - before)
    setup_seconds = built - started
    scale = scenario.n_steps / steps
    steady = min(seconds[2:])
    step_seconds = steady / steps
    lanes = max(1, lanes)
    per_run, write_seconds = run_file_cost(scenario, recording, record_every) if recording.ok else (0, 0.0)
    run_seconds = steady * scale + write_seconds
    first = tuple(max(0.0, t - steady) + run_seconds for t in seconds[:2])  # their excess: one-off costs
    share = math.ceil(runs / lanes) if runs else 0
    wall = setup_seconds + sum(first[:share]) + max(0, share - len(first)) * run_seconds if share else 0.0
    return BatchCost(runs, lanes, steps, setup_seconds, step_seconds, write_seconds, run_seconds,
                     wall, per_run, runs * per_run, first)
