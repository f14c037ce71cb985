"""The estimation errors of a batch's finished runs, read from its run files only (docs/design.md §6).

For every estimating instance (filter case) and every parameter it
estimates — an output pair ``est_NAME`` / ``sigma_NAME`` fed by an instance
with a parameter ``NAME``, paired by :func:`ginscal.orchestrator.results.estimates.estimates`
— the estimation error x̂ − x of each run over the recorded times, with x the
run's drawn (true) value read from the run file, and the filter's σ. The runs
of the session that just wrote their files may be taken from what the batch
kept of them (:class:`HeldRuns`: the same numbers as the files read back).
"""
from __future__ import annotations

import json
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path

import numpy as np

from ..results.estimates import estimates
from ..results.recording import Recording
from ..scenario import Scenario
from .identity import BatchError
from .runs import RUNS_DIR, as_read_back, read_run, scan_runs


@dataclass(frozen=True)
class Pair:
    """One estimated parameter of one estimating instance."""

    instance: str
    model: str
    parameter: str
    source: str
    unit: str
    """display unit of the true parameter"""
    prior: float
    """prior 1σ [SI] (the instance's ``prior_<parameter>``), NaN when it has none"""
    description: str


@dataclass(frozen=True)
class BatchCurves:
    """Estimation errors and filter σ of every finished run, over the recorded times.

    Attributes
    ----------
    runs : (R,) indices of the finished runs, ascending.
    failed : run index → message, for the runs of the batch that failed.
    time : (T,) recorded times [s], the same for every run.
    pairs : the estimated parameters.
    errors, sigmas : (instance, parameter) → (R, T) x̂ − x and the filter's σ [SI].
    correlations : (instance, a, b) → (R, T) the instance's correlation of its estimates of
        parameters a and b, from its outputs ``corr_<a>__<b>`` (for the full NEES, :mod:`.nees`).
    """

    runs: np.ndarray
    failed: dict[int, str]
    time: np.ndarray
    pairs: tuple[Pair, ...]
    errors: dict[tuple[str, str], np.ndarray]
    sigmas: dict[tuple[str, str], np.ndarray]
    correlations: dict[tuple[str, str, str], np.ndarray] = field(default_factory=dict)

    def by_instance(self) -> dict[str, list[Pair]]:
        """Estimating instance → its pairs, both in scenario order."""
        out: dict[str, list[Pair]] = {}
        for p in self.pairs:
            out.setdefault(p.instance, []).append(p)
        return out


READERS = 2
"""Threads reading run files at once (the parquet decoding releases the GIL)."""


def curve_columns(scenario: Scenario, first: Recording) -> list[str]:
    """The recorded columns the curves read of every run, told by one finished run ``first`` (with its
    parameters): ``est_`` and ``sigma_`` of every pair, then the correlation columns (:func:`correlation_columns`)."""
    pairs = _pairs(scenario, first)
    return _columns(pairs, correlation_columns(first.columns, pairs))


def _columns(pairs, corr_columns: dict) -> list[str]:
    columns = [c for p in pairs for c in (f"{p.instance}.est_{p.parameter}", f"{p.instance}.sigma_{p.parameter}")]
    return columns + list(corr_columns.values())


class HeldRuns:
    """The finished runs of this session as :func:`load_curves` reads them back, kept as their files are written.

    ``records``: run index → :func:`~.runs.as_read_back` of its recording, the columns of
    :func:`curve_columns` only (told by the first run added), so that the summary need not read the
    files just written again.
    """

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.columns: list[str] | None = None
        self.records: dict[int, Recording] = {}

    def add(self, record: Recording) -> BatchCurves:
        """Keep a finished (``ok``) run's curve columns; returns the curves of this run alone (R = 1)."""
        if self.columns is None:
            self.columns = curve_columns(self.scenario, as_read_back(record, self.scenario, record.columns))
        kept = self.records[record.run_index] = as_read_back(record, self.scenario, self.columns)
        return curves_of_runs(self.scenario, [kept], 1)


