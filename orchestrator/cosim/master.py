"""The fixed-step Jacobi co-simulation master (docs/design.md §5).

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
order; the columns of the post-run analyses (:mod:`.analysis`: not
stepped, run once on the recording when the co-simulation ends) come after
them, NaN except in the last row. A :class:`Master` keeps its instances between runs (Monte Carlo
resets and reuses them); :func:`~.records.run_scenario` is the one-call API (every backend).

When things go wrong (docs/guarantees.md) a run is neither a crash nor a
silent NaN: :meth:`Master.run` returns a
:class:`~ginscal.orchestrator.results.recording.Recording` with ``status``
"failed: …" and a :class:`~ginscal.orchestrator.results.recording.Failure` naming the instance, the time and the
reason, with the rows recorded before the failure. Causes: an instance
failure (:class:`~.instance.InstanceFailure`: a model exception, an FMU
status above warning), a non-finite output (the first row holding one ends
the recording, so every recorded row is finite; rows are checked before the
sinks see them and at the end), a drawn parameter outside its declared
range, a recording larger than the machine's memory, or a stop request
(:meth:`Master.request_stop`, e.g. Ctrl-C in the CLI); see
:class:`Failure` for its time. An *estimator* that fails (:func:`estimators`:
an instance whose outputs nothing reads) does not stop the run: it is not
called again, its columns are NaN from the row after its failure on, the
others run on, and the recording says "partial: …" with the failure in
``Recording.failures``.
"""
from __future__ import annotations

import functools
import os
import time as _time
from typing import Iterable, Mapping, Sequence

import numpy as np

from ..results.recording import Failure, Recording
from ..scenario import Scenario
from .analysis import AnalysisFailure, analysis_columns, fill_analyses, run_analyses
from .direct import DirectInstance
from .fmu import FmuInstance
from .instance import Instance, InstanceFailure
from .recorded import Record, RecordedInstance
from .sinks import RunInfo, Sink

DEFAULT_BLOCK_STEPS = 100
"""Steps between two :meth:`Sink.block` calls."""
BACKENDS: dict[str, type[Instance]] = {"fmu": FmuInstance, "direct": DirectInstance}
"""Backend name → instance class."""


