"""The direct backend: a built-in model run in-process through its :class:`~ginscal.components.variables.Model` class.

It runs the same :data:`ginscal.components.MODELS` class as the FMU does:
same floats in, same floats out, without FMI.
"""
from __future__ import annotations

from ...components import MODELS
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
        self._starts = {v.name: v.start for v in self.interface.of_causality("input")}

    def _failure(self, what: str, error: Exception) -> InstanceFailure:
        text = " ".join(str(error).split())
        return InstanceFailure(self.name, f"{what} raised {type(error).__name__}: {text}")

    def initialize(self, parameters, start, stop):
        try:
            self.model = self.model_class(dict(parameters))
            self.model.set_inputs(self._starts)
        except Exception as error:
            raise self._failure("initialization", error) from error

    def set_inputs(self):
        if self.inputs:
            try:
                self.model.set_inputs(dict(zip(self.inputs, self.current.take(self.sources).tolist())))
            except Exception as error:
                raise self._failure("set_inputs", error) from error

    def do_step(self, t, h):
        try:
            self.model.do_step(t, h)
        except Exception as error:
            raise self._failure("do_step", error) from error

    def get_outputs(self):
        try:
            out = self.model.outputs()
            self.current[self.first_column:self.first_column + len(self.outputs)] = [
                out[name] for name in self.outputs]
        except Exception as error:
            raise self._failure("outputs", error) from error

    def terminate(self):
        pass

    def reset(self):
        self.model = None

    def close(self):
        self.model = None
