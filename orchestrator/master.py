"""The fixed-step Jacobi co-simulation master (DESIGN.md §5).

Time points are computed, never accumulated: t_k = t0 + k·h. The master
initialises every instance (setupExperiment(t0, stop), parameters,
enter/exit initialization mode), reads every output at t0 and records it as
row 0; then for k = 0 … n−1 it sets every connected input from the outputs
at t_k, steps every instance t_k → t_k + h, reads every output (now at
t_{k+1}) and records it as row k + 1. Unconnected inputs keep their start
values. The instances read inputs from and write outputs to one vector of
current outputs, copied into the recording once per step.

The recording is preallocated, (n + 1, n_columns) float64, columns
``instance.variable`` for every Real output in instance then declaration
order. A :class:`Master` keeps its instances between runs (Monte Carlo
resets and reuses them); :func:`run_scenario` is the one-call API.
"""
from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .backends import BACKENDS, Instance, InstanceFailure
from .scenario import Scenario
from .sinks import RunInfo, Sink

DEFAULT_BLOCK_STEPS = 100
"""Steps between two :meth:`Sink.block` calls."""


@dataclass(frozen=True)
class Failure:
    """Why a run stopped: which instance, at which time [s], what it said."""

    instance: str
    time: float
    message: str

    def __str__(self) -> str:
        return f"instance {self.instance} failed at t = {self.time:g} s: {self.message}"


@dataclass
class RunResult:
    """The outcome of one run.

    Attributes
    ----------
    scenario : the scenario run.
    backend : "fmu" or "direct".
    run_index : which draw of the scenario's random parameters.
    time : (n_rows,) [s]; n_rows = n_steps + 1 unless the run failed.
    values : (n_rows, n_columns) recorded outputs [SI].
    columns, units : "instance.variable" and SI unit of each column.
    parameters : instance → parameter → value used [SI].
    drawn : (instance, parameter) → drawn value [SI].
    status : "ok" or "failed: <why>".
    failure : the :class:`Failure`, or None.
    wall_time : seconds of wall-clock time, initialization included.
    """

    scenario: Scenario
    backend: str
    run_index: int
    time: np.ndarray
    values: np.ndarray
    columns: tuple[str, ...]
    units: tuple[str, ...]
    parameters: dict[str, dict[str, float | int]]
    drawn: dict[tuple[str, str], float | int]
    status: str
    failure: Failure | None = None
    wall_time: float = 0.0
    out_dir: Path | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        return self.failure is None

    def column(self, name: str) -> np.ndarray:
        """The recorded values of ``"instance.variable"``, shape (n_rows,)."""
        return self.values[:, self.columns.index(name)]


