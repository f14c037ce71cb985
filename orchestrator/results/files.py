"""The files of one run, and the generic estimates table.

:func:`write_results` writes into ``OUTDIR``:

- ``signals.parquet``: column ``time`` [s], then one column ``instance.variable``
  per recorded output (instance then declaration order); each field's
  metadata ``unit`` holds its SI unit.
- ``scenario.resolved.yaml``: the scenario with every parameter of every
  instance in SI (``"<value> <unit>"``, the drawn values marked), loadable
  as a scenario: running it repeats the run.
- ``summary.json``: scenario, backend, run index, steps, wall time [s],
  status, drawn values and the final value of every output with its unit.
- ``estimates.csv`` and ``estimates.md`` when some instance estimates
  parameters of another (see :func:`estimates`).
"""
from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..cosim.master import RunResult
from ..scenario.quantities import from_si

SIGNALS = "signals.parquet"
RESOLVED = "scenario.resolved.yaml"
SUMMARY = "summary.json"
ESTIMATES_CSV = "estimates.csv"
ESTIMATES_MD = "estimates.md"


# --------------------------------------------------------------------------- signals

@dataclass(frozen=True)
class Signals:
    """Recorded signals read back: time (n,) [s], values (n, ncols), names and SI units."""

    time: np.ndarray
    values: np.ndarray
    columns: tuple[str, ...]
    units: tuple[str, ...]

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.columns.index(name)]


def write_signals(path: str | Path, time: np.ndarray, values: np.ndarray,
                  columns: tuple[str, ...], units: tuple[str, ...], metadata: dict | None = None) -> None:
    """Write ``signals.parquet``: ``time`` then the columns, each with its unit as field metadata."""
    fields = [pa.field("time", pa.float64(), metadata={"unit": "s"})]
    fields += [pa.field(c, pa.float64(), metadata={"unit": u}) for c, u in zip(columns, units)]
    schema = pa.schema(fields, metadata={f"ginscal.{k}": str(v) for k, v in (metadata or {}).items()})
    arrays = [pa.array(np.ascontiguousarray(time, dtype=np.float64))]
    arrays += [pa.array(column) for column in np.ascontiguousarray(np.asarray(values).T)]
    pq.write_table(pa.Table.from_arrays(arrays, schema=schema), path)


def read_signals(path: str | Path) -> Signals:
    """Read a ``signals.parquet`` back."""
    table = pq.read_table(path)
    names = [name for name in table.column_names if name != "time"]
    units = tuple(table.schema.field(name).metadata[b"unit"].decode() for name in names)
    values = (np.column_stack([table.column(n).to_numpy() for n in names]) if names
              else np.empty((table.num_rows, 0)))
    return Signals(table.column("time").to_numpy(), values, tuple(names), units)


# --------------------------------------------------------------------------- resolved scenario

def _yaml_string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)  # a JSON string is a YAML double-quoted scalar


