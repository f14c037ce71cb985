"""The record backend: a feed-forward scenario evaluated instance by instance, each over its whole record.

The Jacobi master (docs/design.md §5) gives every instance, at the step
t_k → t_{k+1}, the outputs of its sources at t_k (row k of the recording;
row 0 the outputs after initialization); unconnected inputs keep their start
values. When the connection graph has no cycle, the inputs of an instance are
then its sources' recorded outputs, known once the sources have been run: the
instances can be run one after the other in topological order, each over
the whole time grid on its inputs' recorded series, through its model's
:meth:`~ginscal.components.variables.Model.simulate` (its default is the
array interface the direct backend steps, so the records are the same; a
model may override it with an equivalent, e.g. the calibration filter's
cases 1–2 reuse their data-independent gain sequence). This gives the same
recording as the stepped master, with the same failures: the first failure
in the stepped order (step, then set_inputs < do_step < outputs, then
instance order) ends the recording after the rows it had recorded.

:class:`RecordMaster` is a :class:`~.master.Master` ("record" backend) that
keeps, between the runs of one process, the last records of each instance
(:data:`MEMO_ENTRIES` per instance): an instance whose parameters and input
series equal those of a kept record gives that record without running (the
models are deterministic given their parameters; seeds are parameters), so
the true model of a Monte Carlo batch is run once per worker. It also keeps
one ``memo`` dict per instance for the model's ``simulate``. Scenarios with a
cycle or an instance read from an FMU file are refused (:func:`record_problem`).
:func:`make_master` builds the master of any backend, :func:`run_scenario` is
the one-call API. The backend was called "batch" before; that name is still
accepted (:data:`RENAMED_BACKENDS`).
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ...components import MODELS
from ...components.variables import SimulationFailure
from ..results.files import write_results
from ..results.recording import Failure, Recording
from ..scenario import Scenario
from .master import BACKENDS, DEFAULT_BLOCK_STEPS, Master
from .recorded import Record
from .sinks import Sink

MEMO_ENTRIES = 2
"""Records kept per instance between runs: memory stays flat in the number of runs."""
STAGES = ("initialization", "set_inputs", "do_step", "outputs")
"""The model calls in the stepped master's order within one communication step (initialization: step −1)."""


def cosim_graph(scenario: Scenario) -> dict[str, set[str]]:
    """Co-simulation instance → the co-simulation instances its inputs are connected from."""
    cosim = {n for n, spec in scenario.instances.items() if not spec.is_analysis}
    return {n: {c.source for c in scenario.connections if c.target == n and c.source in cosim}
            for n in scenario.instances if n in cosim}


def topological_order(scenario: Scenario) -> tuple[list[str], list[str]]:
    """(order, cycle): the co-simulation instances sources first (ties in instance order), or the instances
    left on a cycle (order then incomplete)."""
    sources = cosim_graph(scenario)
    order, done = [], set()
    while len(order) < len(sources):
        ready = [n for n in sources if n not in done and sources[n] <= done]
        if not ready:
            return order, [n for n in sources if n not in done]
        order.append(ready[0])
        done.add(ready[0])
    return order, []


def record_problem(scenario: Scenario) -> str | None:
    """Why the record backend cannot run ``scenario`` (one line), or None."""
    fmu = [n for n, spec in scenario.instances.items() if spec.interface.fmu is not None]
    if fmu:
        return (f"{scenario.source}: instances.{fmu[0]}.fmu: the record backend runs built-in models only "
                f"(use --backend fmu)")
    _, cycle = topological_order(scenario)
    if cycle:
        return (f"{scenario.source}: the record backend runs feed-forward scenarios only; instances "
                f"{', '.join(cycle)} are connected in a cycle (or fed by one; use --backend direct)")
    return None


def column_runs(slots: Sequence[int], sources: Sequence[int]) -> tuple[tuple[slice, slice], ...]:
    """The gather ``inputs[:, slots] = values[:, sources]`` as copies of consecutive columns on both sides.

    Returns ((input columns, source columns), …) slices, one per run where
    both ``slots`` and ``sources`` go up by one: on a (rows, many columns)
    recording a whole-record copy of a slice of columns is much cheaper than
    the same gather by index arrays, which numpy makes element by element.
    """
    runs, start = [], 0
    for i in range(1, len(slots) + 1):
        if i == len(slots) or slots[i] != slots[i - 1] + 1 or sources[i] != sources[i - 1] + 1:
            runs.append((slice(slots[start], slots[i - 1] + 1), slice(sources[start], sources[i - 1] + 1)))
            start = i
    return tuple(runs)


RECORD_BACKEND = "record"
"""The name of this module's backend (:class:`RecordMaster`)."""
MASTER_BACKENDS = (*BACKENDS, RECORD_BACKEND)
"""Every backend name :func:`make_master` takes."""
RENAMED_BACKENDS = {"batch": RECORD_BACKEND}
"""Former backend name → its name now; the former is still accepted (``--backend batch``, with a warning)."""


def current_backend(backend: str) -> str:
    """``backend``, or the name a renamed backend has now (:data:`RENAMED_BACKENDS`); any other name unchanged.

    Passing a former name from Python gives a :class:`DeprecationWarning` (the command line warns itself:
    :func:`ginscal.orchestrator.cli.common.backend_name`).
    """
    if backend in RENAMED_BACKENDS:
        warnings.warn(f"backend {backend!r} is now {RENAMED_BACKENDS[backend]!r}", DeprecationWarning, stacklevel=3)
        return RENAMED_BACKENDS[backend]
    return backend