def physical_memory() -> int | None:
    """Bytes of physical memory of this machine, or None if unknown."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def first_nonfinite(values: np.ndarray, start: int, stop: int) -> tuple[int, int] | None:
    """(row, column) of the first non-finite entry of ``values[start:stop]`` in row order, or None."""
    finite = np.isfinite(values[start:stop])
    if finite.all():
        return None
    row, column = np.argwhere(~finite)[0]
    return start + int(row), int(column)


def estimators(scenario: Scenario) -> frozenset[str]:
    """The scenario's estimators: instances fed by others (a connected input) whose outputs no instance reads.

    Derived from the connections: a filter or a post-run analysis that only reads the GINS and the true
    model. An estimator that fails is marked failed (its time and reason) and the run goes on without it:
    its outputs are NaN from the row after its failure (every row, for an analysis), the others' are
    what they would be without it. Any other instance that fails (the GINS, the true model, an instance
    whose outputs feed another) stops the run.
    """
    read = {c.source for c in scenario.connections}
    fed = {c.target for c in scenario.connections}
    return frozenset(name for name in scenario.instances if name in fed and name not in read)


class Master:
    """A Jacobi master over one scenario's instances, reusable across runs.

    Parameters
    ----------
    scenario : the validated scenario.
    backend : "fmu" (fmpy FMU2Slave) or "direct" (the component classes).
    recorded : instance name → :class:`~.recorded.Record`: instances played back from a record
        instead of being run (``ginscal calibrate``; the scenario from :func:`~.recorded.with_record`).

    Raises
    ------
    InstanceFailure
        An instance could not be created (e.g. fmi2Instantiate failed).

    Attributes
    ----------
    stop_requested : set by :meth:`request_stop`; a run checks it at every
        communication point and ends as failed ("stop requested").
    """

    stop_requested: bool = False
    backends: tuple[str, ...] = tuple(BACKENDS)
    """The backends this class runs (:class:`~.records.RecordMaster`: "record")."""

    def __init__(self, scenario: Scenario, backend: str = "fmu", recorded: Mapping[str, Record] | None = None):
        if backend not in self.backends:
            raise ValueError(f"unknown backend {backend!r} (choose from {', '.join(self.backends)})")
        self.scenario = scenario
        self.backend = backend
        first_column, columns, units = {}, [], []
        for name, spec in scenario.instances.items():
            if spec.is_analysis:
                continue
            first_column[name] = len(columns)
            for v in spec.interface.recorded_outputs:
                columns.append(f"{name}.{v.name}")
                units.append(v.unit)
        self.cosim_columns, self.cosim_units = tuple(columns), tuple(units)
        extra_columns, extra_units = analysis_columns(scenario)
        self.columns, self.units = self.cosim_columns + extra_columns, self.cosim_units + extra_units
        """Every recorded column: the co-simulation's, then the analyses' (:mod:`.analysis`)."""
        index = {c: i for i, c in enumerate(columns)}
        self.estimators = estimators(scenario)
        """The instances whose failure does not stop the run (:func:`estimators`)."""
        self._own_columns = {name: slice(first, first + len(scenario.instances[name].interface.recorded_outputs))
                             for name, first in first_column.items()}
        self._failed: dict[str, tuple[Failure, int]] = {}
        """Estimators failed in the current run: name → (failure, first row of their NaN columns)."""
        self.events: list[tuple[str, str, str]] = []
        self.current = np.zeros(len(columns))
        self.instances: list[Instance] = []
        self._create_instances(index, first_column, recorded)

    def _create_instances(self, index: dict[str, int], first_column: dict[str, int],
                          recorded: Mapping[str, Record] | None) -> None:
        """Create :attr:`instances` (``index``: column of each cosim output, ``first_column``: of each instance)."""
        scenario, backend = self.scenario, self.backend
        try:
            for name, spec in scenario.instances.items():
                if spec.is_analysis:
                    continue
                feeds = [c for c in scenario.connections if c.target == name]
                make = (functools.partial(RecordedInstance, recorded[name]) if name in (recorded or {})
                        else BACKENDS[backend])
                self.instances.append(make(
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

    def request_stop(self) -> None:
        """Make the current run (and any later one) stop at its next communication point.

        Safe to call from a signal handler: it only sets :attr:`stop_requested`.
        """
        self.stop_requested = True

    def run_info(self, run_index: int, parameters: dict) -> RunInfo:
        s = self.scenario
        return RunInfo(s.name, run_index, s.start, s.step, s.n_steps,
                       {n: spec.model for n, spec in s.instances.items() if not spec.is_analysis},
                       parameters, self.cosim_columns, self.cosim_units,
                       {n: spec.model for n, spec in s.instances.items() if spec.is_analysis})

    def run(self, run_index: int = 0, sinks: Sequence[Sink] = (),
            block_steps: int = DEFAULT_BLOCK_STEPS) -> Recording:
        """One run with the draws of ``run_index``; sinks are told as it goes.

        A failing instance, a non-finite output or a stop request do not
        raise: the :class:`Recording` says "failed: …" (module docstring).
        Every recorded row is finite.
        """
        s = self.scenario
        parameters = s.resolved_parameters(run_index)
        drawn = s.drawn(run_index)
        t0, h, n = s.start, s.step, s.n_steps
        time = t0 + np.arange(n + 1, dtype=np.float64) * h
        started = _time.perf_counter()
        failure = self._check_drawn(drawn, run_index, t0)
        recording = self._recording(n + 1)
        if recording is None:
            failure = failure or Failure(None, t0, self._memory_message(n + 1))
            recording = np.empty((0, len(self.columns)))
        values = recording[:, :len(self.cosim_columns)]  # what the co-simulation writes; the analyses' after it
        for sink in sinks:
            sink.start(self.run_info(run_index, parameters))
        self._event(sinks, t0, "info", f"run {run_index} of {s.name} started ({self.backend} backend, "
                                       f"{n} steps of {h:g} s)")
        self._t, self._rows, self._emitted = t0, 0, 0
        self._failed = {}
        if failure is None:
            try:
                failure = self._steps(parameters, time, values, sinks, block_steps)
            except InstanceFailure as error:
                failure = Failure(error.instance, self._t, error.message)
            finally:
                failure = self._terminate(failure, float(time[self._rows - 1]) if self._rows else t0)
        failure, rows = self._nonfinite(failure, time, values)
        if failure is not None:  # an estimator's failure past the rows kept was the run's failure's doing
            self._failed = {name: (f, row) for name, (f, row) in self._failed.items() if row < rows}
        self._drain(sinks, float(time[rows - 1]) if rows else t0)
        self._block(sinks, time, values, self._emitted, rows)
        values, failure = self._analyses(parameters, time[:rows], recording[:rows], failure, sinks)
        columns, units = (self.columns, self.units) if values.shape[1] == len(self.columns) else \
            (self.cosim_columns, self.cosim_units)
        wall = _time.perf_counter() - started
        failures = tuple(sorted((f for f, _ in self._failed.values()),
                                key=lambda f: (f.time, list(s.instances).index(f.instance))))
        for estimator in failures:
            self._event(sinks, estimator.time, "error", f"{estimator} (the others ran on)")
        status = (f"failed: {failure}" if failure is not None else
                  "partial: " + "; ".join(str(f) for f in failures) if failures else "ok")
        if failure is None:
            self._event(sinks, float(time[rows - 1]), "info", f"run finished in {wall:.3f} s")
        else:
            self._event(sinks, failure.time, "error", str(failure))
        for sink in sinks:
            sink.finish(status)
        return Recording(time[:rows], values[:rows], columns, units, run_index, status, failure,
                         parameters, drawn, s, self.backend, wall, failures=failures)

    def _analyses(self, parameters, time: np.ndarray, recording: np.ndarray, failure: Failure | None,
                  sinks: Sequence[Sink]) -> tuple[np.ndarray, Failure | None]:
        """The recorded values with the analyses' columns (:mod:`.analysis`), the failure.

        ``recording`` : (rows, every column), the co-simulation's columns
        written, the analyses' filled here. A failed run (or analysis) keeps
        the co-simulation's columns only (a copy): every row it records is finite.
        """
        cosim = len(self.cosim_columns)
        if cosim == len(self.columns):
            return recording, failure
        if failure is not None:
            return recording[:, :cosim].copy(), failure
        t_end = float(time[-1])
        try:
            result = run_analyses(self.scenario, parameters, time, recording[:, :cosim], self.cosim_columns,
                                  go_on=self.estimators)
        except AnalysisFailure as error:
            return recording[:, :cosim].copy(), Failure(error.instance, t_end, error.message)
        for name, message in result.failed.items():  # an estimator: its columns NaN, the others kept
            self._failed[name] = (Failure(name, t_end, message), 0)
        for name, seconds in result.seconds.items():
            self._event(sinks, t_end, "info", f"{name}: analysis of the {len(time)} recorded samples "
                                              f"took {seconds:.2f} s")
        for sink in sinks:
            if hasattr(sink, "analysis"):
                sink.analysis(t_end, result.columns, result.units, result.final)
        fill_analyses(recording, cosim, result)
        return recording, failure

    def _steps(self, parameters, time: np.ndarray, values: np.ndarray, sinks: Sequence[Sink],
               block_steps: int) -> Failure | None:
        """Initialize, then step every instance; the progress is in ``_t``, ``_rows``, ``_emitted``.

        Returns early (None) at a block holding a non-finite value, which
        :meth:`_nonfinite` then reports; raises :class:`InstanceFailure`.
        """
        s = self.scenario
        t0, h, n = s.start, s.step, s.n_steps
        current = self.current
        current[:] = np.nan
        for instance in self.instances:
            try:
                instance.initialize(parameters[instance.name], t0, s.stop)
            except InstanceFailure as error:
                self._isolate(error, t0, 0)
        self._rest_of_step(t0, 0.0, 2, None, 0)  # the initial outputs
        values[0] = current
        self._rows = 1
        setters, steppers, getters = self._calls()
        events = self.events
        for k in range(n):
            if self.stop_requested:  # at the communication point t_k, the last row recorded
                return Failure(None, t0 + k * h, "stop requested")
            self._t = t = t0 + k * h
            phase = 0
            try:
                for set_inputs in setters:
                    set_inputs()
                phase = 1
                for do_step in steppers:
                    do_step(t, h)
                phase = 2
                for get_outputs in getters:
                    get_outputs()
            except InstanceFailure as error:  # an estimator's (else raised again): the others' calls go on
                self._isolate(error, t, k + 1)
                self._rest_of_step(t, h, phase, error.instance, k + 1)
                setters, steppers, getters = self._calls()
            values[k + 1] = current
            self._rows = rows = k + 2
            if events:
                self._drain(sinks, t + h)
            if rows - self._emitted >= block_steps:
                failed = len(self._failed)
                if self._first_bad(time, values, self._emitted, rows) is not None:
                    return None  # no sink sees the block; _nonfinite reports it
                if len(self._failed) != failed:  # an estimator's output went non-finite: it is dropped
                    setters, steppers, getters = self._calls()
                self._emitted = self._block(sinks, time, values, self._emitted, rows)
        return None

    def _calls(self) -> tuple[list, list, list]:
        """The bound set_inputs, do_step and get_outputs of the instances that have not failed."""
        live = [i for i in self.instances if i.name not in self._failed]
        return [i.set_inputs for i in live if i.inputs], [i.do_step for i in live], [i.get_outputs for i in live]

    def _isolate(self, error: InstanceFailure, t: float, row: int) -> None:
        """Mark the estimator ``error.instance`` failed at ``t``, its outputs NaN from ``row``; else raise it."""
        name = error.instance
        if name not in self.estimators or name in self._failed:
            raise error
        self._failed[name] = (Failure(name, t, error.message), row)
        self.current[self._own_columns[name]] = np.nan

    def _rest_of_step(self, t: float, h: float, phase: int, after: str | None, row: int) -> None:
        """The calls of a step after an estimator ``after`` failed in ``phase`` (0 set_inputs, 1 do_step,
        2 get_outputs): the later instances' calls of that phase, then every live instance's of the next ones."""
        position = {i.name: p for p, i in enumerate(self.instances)}
        start = -1 if after is None else position[after]
        for p in range(phase, 3):
            for instance in self.instances:
                if instance.name in self._failed or (p == phase and position[instance.name] <= start) \
                        or (p == 0 and not instance.inputs):
                    continue
                try:
                    if p == 0:
                        instance.set_inputs()
                    elif p == 1:
                        instance.do_step(t, h)
                    else:
                        instance.get_outputs()
                except InstanceFailure as error:
                    self._isolate(error, t, row)

    def _first_bad(self, time: np.ndarray, values: np.ndarray, start: int, stop: int) -> tuple[int, int] | None:
        """(row, column) of the first non-finite entry of ``values[start:stop]`` that stops the run, or None.

        The columns of a failed estimator are NaN from its failure on, by design; an estimator's output that
        goes non-finite makes that estimator fail there (:meth:`_isolate`: its columns NaN from that row,
        in the recording and in the current outputs), and the search goes on.
        """
        while True:
            finite = np.isfinite(values[start:stop])
            for name, (_, row) in self._failed.items():
                finite[max(row - start, 0):, self._own_columns.get(name, slice(0, 0))] = True
            if finite.all():
                return None
            row, column = (int(x) for x in np.argwhere(~finite)[0])
            row += start
            name, _, variable = self.cosim_columns[column].partition(".")
            if name not in self.estimators:
                return row, column
            where = (f"at t = {time[0]:g} s (initial outputs)" if row == 0 else
                     f"at t = {time[row]:g} s (after the step from {time[row - 1]:g} s)")
            failure = Failure(name, float(time[max(row - 1, 0)]),
                              f"output {variable} is not finite ({float(values[row, column])!r}) {where}")
            self._failed[name] = (failure, row)  # also one that failed later: this came first and caused it
            values[row:stop, self._own_columns[name]] = np.nan
            self.current[self._own_columns[name]] = np.nan

    def _nonfinite(self, failure: Failure | None, time: np.ndarray,
                   values: np.ndarray) -> tuple[Failure | None, int]:
        """(failure, rows to keep): the recording ends before its first non-finite row.

        That output is then the failure; an instance failure reported later
        in the run is its consequence (the value fed it) and gives way.
        """
        bad = self._first_bad(time, values, self._emitted, self._rows)
        if bad is None:
            return failure, self._rows
        row, column = bad
        instance, _, variable = self.cosim_columns[column].partition(".")
        where = (f"at t = {time[0]:g} s (initial outputs)" if row == 0 else
                 f"at t = {time[row]:g} s (after the step from {time[row - 1]:g} s)")
        return Failure(instance, float(time[max(row - 1, 0)]),
                       f"output {variable} is not finite ({float(values[row, column])!r}) {where}"), row

    def _recording(self, n_rows: int) -> np.ndarray | None:
        """The preallocated recording (n_rows, every column of :attr:`columns`), or None when it would not
        fit in the machine's memory."""
        memory = physical_memory()
        if memory is not None and n_rows * len(self.columns) * 8 > memory:
            return None
        try:
            return np.empty((n_rows, len(self.columns)))
        except MemoryError:
            return None

    def _memory_message(self, n_rows: int) -> str:
        memory = physical_memory()
        return (f"the recording of {n_rows} rows x {len(self.columns)} columns needs "
                f"{n_rows * len(self.columns) * 8 / 2**30:.1f} GiB, more than the memory available"
                + (f" ({memory / 2**30:.1f} GiB)" if memory else "") + "; shorten the run or lengthen the step")

    def _check_drawn(self, drawn: dict, run_index: int, t0: float) -> Failure | None:
        """A drawn value outside the range its variable declares (it is never passed to the model)."""
        for (instance, name), value in drawn.items():
            why = self.scenario.instances[instance].interface.range_violation(name, value)
            if why:
                return Failure(instance, t0, f"parameter {name} = {value!r} drawn for run {run_index} {why}")
        return None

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

