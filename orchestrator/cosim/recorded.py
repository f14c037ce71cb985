"""A recorded instance: an instance of a scenario replaced by the playback of outputs recorded elsewhere.

``ginscal calibrate`` (docs/design.md §4a) runs a scenario with one instance —
the GINS — replaced by a record of its outputs: a :class:`Record` read from
a CSV or parquet file (:func:`read_record`), checked against the scenario
(the outputs its connections use, the time grid), and played back by
:class:`RecordedInstance`, which outputs row k of the record at the
communication point t_k. Everything else runs as in ``ginscal run``.

Record files: a column ``time`` [s] and one column per output, named as the
output (``latitude``) or with the instance's prefix (``gins.latitude``, as
in a ``signals.parquet`` of ``ginscal run``); values in SI, or in the unit
given per column — in a CSV header as ``name [unit]`` (``latitude [deg]``),
in a parquet file as the field metadata ``unit``. Every problem is a
:class:`RecordError` of one line.
"""
from __future__ import annotations

import csv
import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from ...components.units import DISPLAY_UNITS
from ..scenario import Scenario
from ..scenario.interfaces import ModelInterface
from ..scenario.spec import GRID_TOLERANCE, InstanceSpec
from .instance import Instance

HEADER = re.compile(r"\s*([^\[\]]*?)\s*(?:\[\s*([^\[\]]*?)\s*\])?\s*")
"""A CSV header cell: ``name`` or ``name [unit]``."""


class RecordError(ValueError):
    """A record that cannot be read or does not fit the scenario (one line)."""


@dataclass(frozen=True)
class Record:
    """Recorded outputs of one instance: time (n,) [s] and output name → (n,) values [SI]."""

    source: str
    time: np.ndarray
    outputs: Mapping[str, np.ndarray]


def _columns_csv(path: Path) -> dict[str, tuple[np.ndarray, str | None]]:
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise RecordError(f"{path}: the file is empty")
    names = [HEADER.fullmatch(cell).groups() for cell in rows[0]]
    body = [r for r in rows[1:] if any(cell.strip() for cell in r)]
    if any(len(r) != len(names) for r in body):
        bad = next(i for i, r in enumerate(rows[1:], start=2) if any(c.strip() for c in r) and len(r) != len(names))
        raise RecordError(f"{path}: line {bad} has not the {len(names)} columns of the header")
    try:
        data = np.array([[float(cell) for cell in r] for r in body], dtype=float).reshape(len(body), len(names))
    except ValueError as error:
        raise RecordError(f"{path}: not a number: {error}") from None
    return {name: (data[:, i], unit or None) for i, (name, unit) in enumerate(names)}


def _columns_parquet(path: Path) -> dict[str, tuple[np.ndarray, str | None]]:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as error:  # pyarrow raises several kinds for a bad file
        raise RecordError(f"{path}: not a readable parquet file: {' '.join(str(error).split())}") from None
    out = {}
    for name in table.column_names:
        meta = table.schema.field(name).metadata or {}
        unit = meta.get(b"unit")
        out[name] = (np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float),
                     unit.decode() if unit else None)
    return out


def _to_si(values: np.ndarray, unit: str | None, si: str, where: str) -> np.ndarray:
    if unit is None or unit == si:
        return values
    display = DISPLAY_UNITS.get(unit)
    if display is None:
        raise RecordError(f"{where}: unknown unit {unit!r}")
    if display.si != si:
        raise RecordError(f"{where}: unit {unit!r} is not a unit of {si}")
    return values * display.factor


def read_record(path: str | Path, scenario: Scenario, instance: str) -> Record:
    """The outputs of ``instance`` that the scenario's connections use, read from ``path`` and checked.

    Raises
    ------
    RecordError
        An unreadable file, a missing column, a unit of the wrong dimension, a
        non-finite value, or a time column that is not the scenario's time grid.
    """
    path = Path(path)
    if instance not in scenario.instances:
        raise RecordError(f"{scenario.source}: no instance {instance!r} to replace by the record")
    if not path.is_file():
        raise RecordError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise RecordError(f"{path}: a record is a .csv or a .parquet file")
    columns = _columns_csv(path) if suffix == ".csv" else _columns_parquet(path)
    interface = scenario.instances[instance].interface
    wanted = list(dict.fromkeys(c.output for c in scenario.connections if c.source == instance))
    found = {}
    for name in ["time", *wanted]:
        key = name if name in columns else f"{instance}.{name}" if f"{instance}.{name}" in columns else None
        if key is None:
            raise RecordError(f"{path}: no column {name!r} (nor {instance}.{name}); the scenario needs "
                              f"time, {', '.join(wanted)}")
        values, unit = columns[key]
        si = "s" if name == "time" else interface.by_name[name].unit
        values = _to_si(values, unit, si, f"{path}: column {key!r}")
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise RecordError(f"{path}: column {key!r} holds a non-finite value at row {int(bad[0])}")
        found[name] = values
    time = found.pop("time")
    n = scenario.n_steps + 1
    if len(time) != n:
        raise RecordError(f"{path}: {len(time)} rows, the scenario's time grid has {n} "
                          f"({scenario.start:g} s to {scenario.stop:g} s every {scenario.step:g} s)")
    grid = scenario.start + np.arange(n) * scenario.step
    off = np.abs(time - grid)
    if off.max() > GRID_TOLERANCE * max(abs(scenario.stop), abs(scenario.start), scenario.step):
        k = int(np.argmax(off))
        raise RecordError(f"{path}: time {float(time[k])!r} s at row {k} is not the scenario's {float(grid[k])!r} s")
    return Record(str(path), grid, found)


def with_record(scenario: Scenario, instance: str, record: Record) -> Scenario:
    """The scenario with ``instance`` reduced to the recorded outputs (its parameters kept: draws, true values)."""
    spec = scenario.instances[instance]
    kept = tuple(v for v in spec.interface.variables
                 if v.causality == "parameter" or (v.causality == "output" and v.name in record.outputs))
    interface = ModelInterface(spec.interface.identifier, f"{spec.interface.description} (played back from "
                               f"{record.source})", kept, ranges=spec.interface.ranges)
    instances = dict(scenario.instances)
    instances[instance] = InstanceSpec(instance, interface, spec.parameters)
    return dataclasses.replace(scenario, instances=instances)


class RecordedInstance(Instance):
    """Plays a :class:`Record` back: row k of its outputs at the communication point t_k."""

    def __init__(self, record: Record, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.table = np.column_stack([np.asarray(record.outputs[name], dtype=float) for name in self.outputs])
        self.row = 0

    def initialize(self, parameters, start, stop):
        self.row = 0

    def set_inputs(self):
        pass

    def do_step(self, t, h):
        self.row += 1

    def get_outputs(self):
        self.current[self.first_column:self.first_column + len(self.outputs)] = self.table[self.row]

    def terminate(self):
        pass

    def reset(self):
        self.row = 0

    def close(self):
        pass
