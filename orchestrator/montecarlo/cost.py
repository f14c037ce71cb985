"""What a batch will cost before it runs (``ginscal mc --dry-run``): wall time and disk.

Time comes from a **timed probe run** in this process: the scenario cut to
its first :data:`PROBE_STEPS` communication steps, run 0's draws, on the
batch's backend, twice on one master. The second run's time per step is a
run's steady state; the set-up is the rest — building the master
(instantiating the FMUs) and the first run's one-off costs (first calls of
the compiled kernels, the batch backend's shared records) — and the batch's wall time is
set-up + ⌈runs / workers⌉ × (steps × time per step + the writing of a run
file) — each worker process runs its share of the runs one after another,
at the speed of the probe (a worker builds its master once;
docs/performance.md), and every run file is written by the batch's process,
on the same cores (timed on the probe's file). Disk comes from the
same probe: its recording is written as a run file twice, with its first row
only and with all its rows, which gives a run file's fixed size (Parquet's
schema and metadata of every column) and its size per row; a run file of
the batch is the fixed size plus its rows kept (every ``record_every``)
times the size per row. The summary and its figures come on top.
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

PROBE_STEPS = 100
"""Communication steps of the timed probe run (fewer when the scenario has fewer)."""


@dataclass(frozen=True)
class BatchCost:
    """The estimated cost of running ``runs`` runs.

    Attributes
    ----------
    runs : runs to run.
    lanes : runs that execute at once (worker processes; 1 in this process).
    probe_steps : steps of the probe run.
    setup_seconds : building one master and its first run's excess over a later one [s].
    step_seconds : wall time per communication step of one run [s].
    write_seconds : writing one run file [s].
    run_seconds : one run, ``steps × step_seconds + write_seconds`` [s].
    wall_seconds : the batch, set-up + ⌈runs / lanes⌉ × run_seconds [s].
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
    """Time a probe run of ``probe_steps`` steps on ``backend`` and scale it to ``runs`` runs on ``lanes``."""
    steps = max(1, min(probe_steps, scenario.n_steps))
    probe = scenario.with_time(stop=scenario.start + steps * scenario.step)
    started = _time.perf_counter()
    with make_master(probe, backend) as master:
        master.run(0)                  # a worker's first run: first calls, caches, shared records
        warm = _time.perf_counter()
        recording = master.run(1)      # a later run (other draws: what the batch backend shares, it shares)
        ran = _time.perf_counter()
    step_seconds = (ran - warm) / steps
    setup_seconds = max(0.0, (warm - started) - (ran - warm))
    lanes = max(1, lanes)
    per_run, write_seconds = run_file_cost(scenario, recording, record_every) if recording.ok else (0, 0.0)
    run_seconds = step_seconds * scenario.n_steps + write_seconds
    return BatchCost(runs, lanes, steps, setup_seconds, step_seconds, write_seconds, run_seconds,
                     setup_seconds + math.ceil(runs / lanes) * run_seconds, per_run, runs * per_run)
