"""The direct backend: a built-in model run in-process through its :class:`~ginscal.components.variables.Model` class.

It runs the same :data:`ginscal.components.MODELS` class as the FMU does,
through the same array interface as the FMU slave (``set_input_array``
of every input, ``output_array``; :class:`~ginscal.components.variables.Model`):
same floats in, same floats out, without FMI. Inputs a scenario does not
connect keep their start values, as in the FMU.
"""
from __future__ import annotations

import numpy as np

from ...components import MODELS
from ...components.variables import raise_if_interrupted
from .instance import Instance, InstanceFailure


class DirectInstance(Instance):
    """A built-in model run in-process through its :class:`Model` class."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        if self.interface.fmu is not None:
            raise ValueError(f"{self.name}: the direct backend runs built-in models only, "
                             f"not {self.interface.fmu}")
        self.model_class = MODELS[self.interface.identifier]
        self.model = None
        names = self.model_class.input_names()
        self._starts = np.array([float(v.start) for v in self.model_class.of_causality("input")])
        self._u = self._starts.copy()
        """Every input of the model in :meth:`Model.input_names` order: start values, the connected ones set per step."""
        self._input_slots = np.array([names.index(n) for n in self.inputs], dtype=np.intp)
        outputs = self.model_class.output_names()
        slots = [outputs.index(n) for n in self.outputs]
        self._output_slots = None if slots == list(range(len(outputs))) else np.array(slots, dtype=np.intp)
        """Position in :meth:`Model.output_array` of each recorded output; None when they are all, in order."""
        self._recorded = self.current[self.first_column:self.first_column + len(self.outputs)]

    def _failure(self, what: str, error: Exception) -> InstanceFailure:
        raise_if_interrupted(error)
        text = " ".join(str(error).split())
        return InstanceFailure(self.name, f"{what} raised {type(error).__name__}: {text}")

    def initialize(self, parameters, start, stop):
        try:
            self.model = self.model_class(dict(parameters))
            self._u[:] = self._starts
            self.model.set_input_array(self._u)
        except Exception as error:
            raise self._failure("initialization", error) from error

    def set_inputs(self):
        if self.inputs:
            try:
                self._u[self._input_slots] = self.current[self.sources]
                self.model.set_input_array(self._u)
            except Exception as error:
                raise self._failure("set_inputs", error) from error

    def do_step(self, t, h):
        try:
            self.model.do_step(t, h)
        except Exception as error:
            raise self._failure("do_step", error) from error

    def get_outputs(self):
        try:
            out = self.model.output_array()
            self._recorded[:] = out if self._output_slots is None else out[self._output_slots]
        except Exception as error:
            raise self._failure("outputs", error) from error

    def terminate(self):
        pass

    def reset(self):
        self.model = None

    def close(self):
        self.model = None
