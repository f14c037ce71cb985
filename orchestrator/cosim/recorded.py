"""A recorded instance: an instance of a scenario replaced by the playback of outputs recorded elsewhere.

``ginscal calibrate`` (docs/design.md §4a) runs a scenario with one instance —
the GINS — replaced by a record of its outputs: a :class:`Record` read from
a CSV or parquet file (:func:`read_record`), checked against the scenario
(the outputs its connections use, the time grid), and played back by
:class:`RecordedInstance`, which outputs row k of the record at the
communication point t_k. Everything else runs as in ``ginscal run``.

Record files: a column ``time`` [s] and one column per output, named as the
output (``latitude``), with the instance's prefix (``gins.latitude``, as
in a ``signals.parquet`` of ``ginscal run`` or the CSV result of OMSimulator
or ecos running the exported SSP) or with a system's prefix before it
(``paper_east_1500.gins.latitude``, ``model.root.gins.latitude``); values in
SI, or in the unit given per column — in a CSV header as ``name [unit]``
(``latitude [deg]``), in a parquet file as the field metadata ``unit``. A
``.mat`` file is a MAT v4 result file of OMSimulator (Dymola's layout:
``name``, ``dataInfo``, ``data_1``, ``data_2``), values in SI. Two columns
that both give one output (``latitude`` and ``gins.latitude``, or one name
twice) are refused.

Before anything runs the record is checked against the scenario
(:func:`check_record`): its time grid is the scenario's; its first row is
the replaced instance's site (``latitude0``, ``longitude0``) and injection
(``v0_north``, ``v0_east``) within :data:`FIRST_ROW_QUANTA` quanta; every
value is plausible (a latitude in [−π/2, π/2], a horizontal speed within
:func:`speed_bound`). Every problem is a :class:`RecordError` of one line
naming the record, the column and the row.
"""
from __future__ import annotations

import csv
import dataclasses
import math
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
    truth: Mapping[str, float] = dataclasses.field(default_factory=dict)
    """Parameter name → true value [SI] of the replaced instance, when the record carries it (a constant
    column named as the parameter, e.g. ``gins.gyro_bias_x`` with its unit)."""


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
    seen: dict[str, int] = {}
    for i, (name, _) in enumerate(names):
        if name in seen:
            raise RecordError(f"{path}: column {name!r} appears twice (columns {seen[name] + 1} and {i + 1})")
        seen[name] = i
    return {name: (data[:, i], unit or None) for i, (name, unit) in enumerate(names)}


def _mat_strings(matrix, transposed: bool) -> list[str]:
    rows = np.asarray(matrix)
    if rows.dtype.kind in "iuf":  # a MAT v4 text matrix read as numbers
        rows = np.vectorize(lambda c: chr(int(c)))(rows) if rows.size else rows.astype(str)
    if rows.ndim == 1:
        rows = rows[:, None] if transposed else rows[None, :]
    rows = rows.T if transposed else rows
    return ["".join(r).rstrip().rstrip("\x00").strip() for r in rows]


def _columns_mat(path: Path) -> dict[str, tuple[np.ndarray, str | None]]:
    """A MAT v4 result file in Dymola's layout (OMSimulator's ``.mat``): ``Aclass``, ``name``, ``dataInfo``,
    ``data_1`` (constants: two values per variable), ``data_2`` (time series, time first); binTrans or binNormal."""
    import scipy.io

    try:
        mat = scipy.io.loadmat(path, chars_as_strings=False)
    except Exception as error:  # scipy raises several kinds for a bad file
        raise RecordError(f"{path}: not a readable MAT file: {' '.join(str(error).split())}") from None
    missing = [k for k in ("name", "dataInfo", "data_2") if k not in mat]
    if missing:
        raise RecordError(f"{path}: not a result file of the Dymola/OMSimulator layout (no {', '.join(missing)})")
    aclass = _mat_strings(mat["Aclass"], False) if "Aclass" in mat else []
    transposed = not (len(aclass) > 3 and aclass[3] == "binNormal")
    names = _mat_strings(mat["name"], transposed)
    info = np.asarray(mat["dataInfo"])
    info = info.T if transposed else info  # one row per variable: block, signed 1-based column, ...
    blocks = {b: (np.asarray(mat[f"data_{b}"], dtype=float).T if transposed else
                  np.asarray(mat[f"data_{b}"], dtype=float)) for b in (1, 2) if f"data_{b}" in mat}
    series = blocks[2]  # (times, columns): column 0 is the time
    out: dict[str, tuple[np.ndarray, str | None]] = {}
    for i, name in enumerate(names):
        if i >= len(info):
            break
        block, column = int(info[i][0]), int(info[i][1])
        data = series if block in (0, 2) else blocks.get(1)
        if data is None or column == 0 or abs(column) > data.shape[1]:
            continue
        values = np.sign(column) * data[:, abs(column) - 1]
        if block == 1:  # a constant: its value at every time
            values = np.full(len(series), values[0])
        name = "time" if name.lower() == "time" else name
        if name in out:
            raise RecordError(f"{path}: variable {name!r} appears twice in the name matrix")
        out[name] = (values, None)
    return out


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


