"""The estimates table of a run: what every estimating instance found, against the true values.

An instance "estimates" a parameter ``NAME`` of another when it has the
output pair ``est_NAME`` / ``sigma_NAME`` and is fed by an instance with a
parameter ``NAME`` (see :func:`estimates`). Written as ``estimates.csv`` and
``estimates.md``. The true values are the run's parameters (``ginscal run``),
or only those given (``ginscal calibrate``: ``--truth`` or a record that
carries them): a table without any has no true, error and error/σ columns.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

from ..scenario.quantities import from_si
from .recording import Recording

ESTIMATES_CSV = "estimates.csv"
ESTIMATES_MD = "estimates.md"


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
    """``true`` and ``error`` are NaN when the true value is not known (:func:`estimates` ``truth``)."""

    @property
    def known(self) -> bool:
        """The true value is known."""
        return math.isfinite(self.true)


def estimates(result: Recording, truth: Mapping[str, Mapping[str, float]] | None = None) -> list[Estimate]:
    """The final estimates of every instance output pair ``est_NAME`` / ``sigma_NAME``.

    A pair counts when its instance is fed (connected) by an instance that has
    a parameter ``NAME``: that parameter's value used in the run is the true
    value — or, with ``truth`` (instance → parameter → true value [SI]), the
    value given there, NaN where none is (a recorded test: no invented truth). Values are given in the parameter's display unit (its SI unit if
    it declares none). With several such feeders the first in scenario order is used.
    """
    s = result.scenario
    if len(result.time) == 0:
        return []
    rows = []
    final = dict(zip(result.columns, result.values[-1]))
    failed = {f.instance for f in result.failures}
    for name, spec in s.instances.items():
        if name in failed:  # its outputs are NaN from its failure on: a FAILED banner instead (estimates_markdown)
            continue
        feeders = {c.source for c in s.connections if c.target == name}
        outputs = {v.name for v in spec.interface.recorded_outputs}
        for output in spec.interface.recorded_outputs:
            parameter = output.name.removeprefix("est_")
            if not output.name.startswith("est_") or f"sigma_{parameter}" not in outputs \
                    or f"{name}.{output.name}" not in final:  # an analysis of a failed run: not recorded
                continue
            for source in (n for n in s.instances if n in feeders):
                declared = s.instances[source].interface.by_name.get(parameter)
                if declared is None or declared.causality != "parameter":
                    continue
                unit = declared.display_unit or declared.unit
                true = (float(result.parameters[source][parameter]) if truth is None
                        else float(truth.get(source, {}).get(parameter, math.nan)))
                est = float(final[f"{name}.{output.name}"])
                sig = float(final[f"{name}.sigma_{parameter}"])
                rows.append(Estimate(name, spec.model, parameter, source, unit, float(result.time[-1]),
                                     from_si(true, unit), from_si(est, unit),
                                     from_si(est - true, unit), from_si(sig, unit)))
                break
    return rows


def failed_banner(failure) -> str:
    """The FAILED line of an estimator that failed while the run went on."""
    return (f"### {failure.instance}: FAILED at t = {failure.time:g} s: {failure.message} "
            f"(no estimates: its outputs are NaN from then on; the other instances ran on)")


def estimates_markdown(rows: list[Estimate], failures=()) -> str:
    """One markdown table per estimating instance, after a FAILED banner line per failed estimator."""
    parts = []
    for failure in failures:
        parts += [failed_banner(failure), ""]
    for instance in dict.fromkeys(r.instance for r in rows):
        mine = [r for r in rows if r.instance == instance]
        parts += [f"### {instance} ({mine[0].model}): estimates at t = {mine[0].time:g} s", ""]
        if any(r.known for r in mine):
            parts += ["| parameter | unit | true | estimate | error | σ | error/σ |",
                      "|---|---|---:|---:|---:|---:|---:|"]
            for r in mine:
                ratio = r.error / r.sigma if r.sigma > 0 else math.nan
                true, error, ratio = ((f"{r.true:.4g}", f"{r.error:.3g}", f"{ratio:.2f}") if r.known
                                      else ("—", "—", "—"))
                parts.append(f"| {r.source}.{r.parameter} | {r.unit} | {true} | {r.estimate:.4g} "
                             f"| {error} | {r.sigma:.3g} | {ratio} |")
        else:  # a recorded test without its true values: nothing to compare with
            parts += ["| parameter | unit | estimate | σ |", "|---|---|---:|---:|"]
            for r in mine:
                parts.append(f"| {r.source}.{r.parameter} | {r.unit} | {r.estimate:.4g} | {r.sigma:.3g} |")
        parts.append("")
    return "\n".join(parts)


def write_estimates(out_dir: Path, rows: list[Estimate], failures=()) -> list[Path]:
    """Write ``estimates.csv`` and ``estimates.md`` (nothing when there are no rows and no failed estimator)."""
    if not rows and not failures:
        return []
    known = any(r.known for r in rows)  # none: a recorded test without its true values, no true/error columns
    with open(out_dir / ESTIMATES_CSV, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["instance", "model", "parameter", "source", "unit", "time_s",
                         *(["true"] if known else []), "estimate", *(["error"] if known else []), "sigma"])
        for r in rows:
            writer.writerow([r.instance, r.model, r.parameter, r.source, r.unit, repr(r.time),
                             *([repr(r.true)] if known else []), repr(r.estimate),
                             *([repr(r.error)] if known else []), repr(r.sigma)])
    (out_dir / ESTIMATES_MD).write_text(estimates_markdown(rows, failures), encoding="utf-8")
    return [out_dir / ESTIMATES_CSV, out_dir / ESTIMATES_MD]
