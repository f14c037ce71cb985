"""Post-run analyses: instances that are not stepped but read the whole recorded run (docs/design.md §4a).

An instance whose model has ``kind == "analysis"`` (a built-in model of
``ginscal.components.MODELS`` with an ``analyse(time, inputs)`` method) runs
once, after the co-simulation, on the full-rate recorded signals connected
to its inputs (its connections, as a filter's). Its outputs become columns
``instance.output`` of the recording: NaN at every row except the last,
which holds the analysis result at the final time (a failed run keeps no
analysis columns: every row it records is finite; an analysis that fails in a run that went on
has NaN columns, an estimator's failure, see ..master), so that the result files,
the Monte Carlo summary and the viewers treat it like a filter's final
value. The orchestrator knows only the model's ``kind``, its declarations
and ``analyse``.
"""
from __future__ import annotations

import dataclasses
import time as _time
from dataclasses import dataclass

import numpy as np

from ...components import MODELS
from ...components.variables import raise_if_interrupted
from ..scenario import Scenario


class AnalysisFailure(RuntimeError):
    """An analysis refused its record or failed; ``instance`` names it, the message says why (one line)."""

    def __init__(self, instance: str, message: str):
        super().__init__(f"{instance}: {message}")
        self.instance = instance
        self.message = message


@dataclass(frozen=True)
class AnalysisResult:
    """The outputs of every analysis of a run: columns, units, values at the final time, seconds taken."""

    columns: tuple[str, ...]
    units: tuple[str, ...]
    final: np.ndarray
    seconds: dict[str, float]
    failed: dict[str, str] = dataclasses.field(default_factory=dict)
    """analysis → why it failed, for those of ``go_on`` that failed (their ``final`` values NaN)."""


def analysis_columns(scenario: Scenario) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``instance.output`` and SI unit of every recorded output of the scenario's analyses, in instance order."""
    columns, units = [], []
    for name, spec in scenario.instances.items():
        if spec.is_analysis:
            for v in spec.interface.recorded_outputs:
                columns.append(f"{name}.{v.name}")
                units.append(v.unit)
    return tuple(columns), tuple(units)


def run_analyses(scenario: Scenario, parameters: dict, time: np.ndarray, values: np.ndarray,
                 columns: tuple[str, ...], go_on=frozenset()) -> AnalysisResult:
    """Run every analysis of ``scenario`` on the recorded signals (time (n,), values (n, c) in ``columns``).

    Parameters
    ----------
    parameters : instance → parameter → value [SI] of the run.
    go_on : the analyses whose failure the others survive (estimators): recorded in ``failed``.

    Raises
    ------
    AnalysisFailure
        An analysis not in ``go_on`` raised (its message, one line).
    """
    index = {c: i for i, c in enumerate(columns)}
    out_columns, units = analysis_columns(scenario)
    final, seconds, failed = [], {}, {}
    for name, spec in scenario.instances.items():
        if not spec.is_analysis:
            continue
        started = _time.perf_counter()
        inputs = {c.input: values[:, index[f"{c.source}.{c.output}"]]
                  for c in scenario.connections if c.target == name}
        try:
            model = MODELS[spec.model](dict(parameters[name]))
            result = model.analyse(time, inputs)
            final += [float(result[v.name]) for v in spec.interface.recorded_outputs]
        except Exception as error:  # any exception of the analysis is its failure
            raise_if_interrupted(error)
            message = f"analysis raised {type(error).__name__}: {' '.join(str(error).split())}"
            if name not in go_on:
                raise AnalysisFailure(name, message) from None
            failed[name] = message
            final += [np.nan] * len(spec.interface.recorded_outputs)
            continue
        seconds[name] = _time.perf_counter() - started
    return AnalysisResult(out_columns, units, np.array(final, dtype=float), seconds, failed)


def fill_analyses(recording: np.ndarray, cosim_columns: int, result: AnalysisResult) -> None:
    """Write the analysis columns of a recording (n, c): NaN, the last row ``result.final``.

    ``recording[:, :cosim_columns]`` is the co-simulation's, left as it is;
    the columns after it are the analyses' (:func:`analysis_columns` order).
    """
    recording[:, cosim_columns:] = np.nan
    if len(recording):
        recording[-1, cosim_columns:] = result.final
