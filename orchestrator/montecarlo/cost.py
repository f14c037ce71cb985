"""What a batch will cost before it runs (``ginscal mc --dry-run``): wall time and disk.

Time comes from a **timed probe run** in this process: the scenario cut to
its first :data:`PROBE_STEPS` communication steps, run 0's draws, on the
batch's backend. Its set-up (building the master: instantiating the FMUs)
and its time per step are measured separately, and the batch's wall time is
set-up + ⌈runs / workers⌉ × steps × time per step — each worker process
runs its share of the runs one after another, at the speed of the probe (a
worker builds its master once; docs/performance.md). Disk is the run files'
data uncompressed: rows kept × (columns + 1) × 8 bytes per run (float64
columns, the time column included); Parquet's compression of noisy float64
signals saves little, so this is close to, and above, what the run files
take (the summary and its figures come on top).
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

from ..cosim.master import Master
from ..scenario import Scenario
from .runs import decimation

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
    setup_seconds : building one master [s].
    step_seconds : wall time per communication step of one run [s].
    run_seconds : one run, ``steps × step_seconds`` [s].
    wall_seconds : the batch, set-up + ⌈runs / lanes⌉ × run_seconds [s].
    bytes_per_run : one run file's data, uncompressed [B].
    disk_bytes : ``runs × bytes_per_run`` [B].
    """

    runs: int
    lanes: int
    probe_steps: int
    setup_seconds: float
    step_seconds: float
    run_seconds: float
    wall_seconds: float
    bytes_per_run: int
    disk_bytes: int


def run_file_bytes(scenario: Scenario, n_columns: int, record_every: float) -> int:
    """Data bytes of one run file: rows kept × (``n_columns`` + time) × 8."""
    rows = len(decimation(scenario.n_steps + 1, scenario.step, record_every))
    return rows * (n_columns + 1) * 8


def estimate_cost(scenario: Scenario, runs: int, lanes: int, backend: str, record_every: float,
                  probe_steps: int = PROBE_STEPS) -> BatchCost:
    """Time a probe run of ``probe_steps`` steps on ``backend`` and scale it to ``runs`` runs on ``lanes``."""
    steps = max(1, min(probe_steps, scenario.n_steps))
    probe = scenario.with_time(stop=scenario.start + steps * scenario.step)
    started = _time.perf_counter()
    with Master(probe, backend) as master:
        built = _time.perf_counter()
        recording = master.run(0)
        ran = _time.perf_counter()
    step_seconds = (ran - built) / steps
    run_seconds = step_seconds * scenario.n_steps
    lanes = max(1, lanes)
    per_run = run_file_bytes(scenario, len(recording.columns), record_every)
    return BatchCost(runs, lanes, steps, built - started, step_seconds, run_seconds,
                     (built - started) + math.ceil(runs / lanes) * run_seconds, per_run, runs * per_run)
