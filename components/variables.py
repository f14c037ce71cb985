"""Declarations of model variables, shared by the FMUs and the direct backend.

A :class:`Variable` is what an FMU's ``ScalarVariable`` says: name, causality,
type, SI unit, display unit, description and start value. The FMU slaves
register exactly these; the direct backend reads them to know a model's
parameters, inputs and outputs.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal, Mapping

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
    """

    name: ClassVar[str]
    """FMU model identifier."""
    description: ClassVar[str]
    variables: ClassVar[tuple[Variable, ...]]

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
