"""Declarations of model variables, shared by the FMUs and the direct backend.

A :class:`Variable` is what an FMU's ``ScalarVariable`` says: name, causality,
type, SI unit, display unit, description and start value. The FMU slaves
register exactly these; the direct backend reads them to know a model's
parameters, inputs and outputs.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Mapping

import numpy as np

Causality = Literal["parameter", "input", "output"]


@dataclass(frozen=True)
class Variable:
    """One FMU variable.

    Attributes
    ----------
    name : FMU variable name.
    causality : "parameter", "input" or "output".
    unit : SI unit name (a key of :data:`ginscal.components.units.SI_UNITS`).
    description : one line for the model description.
    start : start value; for outputs, the value with default parameters at t = 0
        is filled in by the model, this is only a placeholder.
    display_unit : the unit people read it in, or None.
    type : "Real" or "Integer".
    min, max : the allowed range [SI], inclusive (FMI ``min``/``max``), or None
        where the model accepts any value; the orchestrator refuses scenario
        and drawn values outside it before the model sees them.
    shared : a parameter that must have the same value in this model as in
        the model feeding it, when that one declares the same name (an
        estimator's noise model and integration step, the simulated GINS's;
        docs/design.md §4.1): the orchestrator warns when they differ.
    """

    name: str
    causality: Causality
    unit: str
    description: str
    start: float = 0.0
    display_unit: str | None = None
    type: Literal["Real", "Integer"] = "Real"
    min: float | None = None
    max: float | None = None
    shared: bool = False


def parameter(name, unit, description, start=0.0, display_unit=None, type="Real", min=None, max=None) -> Variable:
    """A parameter declaration."""
    return Variable(name, "parameter", unit, description, start, display_unit, type, min, max)


def input_(name, unit, description, start=0.0, display_unit=None) -> Variable:
    """An input declaration."""
    return Variable(name, "input", unit, description, start, display_unit)


def output(name, unit, description, display_unit=None) -> Variable:
    """An output declaration."""
    return Variable(name, "output", unit, description, 0.0, display_unit)


class Model:
    """An FMI-free co-simulation model: what one FMU instance computes.

    Life cycle, as an FMU's: construct with the parameters (all of them; see
    :meth:`default_parameters`); :meth:`outputs` then gives the values at the
    start time; each :meth:`do_step` consumes the inputs set by
    :meth:`set_inputs` (values at t) and advances to t + h, after which
    :meth:`outputs` gives the values at t + h.

    Two interfaces give the same values: by name (:meth:`set_inputs`,
    :meth:`outputs`) and by position (:meth:`set_input_array`,
    :meth:`output_array`, in :meth:`input_names` / :meth:`output_names`
    order), which the FMU slave uses every step. The array defaults here
    go through the named ones; a model whose step writes into arrays
    overrides them to skip the dictionaries.
    """

    name: ClassVar[str]
    """FMU model identifier."""
    kind: ClassVar[str] = "cosim"
    """``"cosim"``: an FMU-like model stepped by the master; ``"analysis"``: a post-run analysis,
    not stepped, run once on the recorded inputs by its ``analyse(time, inputs)`` (docs/design.md §4a)."""
    description: ClassVar[str]
    variables: ClassVar[tuple[Variable, ...]]
    sigma_meaning: ClassVar[str | None] = None
    """For an estimator (outputs ``est_<name>``/``sigma_<name>``): what its σ is, one sentence
    that ``ginscal run`` prints above the estimates table."""

    @classmethod
    def of_causality(cls, causality: Causality) -> tuple[Variable, ...]:
        """The declared variables of one causality, in declaration order."""
        return tuple(v for v in cls.variables if v.causality == causality)

    @classmethod
    def default_parameters(cls) -> dict[str, Any]:
        """Parameter name → start value."""
        return {v.name: v.start for v in cls.of_causality("parameter")}

    @classmethod
    def with_defaults(cls, parameters: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The defaults updated by ``parameters``; unknown names raise KeyError."""
        values = cls.default_parameters()
        for key, value in (parameters or {}).items():
            if key not in values:
                raise KeyError(f"{cls.name} has no parameter {key!r}")
            values[key] = value
        return values

    @classmethod
    def input_names(cls) -> tuple[str, ...]:
        """The input names in declaration order: the order of :meth:`set_input_array`."""
        return _names_of(cls, "input")

    @classmethod
    def output_names(cls) -> tuple[str, ...]:
        """The output names in declaration order: the order of :meth:`output_array`."""
        return _names_of(cls, "output")

    def set_input_array(self, values: np.ndarray) -> None:
        """Set every input, ``values`` (n_inputs,) in :meth:`input_names` order (values at t)."""
        self.set_inputs(dict(zip(self.input_names(), np.asarray(values, dtype=float).tolist())))

    def output_array(self) -> np.ndarray:
        """Every output, shape (n_outputs,) in :meth:`output_names` order.

        The caller only reads it before the next :meth:`do_step`: an
        override may return a buffer of its own that the next step overwrites.
        """
        values = self.outputs()
        return np.array([values[name] for name in self.output_names()], dtype=float)

    def set_inputs(self, inputs: Mapping[str, float]) -> None:
        """Set input values (at the current communication point)."""
        for key, value in inputs.items():
            self.inputs[key] = float(value)

    def do_step(self, t: float, h: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def outputs(self) -> dict[str, float]:  # pragma: no cover - abstract
        raise NotImplementedError

    def get_state(self) -> dict:  # pragma: no cover - abstract
        """Every internal quantity, JSON-serialisable."""
        raise NotImplementedError

    def set_state(self, state: dict) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


@functools.lru_cache(maxsize=None)
def _names_of(model_class: type, causality: Causality) -> tuple[str, ...]:
    return tuple(v.name for v in model_class.of_causality(causality))
