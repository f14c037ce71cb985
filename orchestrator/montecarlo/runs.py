"""The files of a Monte Carlo batch: one per run, written so that none is ever half there.

Layout of ``OUTDIR``::

    batch.json                    what the batch is (scenario hash, model sources, runs, ...)
    runs/run-00000.parquet        run 0 finished: its recorded signals (decimated)
    runs/run-00001.failed.json    run 1 failed: why, when, after how many attempts

A run file is ``signals.parquet`` of :func:`ginscal.orchestrator.results.files.write_signals`
(column ``time`` [s], then every recorded output ``instance.variable`` with
its SI unit), keeping the rows at t0 + j·``record_every`` and the last row.
Its schema metadata holds ``ginscal.scenario``, ``ginscal.scenario_hash``,
``ginscal.run_index``, ``ginscal.status`` (``ok``), ``ginscal.record_every_s``
and ``ginscal.drawn``: JSON ``{"instance.parameter": {"value": SI, "unit": SI unit}}``,
the run's drawn values (the true sensor errors). Nothing in it depends on
the wall clock, the worker or the backend, so the same run gives the same
bytes.

Every file is written to a temporary name in the same folder
(``.run-00000.parquet.<pid>.tmp``), flushed to disk (fsync) and renamed over
its final name (``os.replace``, atomic on POSIX), then the folder is
fsynced. A reader therefore sees a run file whole or not at all;
:func:`scan_runs` ignores anything else and :func:`remove_temporary_files`
deletes the temporaries a killed batch leaves behind.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pyarrow.parquet as pq

from ..results.files import Signals, read_signals, write_signals
from ..scenario.resolve import Scenario

RUNS_DIR = "runs"
BATCH_FILE = "batch.json"
RUN_FILE = re.compile(r"run-(\d{5,})\.parquet")
FAILED_FILE = re.compile(r"run-(\d{5,})\.failed\.json")
TEMP_FILE = re.compile(r"\.(run-\d{5,}\.(?:parquet|failed\.json)|batch\.json)\.\d+\.tmp")


class BatchError(ValueError):
    """A batch folder that cannot be used as asked; the message is one line."""


def run_name(run_index: int) -> str:
    """``run-XXXXX.parquet`` (five digits, more for run indices ≥ 100000)."""
    return f"run-{run_index:05d}.parquet"


def failed_name(run_index: int) -> str:
    """``run-XXXXX.failed.json``."""
    return f"run-{run_index:05d}.failed.json"


# --------------------------------------------------------------------------- atomic writes

def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomically(path: Path, write: Callable[[Path], None]) -> Path:
    """``write(temporary)`` then fsync and rename it to ``path``: ``path`` is whole or absent."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(temporary)
        with open(temporary, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def write_json_atomically(path: Path, content: dict) -> Path:
    """A JSON file (indented, UTF-8) written with :func:`write_atomically`."""
    text = json.dumps(content, indent=2, ensure_ascii=False) + "\n"
    return write_atomically(path, lambda p: p.write_text(text, encoding="utf-8"))


# --------------------------------------------------------------------------- one run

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


@dataclass(frozen=True)
class RunRecord:
    """What a worker sends back for one run.

    Attributes
    ----------
    run_index : the run.
    status : "ok" or "failed: <why>".
    time : (m,) recorded times [s] (decimated); empty for a failed run.
    values : (m, c) recorded outputs [SI].
    columns, units : "instance.variable" and SI unit of each column.
    drawn : "instance.parameter" → (value [SI], SI unit), the run's draws.
    failure_time : simulated time [s] at which the run failed, or None.
    wall_time : wall-clock seconds the run took in its worker.
    """

    run_index: int
    status: str
    time: np.ndarray
    values: np.ndarray
    columns: tuple[str, ...]
    units: tuple[str, ...]
    drawn: dict[str, tuple[float | int, str]]
    failure_time: float | None = None
    wall_time: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def write_run(runs_dir: Path, record: RunRecord, scenario_name: str, scenario_hash: str,
              record_every: float) -> Path:
    """Write ``run-XXXXX.parquet`` of an ``ok`` record atomically (and drop a stale ``.failed.json``)."""
    if not record.ok:
        raise ValueError(f"run {record.run_index} failed ({record.status}): use write_failure")
    metadata = {"scenario": scenario_name, "scenario_hash": scenario_hash,
                "run_index": record.run_index, "status": record.status,
                "record_every_s": repr(float(record_every)),
                "drawn": json.dumps({k: {"value": v, "unit": u} for k, (v, u) in record.drawn.items()})}
    path = write_atomically(runs_dir / run_name(record.run_index), lambda p: write_signals(
        p, record.time, record.values, record.columns, record.units, metadata))
    (runs_dir / failed_name(record.run_index)).unlink(missing_ok=True)
    return path


def write_failure(runs_dir: Path, run_index: int, message: str, attempts: int | None,
                  simulated_time: float | None, drawn: dict, recorded_at: str) -> Path:
    """Write ``run-XXXXX.failed.json``: the message, simulated time [s], attempts, draws, UTC time."""
    return write_json_atomically(runs_dir / failed_name(run_index), {
        "run_index": run_index, "status": "failed", "message": " ".join(message.split()),
        "failed_at_s": simulated_time, "attempts": attempts, "recorded_at": recorded_at,
        "drawn": {k: {"value": v, "unit": u} for k, (v, u) in drawn.items()}})


@dataclass(frozen=True)
class RunFile:
    """A run file read back: its metadata and its signals."""

    run_index: int
    status: str
    scenario_hash: str
    record_every: float
    drawn: dict[str, float | int]
    """"instance.parameter" → drawn value [SI]"""
    signals: Signals


def run_metadata(path: Path) -> dict[str, str]:
    """The ``ginscal.*`` schema metadata of a run file (reads the footer only)."""
    raw = pq.read_schema(path).metadata or {}
    return {k.decode().removeprefix("ginscal."): v.decode() for k, v in raw.items()
            if k.startswith(b"ginscal.")}


def read_run(path: Path) -> RunFile:
    """Read one ``run-XXXXX.parquet``."""
    meta = run_metadata(path)
    drawn = {k: v["value"] for k, v in json.loads(meta["drawn"]).items()}
    return RunFile(int(meta["run_index"]), meta["status"], meta["scenario_hash"],
                   float(meta["record_every_s"]), drawn, read_signals(path))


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


# --------------------------------------------------------------------------- what the batch is

def _canonical(value):
    if isinstance(value, float):
        return repr(value)  # exact, and the same text on every platform
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    return value


def scenario_identity(scenario: Scenario) -> dict:
    """Everything of a scenario that determines its runs' numbers, as JSON-able data.

    Name, time grid, instances (model identifier, FMU file and GUID, the
    parameters the scenario sets), connections and the ``random`` section;
    not the description, the comments or the file's layout.
    """
    random = scenario.random
    return _canonical({
        "name": scenario.name, "start": scenario.start, "stop": scenario.stop, "step": scenario.step,
        "instances": {name: {"model": spec.model,
                             "fmu": None if spec.interface.fmu is None else str(spec.interface.fmu),
                             "guid": spec.interface.guid,
                             "parameters": dict(sorted(spec.parameters.items()))}
                      for name, spec in scenario.instances.items()},
        "connections": [str(c) for c in scenario.connections],
        "random": None if random is None else {
            "seed": random.seed, "normal": [[f"{i}.{p}", s] for (i, p), s in random.normal],
            "seeds": [f"{i}.{p}" for i, p in random.seeds]},
    })


def scenario_hash(scenario: Scenario) -> str:
    """SHA-256 of :func:`scenario_identity` (canonical JSON)."""
    text = json.dumps(scenario_identity(scenario), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def model_sources(scenario: Scenario) -> dict[str, str]:
    """``{"components": hash}``: content hash of the model code the built-in models run.

    :func:`ginscal.fmus.build.bundle_hash` (components, the generic slave,
    versions), the same for both backends; empty when the scenario has only
    FMU-file instances (their GUIDs are in :func:`scenario_identity`). Not the
    FMUs' ``source_hash``, which also covers the build environment (the
    Python executable's path) and so differs between ``python`` and ``python3``.
    """
    from ...fmus.build import bundle_hash

    return {"components": bundle_hash()} if any(s.interface.fmu is None for s in scenario.instances.values()) \
        else {}


def read_batch(out_dir: Path) -> dict | None:
    """``batch.json`` of ``out_dir``, or None when there is none."""
    path = Path(out_dir) / BATCH_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise BatchError(f"{path}: cannot read: {error}") from None


def check_resumable(batch: dict, out_dir: Path, identity_hash: str, sources: dict[str, str],
                    record_every: float) -> None:
    """Refuse (BatchError) to resume ``out_dir`` with another scenario, model sources or record interval."""
    where = Path(out_dir) / BATCH_FILE
    if batch.get("scenario_hash") != identity_hash:
        raise BatchError(f"{where}: this batch was run with another scenario ({batch.get('scenario_source')}, "
                         f"hash {str(batch.get('scenario_hash'))[:12]}); cannot --resume it with this one "
                         f"(hash {identity_hash[:12]}): use another -o OUTDIR")
    changed = sorted(m for m in set(sources) | set(batch.get("model_sources", {}))
                     if sources.get(m) != batch.get("model_sources", {}).get(m))
    if changed:
        raise BatchError(f"{where}: the sources of {', '.join(changed)} changed since this batch started; "
                         f"its runs would mix two versions: use another -o OUTDIR")
    if float(batch.get("record_every_s", record_every)) != record_every:
        raise BatchError(f"{where}: this batch records every {batch['record_every_s']:g} s, not every "
                         f"{record_every:g} s: resume it with --record-every {batch['record_every_s']:g}")
