"""What the master drives: one model instance, the interface both backends implement.

Both backends create :class:`Instance` objects with one life cycle
(docs/design.md §5): ``initialize(parameters, start, stop)`` (setupExperiment,
parameters, enter/exit initialization mode), then per communication step
``set_inputs()`` (inputs from the master's vector of current outputs, the
values at t), ``do_step(t, h)``, ``get_outputs()`` (this instance's outputs,
now at t + h, written into the same vector), then ``terminate()``;
``reset()`` makes an instance ready for the next run. A model exception or an
FMU status above warning raises :class:`InstanceFailure`.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..scenario.interfaces import ModelInterface


class InstanceFailure(RuntimeError):
    """An instance failed: a model exception or an FMU status above warning.

    Attributes
    ----------
    instance : instance name.
    message : one line: what failed and why (with the FMU's log).
    fatal : the instance must not be called again.
    """

    def __init__(self, instance: str, message: str, fatal: bool = False):
        super().__init__(f"{instance}: {message}")
        self.instance = instance
        self.message = message
        self.fatal = fatal


class Instance:
    """One model instance in a master (the interface both backends implement).

    Parameters
    ----------
    name : instance name.
    interface : the model's variables.
    inputs : the connected inputs, in the order of ``sources``.
    sources : column (in ``current``) of the source output of each connected input.
    first_column : column of this instance's first recorded output.
    current : the master's current outputs, (n_columns,) float64, C-contiguous:
        inputs are read from it, outputs written to it (columns
        ``first_column`` on, in :attr:`outputs` order).
    events : shared list the instance appends (instance, level, message) to.
    """

    def __init__(self, name: str, interface: ModelInterface, inputs: tuple[str, ...],
                 sources: tuple[int, ...], first_column: int, current: np.ndarray, events: list):
        if not (current.flags.c_contiguous and current.dtype == np.float64 and current.ndim == 1):
            raise ValueError("the current outputs must be a C-contiguous float64 vector")
        self.name = name
        self.interface = interface
        self.inputs = tuple(inputs)
        self.sources = np.asarray(sources, dtype=np.intp)
        self.outputs = tuple(v.name for v in interface.recorded_outputs)
        self.first_column = first_column
        self.current = current
        self.events = events

    def initialize(self, parameters: Mapping[str, Any], start: float, stop: float) -> None:
        raise NotImplementedError

    def set_inputs(self) -> None:
        raise NotImplementedError

    def do_step(self, t: float, h: float) -> None:
        raise NotImplementedError

    def get_outputs(self) -> None:
        raise NotImplementedError

    def terminate(self) -> None:
        raise NotImplementedError

    def reset(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError
