"""The files of a Monte Carlo batch: one per run, written so that none is ever half there.

Layout of ``OUTDIR``::

    batch.json                    what the batch is (scenario hash, model sources, runs, ...)
    runs/run-00000.parquet        run 0 finished: its recorded signals (decimated)
    runs/run-00001.failed.json    run 1 failed: why, when, after how many attempts

A run file is ``signals.parquet`` of :func:`ginscal.orchestrator.results.signals.write_signals`
(column ``time`` [s], then every recorded output ``instance.variable`` with
its SI unit), keeping the rows at t0 + j·``record_every`` and the last row.
Its schema metadata holds ``ginscal.scenario``, ``ginscal.scenario_hash``,
``ginscal.run_index``, ``ginscal.status`` (``ok``), ``ginscal.record_every_s``
and ``ginscal.drawn``: JSON ``{"instance.parameter": {"value": SI, "unit": SI unit}}``,
the run's drawn values (the true sensor errors). Nothing in it depends on
the wall clock, the worker or the backend, so the same run gives the same
bytes.

Every file is written with :func:`ginscal.orchestrator.results.atomic.write_atomically`
(a temporary ``.run-00000.parquet.<pid>.tmp``, fsync, rename): a reader sees a
run file whole or not at all;
:func:`scan_runs` ignores anything else and :func:`remove_temporary_files`
deletes the temporaries a killed batch leaves behind.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..results.atomic import write_atomically, write_json_atomically
from ..results.recording import Recording
from ..results.signals import read_signals_with_metadata, write_signals
from ..scenario import Scenario

RUNS_DIR = "runs"
RUN_FILE = re.compile(r"run-(\d{5,})\.parquet")
FAILED_FILE = re.compile(r"run-(\d{5,})\.failed\.json")
TEMP_FILE = re.compile(r"\.(run-\d{5,}\.(?:parquet|failed\.json)|batch\.json)\.\d+\.tmp")


def run_name(run_index: int) -> str:
    """``run-XXXXX.parquet`` (five digits, more for run indices ≥ 100000)."""
    return f"run-{run_index:05d}.parquet"


def failed_name(run_index: int) -> str:
    """``run-XXXXX.failed.json``."""
    return f"run-{run_index:05d}.failed.json"


def decimation(n_rows: int, step: float, record_every: float) -> np.ndarray:
    """Row indices kept: every ``record_every / step``-th row from row 0, and the last row.

    Raises ValueError unless ``record_every`` [s] is a positive whole number of steps [s].
    """
    stride = record_every / step
    if not record_every > 0 or abs(stride - round(stride)) > 1e-9 * stride:
        raise ValueError(f"the record interval ({record_every:g} s) must be a positive whole number "
                         f"of communication steps ({step:g} s)")
    rows = np.arange(0, n_rows, int(round(stride)))
    return rows if n_rows == 0 or rows[-1] == n_rows - 1 else np.append(rows, n_rows - 1)


def drawn_with_units(scenario: Scenario, drawn: dict) -> dict[str, tuple[float | int, str]]:
    """(instance, parameter) → value  as  "instance.parameter" → (value [SI], SI unit)."""
    return {f"{i}.{p}": (v, scenario.instances[i].interface.by_name[p].unit) for (i, p), v in drawn.items()}


def write_run(runs_dir: Path, record: Recording, scenario: Scenario, scenario_hash: str,
              record_every: float) -> Path:
    """Write ``run-XXXXX.parquet`` of an ``ok`` recording atomically (and drop a stale ``.failed.json``)."""
    if not record.ok:
        raise ValueError(f"run {record.run_index} failed ({record.status}): use write_failure")
    drawn = drawn_with_units(scenario, record.drawn)
    metadata = {"scenario": scenario.name, "scenario_hash": scenario_hash,
                "run_index": record.run_index, "status": record.status,
                "record_every_s": repr(float(record_every)),
                "drawn": json.dumps({k: {"value": v, "unit": u} for k, (v, u) in drawn.items()})}
    path = write_atomically(runs_dir / run_name(record.run_index), lambda p: write_signals(
        p, record.time, record.values, record.columns, record.units, metadata))
    (runs_dir / failed_name(record.run_index)).unlink(missing_ok=True)
    return path


def write_failure(runs_dir: Path, run_index: int, message: str, attempts: int | None,
                  simulated_time: float | None, drawn: dict, recorded_at: str, status: str = "failed") -> Path:
    """Write ``run-XXXXX.failed.json``: the status, message, simulated time [s], attempts, draws, UTC time.

    ``status`` is ``failed`` (the run stopped or was lost) or ``misfit`` (it ran to its end and its record
    does not fit the scenario's model: :func:`~ginscal.orchestrator.results.fit.judge`).
    """
    if status not in ("failed", "misfit"):
        raise ValueError(f"a failed run's status is failed or misfit, got {status!r}")
    return write_json_atomically(runs_dir / failed_name(run_index), {
        "run_index": run_index, "status": status, "message": " ".join(message.split()),
        "failed_at_s": simulated_time, "attempts": attempts, "recorded_at": recorded_at,
        "drawn": {k: {"value": v, "unit": u} for k, (v, u) in drawn.items()}})


def read_run(path: Path, scenario: Scenario | None = None, columns: Sequence[str] | None = None) -> Recording:
    """Read one ``run-XXXXX.parquet``: its signals, run index, status and draws.

    With ``scenario`` (the batch's), the recording also holds the parameters
    the run used: the scenario's, with the file's draws. ``columns``: only
    these recorded columns (:func:`~ginscal.orchestrator.results.signals.read_signals`); None: all.
    """
    recording, metadata = read_signals_with_metadata(path, columns)
    drawn = {tuple(k.split(".", 1)): v["value"] for k, v in json.loads(metadata["drawn"]).items()}
    recording.drawn = drawn
    if scenario is not None:
        recording.parameters, recording.scenario = run_parameters(scenario, recording.run_index, drawn), scenario
    return recording


def run_parameters(scenario: Scenario, run_index: int, drawn: dict) -> dict[str, dict[str, float | int]]:
    """instance → parameter → value [SI] that run ``run_index`` used: the scenario's, with its draws."""
    parameters = scenario.resolved_parameters(run_index)
    for (instance, name), value in drawn.items():
        parameters[instance][name] = value
    return parameters


def as_read_back(record: Recording, scenario: Scenario, columns: Sequence[str]) -> Recording:
    """A finished run's recording as :func:`read_run` (with ``scenario`` and ``columns``) reads its file
    :func:`write_run` wrote: the same arrays (float64 and JSON numbers read back exactly), the parameters."""
    at = {c: j for j, c in enumerate(record.columns)}
    index = [at[c] for c in columns]  # KeyError for a column the run did not record, as read_run
    values = np.asarray(record.values, dtype=np.float64)
    drawn = json.loads(json.dumps({f"{i}.{p}": v for (i, p), v in record.drawn.items()}))
    drawn = {tuple(k.split(".", 1)): v for k, v in drawn.items()}
    by_column = np.ascontiguousarray(values[:, index].T).T  # each column contiguous, as read_signals gives them
    return Recording(np.array(record.time, dtype=np.float64), by_column,
                     tuple(columns), tuple(record.units[j] for j in index), run_index=record.run_index,
                     status=record.status, parameters=run_parameters(scenario, record.run_index, drawn),
                     drawn=drawn, scenario=scenario)


# --------------------------------------------------------------------------- the folder

@dataclass(frozen=True)
class RunsOnDisk:
    """What ``runs/`` holds: run index → file, for finished and for failed runs."""

    finished: dict[int, Path]
    failed: dict[int, Path]


def scan_runs(runs_dir: Path) -> RunsOnDisk:
    """The run files in ``runs_dir`` (temporary and unknown files are ignored)."""
    finished, failed = {}, {}
    if runs_dir.is_dir():
        for entry in sorted(runs_dir.iterdir()):
            if match := RUN_FILE.fullmatch(entry.name):
                finished[int(match.group(1))] = entry
            elif match := FAILED_FILE.fullmatch(entry.name):
                failed[int(match.group(1))] = entry
    for k in finished:  # a run that finished after an earlier failure counts as finished
        failed.pop(k, None)
    return RunsOnDisk(finished, failed)


def remove_temporary_files(folder: Path) -> list[Path]:
    """Delete the temporaries an interrupted writer left in ``folder``; returns them."""
    stray = [p for p in folder.iterdir() if TEMP_FILE.fullmatch(p.name)] if folder.is_dir() else []
    for path in stray:
        path.unlink(missing_ok=True)
    return stray