def make_master(scenario: Scenario, backend: str = "fmu", recorded: Mapping[str, Record] | None = None) -> Master:
    """The master of ``backend``: :class:`RecordMaster` for "record", else the stepped :class:`~.master.Master`.

    A former backend name is taken as its name now (:func:`current_backend`).
    """
    backend = current_backend(backend)
    return (RecordMaster if backend == RECORD_BACKEND else Master)(scenario, backend, recorded)


def run_scenario(scenario: Scenario, backend: str = "fmu", run_index: int = 0,
                 sinks: Sequence[Sink] = (), out_dir: str | Path | None = None,
                 block_steps: int = DEFAULT_BLOCK_STEPS) -> Recording:
    """Run one scenario once on any backend; with ``out_dir``, write the result files there.

    See :func:`ginscal.orchestrator.results.files.write_results` for the files.
    """
    with make_master(scenario, backend) as master:
        result = master.run(run_index, sinks, block_steps)
    if out_dir is not None:
        write_results(result, out_dir)
    return result


class RecordMaster(Master):
    """The record backend's master: the instances in topological order, each over its whole record.

    Same constructor, :meth:`run` and :meth:`close` as :class:`~.master.Master`
    (module docstring); ``backend`` must be "record".

    Raises
    ------
    ValueError
        The scenario has a cycle or an FMU-file instance (:func:`record_problem`).
    """

    backends = (RECORD_BACKEND,)

    def _create_instances(self, index, first_column, recorded):
        problem = record_problem(self.scenario)
        if problem:
            raise ValueError(problem)
        s = self.scenario
        order, _ = topological_order(s)
        position = {name: i for i, name in enumerate(n for n in s.instances if n in order)}
        self._plan = []
        for name in order:
            spec = s.instances[name]
            outputs = [v.name for v in spec.interface.recorded_outputs]
            columns = slice(first_column[name], first_column[name] + len(outputs))
            if name in (recorded or {}):
                table = np.column_stack([np.asarray(recorded[name].outputs[o], dtype=float) for o in outputs])
                self._plan.append((name, position[name], None, table, columns, None, None))
                continue
            model = MODELS[spec.interface.identifier]
            starts = {v.name: v.start for v in spec.interface.of_causality("input")}
            feeds = [c for c in s.connections if c.target == name]
            runs = column_runs([model.input_names().index(c.input) for c in feeds],
                               [index[f"{c.source}.{c.output}"] for c in feeds])
            picks = [model.output_names().index(o) for o in outputs]
            picks = slice(None) if picks == list(range(len(model.output_names()))) else np.array(picks, dtype=np.intp)
            self._plan.append((name, position[name], model, starts, columns, runs, picks))
        self._records: dict[str, list] = {name: [] for name in order}
        self._memos: dict[str, dict] = {name: {} for name in order}

    def close(self) -> None:
        """Forget the kept records and memos."""
        super().close()
        self._records, self._memos = {}, {}

    def _steps(self, parameters, time: np.ndarray, values: np.ndarray, sinks: Sequence[Sink],
               block_steps: int) -> Failure | None:
        """Every instance's record into ``values``; the first failure in the stepped order, or None.

        Sets ``_rows`` to the rows recorded (all, or those before the failure).
        """
        s = self.scenario
        t0, h, n = s.start, s.step, s.n_steps
        first = None  # (step, stage rank, instance position, failure) of the first failure in the stepped order
        for name, position, model, data, columns, runs, picks in self._plan:
            if self.stop_requested:
                self._rows = 0
                return Failure(None, t0, "stop requested")
            steps = n if first is None else min(n, first[0] + 1)  # the rows its inputs have
            if model is None:  # a recorded instance: its record played back
                values[:steps + 1, columns] = data[:steps + 1]
                continue
            try:
                record = self._record(name, model, parameters[name], data, runs, values, t0, h, steps)
            except SimulationFailure as error:
                text = " ".join(str(error.error).split())
                where = (error.step, STAGES.index(error.stage), position)
                if name in self.estimators:  # the run goes on without it: NaN from the row it did not give
                    self._failed[name] = (Failure(name, t0 + max(error.step, 0) * h,
                                                  f"{error.stage} raised {type(error.error).__name__}: {text}"),
                                          len(error.outputs))
                    values[:len(error.outputs), columns] = error.outputs[:, picks]
                    values[len(error.outputs):, columns] = np.nan
                    continue
                if first is None or where < first[:3]:
                    first = (*where, Failure(name, t0 + max(error.step, 0) * h,
                                             f"{error.stage} raised {type(error.error).__name__}: {text}"))
                record = error.outputs
            values[:len(record), columns] = record[:, picks]
        self._rows = n + 1 if first is None else first[0] + 1
        return None if first is None else first[3]

    def _record(self, name, model, parameters, starts, runs, values, t0, h, steps) -> np.ndarray:
        """The record of one instance: a kept one with the same parameters and inputs, or a new one.

        ``runs`` : its connected inputs, :func:`column_runs` of (input slots, source columns).
        """
        inputs = np.empty((steps, len(model.input_names())))
        inputs[:] = [float(starts[i]) for i in model.input_names()]
        for slots, sources in runs:
            inputs[:, slots] = values[:steps, sources]
        key = (tuple(sorted(parameters.items())), t0, h, steps)
        kept = self._records[name]
        for i, (old_key, old_inputs, record) in enumerate(kept):
            if old_key == key and np.array_equal(old_inputs, inputs):
                kept.append(kept.pop(i))
                return record
        try:
            instance = model(dict(parameters))
            instance.set_inputs(starts)
        except Exception as error:  # as the direct backend's initialization
            raise SimulationFailure(-1, "initialization", np.empty((0, len(model.output_names()))), error) from error
        record = instance.simulate(t0, h, steps, inputs, self._memos[name])
        record.flags.writeable = False
        kept.append((key, inputs, record))
        del kept[:-MEMO_ENTRIES]
        return record