def load_curves(out_dir: Path, scenario: Scenario, runs: int, held: HeldRuns | None = None) -> BatchCurves:
    """Read runs 0 … ``runs`` − 1 of the batch in ``out_dir`` (BatchError if none finished).

    The first finished run is read whole (it tells the pairs and correlation columns), the others
    only those columns, :data:`READERS` at a time. A run that ``held`` holds with those columns is taken
    from it instead of its file (and dropped from it, so that the memory is not held twice).
    """
    on_disk = scan_runs(Path(out_dir) / RUNS_DIR)
    indices = [k for k in sorted(on_disk.finished) if k < runs]
    failed = {k: json.loads(p.read_text(encoding="utf-8")).get("message", "")
              for k, p in sorted(on_disk.failed.items()) if k < runs}
    if not indices:
        raise BatchError(f"{out_dir}: no finished run among runs 0-{runs - 1}: nothing to summarize")
    kept = held.records if held is not None else {}
    first = kept.pop(indices[0], None) or read_run(on_disk.finished[indices[0]], scenario)

    def run(k: int) -> Recording:
        record = kept.pop(k, None)
        if record is not None and list(record.columns) == columns:
            return record
        return read_run(on_disk.finished[k], scenario, columns)

    columns = curve_columns(scenario, first)
    pool = ThreadPoolExecutor(READERS)
    try:
        rest = pool.map(run, indices[1:])
        return curves_of_runs(scenario, chain([first], rest), len(indices), failed,
                              lambda r: f"{on_disk.finished[indices[r]]}: its recorded times differ from those of "
                                        f"run {indices[0]}")
    finally:
        pool.shutdown(cancel_futures=True)  # a bad file: the reads not started yet are dropped


def curves_of_runs(scenario: Scenario, recordings, count: int, failed: dict[int, str] | None = None,
                   differs=lambda r: f"run {r}: its recorded times differ from those of the first") -> BatchCurves:
    """The curves of ``count`` finished runs given as read back (:func:`~.runs.read_run` with ``scenario``),
    in the order given; the first tells the pairs and correlation columns. BatchError if the times of
    one differ from the first's (``differs(r)`` its message)."""
    recordings = iter(recordings)
    first = next(recordings)
    pairs, time = _pairs(scenario, first), first.time
    corr_columns = correlation_columns(first.columns, pairs)
    shape = (count, len(time))
    errors = {(p.instance, p.parameter): np.empty(shape) for p in pairs}
    sigmas = {(p.instance, p.parameter): np.empty(shape) for p in pairs}
    correlations = {key: np.empty(shape) for key in corr_columns}
    indices = []
    for r, result in enumerate(chain([first], recordings)):
        if not np.array_equal(result.time, time):
            raise BatchError(differs(r))
        at = {c: j for j, c in enumerate(result.columns)}
        for p in pairs:
            true = float(result.parameters[p.source][p.parameter])
            errors[p.instance, p.parameter][r] = result.values[:, at[f"{p.instance}.est_{p.parameter}"]] - true
            sigmas[p.instance, p.parameter][r] = result.values[:, at[f"{p.instance}.sigma_{p.parameter}"]]
        for key, column in corr_columns.items():
            correlations[key][r] = result.values[:, at[column]]
        indices.append(result.run_index)
    return BatchCurves(np.array(indices), failed or {}, time, pairs, errors, sigmas, correlations)


def correlation_columns(columns, pairs) -> dict[tuple[str, str, str], str]:
    """(instance, a, b) → column ``instance.corr_<a>__<b>`` for the estimated parameters a, b of each instance.

    Generic: any recorded output named ``corr_<a>__<b>`` of an estimating
    instance whose a and b are two of the parameters it estimates.
    """
    estimated = {}
    for p in pairs:
        estimated.setdefault(p.instance, set()).add(p.parameter)
    found = {}
    for column in columns:
        instance, _, variable = column.partition(".")
        a, sep, b = variable.removeprefix("corr_").partition("__")
        if variable.startswith("corr_") and sep and {a, b} <= estimated.get(instance, set()) and a != b:
            found[instance, a, b] = column
    return found


def _pairs(scenario: Scenario, result: Recording) -> tuple[Pair, ...]:
    pairs = []
    for row in estimates(result):
        prior = result.parameters[row.instance].get(f"prior_{row.parameter}", math.nan)
        declared = scenario.instances[row.source].interface.by_name[row.parameter]
        pairs.append(Pair(row.instance, row.model, row.parameter, row.source, row.unit, float(prior),
                          declared.description))
    return tuple(pairs)


def record_curves(recorder, curves: BatchCurves, crb: dict[tuple[str, str], np.ndarray] | None = None) -> None:
    """Send every run to a Rerun :class:`~ginscal.orchestrator.viz.mc.McRecorder`, then finish it
    with the Cramér–Rao bound σ ``crb`` ((instance, parameter) → (T,) [SI] at ``curves.time``), if given."""
    for i, k in enumerate(curves.runs):
        errors, sigmas = {}, {}
        for (instance, parameter), e in curves.errors.items():
            errors.setdefault(instance, {})[parameter] = e[i]
            sigmas.setdefault(instance, {})[parameter] = curves.sigmas[instance, parameter][i]
        recorder.add_run(int(k), curves.time, errors, sigmas)
    bound: dict = {}
    for (instance, parameter), sigma in (crb or {}).items():
        bound.setdefault(instance, {})[parameter] = sigma
    recorder.finish(bound=bound)