def read_record(path: str | Path, scenario: Scenario, instance: str, run_index: int = 0) -> Record:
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
    if suffix not in (".csv", ".parquet", ".mat"):
        raise RecordError(f"{path}: a record is a .csv, a .parquet or a MAT v4 result (.mat) file")
    columns = {".csv": _columns_csv, ".parquet": _columns_parquet, ".mat": _columns_mat}[suffix](path)
    interface = scenario.instances[instance].interface
    wanted = list(dict.fromkeys(c.output for c in scenario.connections if c.source == instance))
    found = {}
    for name in ["time", *wanted]:
        key = column_for(columns, name, instance, path)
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
    truth = {}
    for variable in interface.of_causality("parameter"):  # true values the record carries: constant columns
        if variable.name in wanted or variable.type != "Real":
            continue
        key = column_for(columns, variable.name, instance, path)
        if key is None:
            continue
        values, unit = columns[key]
        values = _to_si(values, unit, variable.unit, f"{path}: column {key!r}")
        if not (np.all(np.isfinite(values)) and np.all(values == values[0])):
            raise RecordError(f"{path}: column {key!r} (the true {variable.name}) is not one finite constant")
        truth[variable.name] = float(values[0])
    n = scenario.n_steps + 1
    if len(time) != n:
        raise RecordError(f"{path}: {len(time)} rows, the scenario's time grid has {n} "
                          f"({scenario.start:g} s to {scenario.stop:g} s every {scenario.step:g} s)")
    grid = scenario.start + np.arange(n) * scenario.step
    off = np.abs(time - grid)
    if off.max() > GRID_TOLERANCE * max(abs(scenario.stop), abs(scenario.start), scenario.step):
        k = int(np.argmax(off))
        raise RecordError(f"{path}: time {float(time[k])!r} s at row {k} is not the scenario's {float(grid[k])!r} s")
    record = Record(str(path), grid, found, truth)
    check_record(record, scenario, instance, {n: column_for(columns, n, instance, path) for n in found}, run_index)
    return record


def column_for(columns, name: str, instance: str, path) -> str | None:
    """The column of output ``name``: ``name``, ``INSTANCE.name`` or ``SYSTEM….INSTANCE.name``; RecordError when
    several columns give it (ambiguous), None when none does."""
    if name == "time":
        hits = [c for c in columns if c == "time" or c.endswith(".time")]
    else:
        hits = [c for c in columns if c in (name, f"{instance}.{name}") or c.endswith(f".{instance}.{name}")]
    if len(hits) > 1:
        raise RecordError(f"{path}: columns {', '.join(repr(h) for h in hits)} all give {name!r}: "
                          f"keep one")
    return hits[0] if hits else None


FIRST_ROW_QUANTA = 2.0
"""How far the first row may be from the site and injection, in output quanta: a rounded output is within
q/2 of the value, a truncated one within q; 2 q leaves a quantum of margin for a host's float arithmetic."""
SIGMA_MULTIPLE = 6.0
"""The sensor errors the plausibility bound allows, in prior σ (a 6σ draw is a 2e-9 event)."""
EARTH_RADIUS = 6378137.0
GRAVITY = 9.80665


