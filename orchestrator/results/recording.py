"""The one recording type: the signals of one run and which run it was.

A :class:`Recording` is what the master returns (:meth:`ginscal.orchestrator.cosim.master.Master.run`),
what a Monte Carlo worker sends back (decimated), and what a ``signals.parquet`` or
a Monte Carlo run file reads back as. Fields that a source does not know keep
their defaults: a file read back has no backend and no wall time, a worker's
recording travels without its scenario.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..scenario import Scenario


@dataclass(frozen=True)
class Failure:
    """Why a run stopped: which instance (None: not an instance), at which time [s], what it said.

    ``time`` is the start of the communication step that failed (t0 for
    initialization, the last communication point recorded for termination
    and for a stop request).
    """

    instance: str | None
    time: float
    message: str

    def __str__(self) -> str:
        if self.instance is None:
            return f"run stopped at t = {self.time:g} s: {self.message}"
        return f"instance {self.instance} failed at t = {self.time:g} s: {self.message}"


@dataclass
class Recording:
    """The recorded outputs of one run.

    Attributes
    ----------
    time : (n,) [s]; n = n_steps + 1 for a whole run, fewer for a failed or decimated one.
    values : (n, c) recorded outputs [SI].
    columns, units : "instance.variable" and SI unit of each column.
    run_index : which draw of the scenario's random parameters.
    status : "ok", "partial: <which estimators failed>", "failed: <why>", or "misfit" (the run went to its
        end but the record does not fit the scenario's model, :func:`~.fit.judge`; ``failure`` says how).
    failure : the :class:`Failure`, or None.
    parameters : instance → parameter → value used [SI] (empty when not known).
    drawn : (instance, parameter) → drawn value [SI].
    scenario : the scenario run, or None (a worker's recording, a file read back alone).
    backend : "fmu", "direct" or "record", None when not known.
    wall_time : seconds of wall-clock time of the run, initialization included.
    out_dir : the folder its result files were written to, if any.
    """

    time: np.ndarray
    values: np.ndarray
    columns: tuple[str, ...]
    units: tuple[str, ...]
    run_index: int = 0
    status: str = "ok"
    failure: Failure | None = None
    parameters: dict[str, dict[str, float | int]] = field(default_factory=dict)
    drawn: dict[tuple[str, str], float | int] = field(default_factory=dict)
    scenario: Scenario | None = field(default=None, repr=False)
    backend: str | None = None
    wall_time: float = 0.0
    out_dir: Path | None = field(default=None, repr=False)
    failures: tuple[Failure, ...] = ()
    """The estimators that failed while the run went on (status "partial: …"; their outputs NaN from then)."""
    fits: tuple = ()
    """The goodness of fit of each estimator (:class:`~.fit.Fit`), once :func:`~.fit.judge` has tested it."""

    @property
    def ok(self) -> bool:
        """The run went to its end: every instance, or all but failed estimators (status "partial: …"); and
        was not found not to fit (status "misfit")."""
        return self.status == "ok" or self.status.startswith("partial")

    @property
    def misfit(self) -> bool:
        """The run went to its end but its record does not fit the scenario's model (:func:`~.fit.judge`)."""
        return self.status == "misfit"

    @property
    def partial(self) -> bool:
        """Some estimators failed, the run went on without them (:attr:`failures`)."""
        return self.status.startswith("partial")

    def column(self, name: str) -> np.ndarray:
        """The recorded values of ``"instance.variable"``, shape (n,)."""
        return self.values[:, self.columns.index(name)]