def _yaml_value(value: float | int, unit: str) -> str:
    """A parameter value that reads back exactly: an int, or "<repr> <SI unit>"."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return _yaml_string(repr(float(value)) if unit == "1" else f"{float(value)!r} {unit}")


def resolved_yaml(result: RunResult) -> str:
    """The text of ``scenario.resolved.yaml`` for a run."""
    s = result.scenario
    lines = [
        "# Resolved scenario: every parameter of every instance in SI, with the values",
        f"# drawn for run {result.run_index} marked; running this file repeats the run.",
        f"# source: {s.source}; backend: {result.backend}; run index: {result.run_index}",
    ]
    if s.random is not None:
        lines.append(f"# random: seed {s.random.seed}, run generator "
                     f"SeedSequence({s.random.seed}, spawn_key=({result.run_index},))")
    lines += [f"name: {_yaml_string(s.name)}", f"description: {_yaml_string(s.description)}",
              "time:"]
    lines += [f"  {key}: {_yaml_value(getattr(s, key), 's')}" for key in ("start", "stop", "step")]
    sigma = dict(s.random.normal) if s.random is not None else {}
    lines.append("instances:")
    for name, spec in s.instances.items():
        iface = spec.interface
        kind = (f"fmu: {_yaml_string(str(iface.fmu))}" if iface.fmu is not None
                else f"model: {_yaml_string(iface.identifier)}")
        lines += [f"  {name}:", f"    {kind}", "    parameters:"]
        for parameter in iface.of_causality("parameter"):
            value = result.parameters[name][parameter.name]
            line = f"      {parameter.name}: {_yaml_value(value, parameter.unit)}"
            if (name, parameter.name) in result.drawn:
                unit = "" if parameter.unit == "1" else f" {parameter.unit}"
                line += "  # drawn" + (f", 1-sigma {sigma[name, parameter.name]!r}{unit}"
                                       if (name, parameter.name) in sigma else " seed")
            lines.append(line)
    lines.append("connections:" + ("" if s.connections else " []"))
    lines += [f"  - {_yaml_string(str(c))}" for c in s.connections]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- estimates

@dataclass(frozen=True)
class Estimate:
    """One row of the estimates table, in ``unit`` (the parameter's display unit)."""

    instance: str
    model: str
    parameter: str
    source: str
    unit: str
    time: float
    true: float
    estimate: float
    error: float
    sigma: float


def estimates(result: RunResult) -> list[Estimate]:
    """The final estimates of every instance output pair ``est_NAME`` / ``sigma_NAME``.

    A pair counts when its instance is fed (connected) by an instance that has
    a parameter ``NAME``: that parameter's value used in the run is the true
    value. Values are given in the parameter's display unit (its SI unit if
    it declares none). With several such feeders the first in scenario order is used.
    """
    s = result.scenario
    if len(result.time) == 0:
        return []
    rows = []
    final = dict(zip(result.columns, result.values[-1]))
    for name, spec in s.instances.items():
        feeders = {c.source for c in s.connections if c.target == name}
        outputs = {v.name for v in spec.interface.recorded_outputs}
        for output in spec.interface.recorded_outputs:
            parameter = output.name.removeprefix("est_")
            if not output.name.startswith("est_") or f"sigma_{parameter}" not in outputs:
                continue
            for source in (n for n in s.instances if n in feeders):
                declared = s.instances[source].interface.by_name.get(parameter)
                if declared is None or declared.causality != "parameter":
                    continue
                unit = declared.display_unit or declared.unit
                true = float(result.parameters[source][parameter])
                est = float(final[f"{name}.{output.name}"])
                sig = float(final[f"{name}.sigma_{parameter}"])
                rows.append(Estimate(name, spec.model, parameter, source, unit, float(result.time[-1]),
                                     from_si(true, unit), from_si(est, unit),
                                     from_si(est - true, unit), from_si(sig, unit)))
                break
    return rows


def estimates_markdown(rows: list[Estimate]) -> str:
    """One markdown table per estimating instance."""
    parts = []
    for instance in dict.fromkeys(r.instance for r in rows):
        mine = [r for r in rows if r.instance == instance]
        parts += [f"### {instance} ({mine[0].model}): estimates at t = {mine[0].time:g} s", "",
                  "| parameter | unit | true | estimate | error | σ | error/σ |",
                  "|---|---|---:|---:|---:|---:|---:|"]
        for r in mine:
            ratio = r.error / r.sigma if r.sigma > 0 else math.nan
            parts.append(f"| {r.source}.{r.parameter} | {r.unit} | {r.true:.4g} | {r.estimate:.4g} "
                         f"| {r.error:.3g} | {r.sigma:.3g} | {ratio:.2f} |")
        parts.append("")
    return "\n".join(parts)


def write_estimates(out_dir: Path, rows: list[Estimate]) -> list[Path]:
    """Write ``estimates.csv`` and ``estimates.md`` (nothing when there are no rows)."""
    if not rows:
        return []
    with open(out_dir / ESTIMATES_CSV, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["instance", "model", "parameter", "source", "unit", "time_s",
                         "true", "estimate", "error", "sigma"])
        for r in rows:
            writer.writerow([r.instance, r.model, r.parameter, r.source, r.unit, repr(r.time),
                             repr(r.true), repr(r.estimate), repr(r.error), repr(r.sigma)])
    (out_dir / ESTIMATES_MD).write_text(estimates_markdown(rows), encoding="utf-8")
    return [out_dir / ESTIMATES_CSV, out_dir / ESTIMATES_MD]


# --------------------------------------------------------------------------- summary

def _number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def summary(result: RunResult) -> dict:
    """The content of ``summary.json``."""
    s = result.scenario
    final = result.values[-1] if len(result.time) else [math.nan] * len(result.columns)
    units = {f"{name}.{v.name}": v.unit for name, spec in s.instances.items()
             for v in spec.interface.of_causality("parameter")}
    failure = result.failure
    return {
        "scenario": s.name, "source": s.source, "backend": result.backend,
        "run_index": result.run_index, "steps": s.n_steps, "rows": int(len(result.time)),
        "start_s": s.start, "stop_s": s.stop, "step_s": s.step,
        "wall_time_s": result.wall_time, "status": result.status,
        "failure": None if failure is None else {
            "instance": failure.instance, "time_s": failure.time, "message": failure.message},
        "drawn": {f"{i}.{p}": {"value": v, "unit": units[f"{i}.{p}"]}
                  for (i, p), v in result.drawn.items()},
        "final_time_s": float(result.time[-1]) if len(result.time) else None,
        "final": {c: {"value": _number(v), "unit": u}
                  for c, v, u in zip(result.columns, final, result.units)},
    }


def _write_files(result: RunResult, folder: Path) -> dict[str, Path]:
    """Write the run's files into ``folder``; returns name → path."""
    s = result.scenario
    write_signals(folder / SIGNALS, result.time, result.values, result.columns, result.units,
                  {"scenario": s.name, "backend": result.backend, "run_index": result.run_index,
                   "status": result.status})
    (folder / RESOLVED).write_text(resolved_yaml(result), encoding="utf-8")
    (folder / SUMMARY).write_text(json.dumps(summary(result), indent=2, ensure_ascii=False) + "\n",
                                  encoding="utf-8")
    paths = {SIGNALS: folder / SIGNALS, RESOLVED: folder / RESOLVED, SUMMARY: folder / SUMMARY}
    paths.update({p.name: p for p in write_estimates(folder, estimates(result))})
    return paths


def write_results(result: RunResult, out_dir: str | Path) -> dict[str, Path]:
    """Write the run's files into ``out_dir`` so that no reader ever sees a half-written set.

    The files are written into a hidden staging folder in ``out_dir``;
    ``summary.json`` is removed, result files of an earlier run that this one
    does not write are removed, the new files are moved in (``os.replace``:
    each appears whole), and ``summary.json`` comes last. Returns name → path.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".ginscal-partial-", dir=out_dir))
    try:
        staged = _write_files(result, stage)
        (out_dir / SUMMARY).unlink(missing_ok=True)
        for name in (SIGNALS, RESOLVED, ESTIMATES_CSV, ESTIMATES_MD):
            if name not in staged:
                (out_dir / name).unlink(missing_ok=True)
        for name in sorted(staged, key=lambda n: n == SUMMARY):
            os.replace(staged[name], out_dir / name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    result.out_dir = out_dir
    return {name: out_dir / name for name in staged}