def speed_bound(parameters, priors) -> float:
    """The largest plausible horizontal speed [m/s] of a GINS at rest given a velocity error v0 (docs/design.md §3).

    The Schuler loop conserves the amplitude |v0| of the injected error (Earth rate turns it between north
    and east, Foucault, without growing it). Only the sensor errors add to it: a horizontal accelerometer error
    b moves the oscillation's centre to b/ω_s and leaves a peak of 2 b/ω_s (ω_s = √(g/R)); a level gyro drift
    ε (bias, and mass unbalance × g) one of 2 R ε. With each at :data:`SIGMA_MULTIPLE` times its prior σ,
    plus the injections after t = 0 and a quantum:

        |v| ≤ |v0| + Σ|Δv_k| + 2 k (hypot(σ_bx, σ_by)/ω_s + R (hypot(σ_gx, σ_gy) + g hypot(σ_m…))) + q_v
    """
    p = {k: float(v) for k, v in parameters.items() if isinstance(v, (int, float))}
    amplitude = math.hypot(p.get("v0_north", 0.0), p.get("v0_east", 0.0))
    amplitude += sum(math.hypot(p.get(f"injection{k}_v_north", 0.0), p.get(f"injection{k}_v_east", 0.0))
                     for k in range(1, 10))
    omega = math.sqrt(GRAVITY / EARTH_RADIUS)
    accel = math.hypot(priors["accel_bias_x"], priors["accel_bias_y"])
    drift = math.hypot(priors["gyro_bias_x"], priors["gyro_bias_y"]) + GRAVITY * math.hypot(
        priors["mass_unbalance_ix"], priors["mass_unbalance_sx"], priors["mass_unbalance_iy"],
        priors["mass_unbalance_sy"])
    return amplitude + 2.0 * SIGMA_MULTIPLE * (accel / omega + EARTH_RADIUS * drift) + p.get("velocity_quantum", 0.0)