class Master:
    """A Jacobi master over one scenario's instances, reusable across runs.

    Parameters
    ----------
    scenario : the validated scenario.
    backend : "fmu" (fmpy FMU2Slave) or "direct" (the component classes).

    Raises
    ------
    InstanceFailure
        An instance could not be created (e.g. fmi2Instantiate failed).
    """

    def __init__(self, scenario: Scenario, backend: str = "fmu"):
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend {backend!r} (choose from {', '.join(BACKENDS)})")
        self.scenario = scenario
        self.backend = backend
        first_column, columns, units = {}, [], []
        for name, spec in scenario.instances.items():
            first_column[name] = len(columns)
            for v in spec.interface.recorded_outputs:
                columns.append(f"{name}.{v.name}")
                units.append(v.unit)
        self.columns, self.units = tuple(columns), tuple(units)
        index = {c: i for i, c in enumerate(columns)}
        self.events: list[tuple[str, str, str]] = []
        self.current = np.zeros(len(columns))
        self.instances: list[Instance] = []
        try:
            for name, spec in scenario.instances.items():
                feeds = [c for c in scenario.connections if c.target == name]
                self.instances.append(BACKENDS[backend](
                    name, spec.interface, tuple(c.input for c in feeds),
                    tuple(index[f"{c.source}.{c.output}"] for c in feeds),
                    first_column[name], self.current, self.events))
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> "Master":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Free every instance (a fatal FMU is left alone)."""
        for instance in self.instances:
            instance.close()
        self.instances = []

    def run_info(self, run_index: int, parameters: dict) -> RunInfo:
        s = self.scenario
        return RunInfo(s.name, run_index, s.start, s.step, s.n_steps,
                       {n: spec.model for n, spec in s.instances.items()},
                       parameters, self.columns, self.units)

    def run(self, run_index: int = 0, sinks: Sequence[Sink] = (),
            block_steps: int = DEFAULT_BLOCK_STEPS) -> RunResult:
        """One run with the draws of ``run_index``; sinks are told as it goes."""
        s = self.scenario
        parameters = s.resolved_parameters(run_index)
        drawn = s.drawn(run_index)
        t0, h, n = s.start, s.step, s.n_steps
        time = t0 + np.arange(n + 1, dtype=np.float64) * h
        values = np.empty((n + 1, len(self.columns)))
        started = _time.perf_counter()
        for sink in sinks:
            sink.start(self.run_info(run_index, parameters))
        self._event(sinks, t0, "info", f"run {run_index} of {s.name} started ({self.backend} backend, "
                                       f"{n} steps of {h:g} s)")
        rows, emitted, failure, t = 0, 0, None, t0
        try:
            current = self.current
            current[:] = np.nan
            for instance in self.instances:
                instance.initialize(parameters[instance.name], t0, s.stop)
            for instance in self.instances:
                instance.get_outputs()
            values[0] = current
            rows = 1
            setters = [i.set_inputs for i in self.instances if i.inputs]
            steppers = [i.do_step for i in self.instances]
            getters = [i.get_outputs for i in self.instances]
            events = self.events
            for k in range(n):
                t = t0 + k * h
                for set_inputs in setters:
                    set_inputs()
                for do_step in steppers:
                    do_step(t, h)
                for get_outputs in getters:
                    get_outputs()
                values[k + 1] = current
                rows = k + 2
                if events:
                    self._drain(sinks, t + h)
                if rows - emitted >= block_steps:
                    emitted = self._block(sinks, time, values, emitted, rows)
        except InstanceFailure as error:
            failure = Failure(error.instance, t, error.message)
        finally:
            failure = self._terminate(failure, t)
        wall = _time.perf_counter() - started
        self._drain(sinks, float(time[rows - 1]) if rows else t0)
        self._block(sinks, time, values, emitted, rows)
        status = "ok" if failure is None else f"failed: {failure}"
        if failure is None:
            self._event(sinks, float(time[rows - 1]), "info", f"run finished in {wall:.3f} s")
        else:
            self._event(sinks, failure.time, "error", str(failure))
        for sink in sinks:
            sink.finish(status)
        return RunResult(s, self.backend, run_index, time[:rows], values[:rows], self.columns,
                         self.units, parameters, drawn, status, failure, wall)

    def _terminate(self, failure: Failure | None, t: float) -> Failure | None:
        """Terminate every instance that can be; the first failure wins."""
        for instance in self.instances:
            try:
                instance.terminate()
            except InstanceFailure as error:
                failure = failure or Failure(error.instance, t, error.message)
        return failure

    def _drain(self, sinks: Iterable[Sink], t: float) -> None:
        pending, self.events[:] = list(self.events), []
        for instance, level, message in pending:
            self._event(sinks, t, level, f"{instance}: {message}")

    @staticmethod
    def _event(sinks: Iterable[Sink], t: float, level: str, message: str) -> None:
        for sink in sinks:
            sink.event(t, level, message)

    @staticmethod
    def _block(sinks: Iterable[Sink], time: np.ndarray, values: np.ndarray, start: int, stop: int) -> int:
        if stop > start and sinks:
            t_block, v_block = time[start:stop], values[start:stop]
            t_block.flags.writeable = v_block.flags.writeable = False
            for sink in sinks:
                sink.block(t_block, v_block)
        return stop


def run_scenario(scenario: Scenario, backend: str = "fmu", run_index: int = 0,
                 sinks: Sequence[Sink] = (), out_dir: str | Path | None = None,
                 block_steps: int = DEFAULT_BLOCK_STEPS) -> RunResult:
    """Run one scenario once; with ``out_dir``, write the result files there.

    See :func:`ginscal.orchestrator.results.write_results` for the files.
    """
    with Master(scenario, backend) as master:
        result = master.run(run_index, sinks, block_steps)
    if out_dir is not None:
        from .results import write_results

        write_results(result, out_dir)
    return result