def check_record(record: Record, scenario: Scenario, instance: str, keys: Mapping[str, str],
                 run_index: int = 0) -> None:
    """RecordError (one line: record, column, row) unless every value is plausible and the first row is the
    scenario's site and injection within :data:`FIRST_ROW_QUANTA` quanta (the outputs it has of
    latitude, longitude, v_north, v_east)."""
    from ...components.estimation.calibration_bound import SENSOR_ERROR_NAMES, prior_sigma

    out, where = record.outputs, record.source
    resolved = scenario.resolved_parameters(run_index)
    p = resolved[instance]
    fed = [c.target for c in scenario.connections if c.source == instance]
    estimator = next((resolved[n] for n in dict.fromkeys(fed) if f"prior_{SENSOR_ERROR_NAMES[0]}" in resolved[n]), {})
    priors = dict(zip(SENSOR_ERROR_NAMES, prior_sigma({n: estimator[f"prior_{n}"] for n in SENSOR_ERROR_NAMES
                                                        if f"prior_{n}" in estimator})))
    for name in ("latitude",):
        if name in out:
            bad = np.flatnonzero(np.abs(out[name]) > math.pi / 2)
            if bad.size:
                k = int(bad[0])
                raise RecordError(f"{where}: column {keys[name]!r} row {k}: latitude {float(out[name][k])!r} rad "
                                  f"is outside [-pi/2, pi/2] (a unit in deg labelled rad?)")
    if "longitude" in out:
        bad = np.flatnonzero(np.abs(out["longitude"]) > 2 * math.pi)
        if bad.size:
            k = int(bad[0])
            raise RecordError(f"{where}: column {keys['longitude']!r} row {k}: longitude "
                              f"{float(out['longitude'][k])!r} rad is outside [-2 pi, 2 pi] (a unit in deg labelled rad?)")
    if "v_north" in out and "v_east" in out:
        bound = speed_bound(p, priors)
        speed = np.hypot(out["v_north"], out["v_east"])
        bad = np.flatnonzero(speed > bound)
        if bad.size:
            k = int(bad[0])
            column = keys["v_east"] if abs(out["v_east"][k]) >= abs(out["v_north"][k]) else keys["v_north"]
            raise RecordError(f"{where}: column {column!r} row {k}: horizontal speed {float(speed[k]):.6g} m/s "
                              f"exceeds the {bound:.6g} m/s that the injection's Schuler amplitude and 6-sigma "
                              f"sensor errors allow (a unit in ft/s labelled m/s?)")
    qp, qv = float(p.get("position_quantum", 0.0)), float(p.get("velocity_quantum", 0.0))
    expected = {"latitude": (p.get("latitude0"), qp, "latitude0", "rad"),
                "longitude": (p.get("longitude0"), qp, "longitude0", "rad"),
                "v_north": (p.get("v0_north"), qv, "v0_north", "m/s"),
                "v_east": (p.get("v0_east"), qv, "v0_east", "m/s")}
    for name in ("v_north", "v_east"):  # an injection slot due at the start is in the first row too
        value, quantum, parameter, unit = expected[name]
        at_start = [k for k in range(1, 10) if float(p.get(f"injection{k}_{name}", 0.0) or 0.0) != 0.0
                    and float(p.get(f"injection{k}_time", 1.0)) <= 1e-9]
        if value is not None and at_start:
            expected[name] = (float(value) + sum(float(p[f"injection{k}_{name}"]) for k in at_start), quantum,
                              " + ".join([parameter, *(f"injection{k}_{name}" for k in at_start)]), unit)
    for name, (value, quantum, parameter, unit) in expected.items():
        if name not in out or not isinstance(value, (int, float)):
            continue
        first = float(out[name][0])
        off = first - float(value)
        if name == "longitude":
            off = (off + math.pi) % (2 * math.pi) - math.pi
        tolerance = FIRST_ROW_QUANTA * quantum + 1e-12 * max(1.0, abs(float(value)))
        if abs(off) > tolerance:
            raise RecordError(f"{where}: column {keys[name]!r} row 0: {first!r} {unit} is not the scenario's "
                              f"{parameter} = {float(value)!r} {unit} within {FIRST_ROW_QUANTA:g} quanta "
                              f"({tolerance:.3g} {unit}; off by {off:.3g} {unit})")


def read_truth(path: str | Path, scenario: Scenario, instance: str) -> dict[str, float]:
    """The true values of the replaced instance's parameters given by the user (``calibrate --truth``) [SI].

    A YAML mapping ``name: value [unit]`` (``gyro_bias_x: 0.01 deg/h``; ``gins.gyro_bias_x`` also) or a CSV
    with a header ``parameter,value,unit`` (the unit column optional, SI then). RecordError (one line) on
    an unknown parameter, a unit of another dimension, a bad number.
    """
    from ..scenario.quantities import QuantityError, parse_quantity

    path = Path(path)
    if not path.is_file():
        raise RecordError(f"{path}: no such file")
    if path.suffix.lower() == ".csv":
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        if rows and not {"parameter", "value"} <= set(rows[0]):
            raise RecordError(f"{path}: a truth CSV has the columns parameter, value (and unit)")
        given = {r["parameter"].strip(): f"{r['value'].strip()} {(r.get('unit') or '').strip()}".strip()
                 for r in rows}
    else:
        import yaml

        try:
            given = yaml.safe_load(path.read_text(encoding="utf-8"))
        except yaml.YAMLError as error:
            raise RecordError(f"{path}: not YAML: {' '.join(str(error).split())}") from None
        if not isinstance(given, dict):
            raise RecordError(f"{path}: a truth file is a mapping 'parameter: value [unit]'")
    declared = scenario.instances[instance].interface.by_name
    out = {}
    for name, value in given.items():
        parameter = str(name).removeprefix(f"{instance}.")
        variable = declared.get(parameter)
        if variable is None or variable.causality != "parameter":
            raise RecordError(f"{path}: {name!r} is not a parameter of {instance}")
        try:
            out[parameter] = float(parse_quantity(value, variable.unit))
        except QuantityError as error:
            raise RecordError(f"{path}: {name}: {error}") from None
    return out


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
