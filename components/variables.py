"""Declarations of model variables, shared by the FMUs and the direct backend.

A :class:`Variable` is what an FMU's ``ScalarVariable`` says: name, causality,
type, SI unit, display unit, description and start value. The FMU slaves
register exactly these; the direct backend reads them to know a model's
parameters, inputs and outputs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Iterable, Literal, Mapping

import numpy as np

from .compiled import Array

Causality = Literal["parameter", "input", "output"]

POSITIVE = math.ulp(0.0)
"""The smallest positive double: the declared ``min`` of a parameter that must be > 0 (FMI ``min`` is inclusive)."""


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
        where the model accepts any value (a ``min`` of :data:`POSITIVE` says
        "> 0"); the FMU declares them as FMI ``min``/``max``, the orchestrator
        refuses scenario and drawn values outside them before the model sees
        them, and the model's constructor refuses them (:func:`check_declared`).
    required : for an input, whether the model needs a host to set it: its start
        value is a placeholder, not data (the FMU logs a warning at its first step
        when a required input was never set; docs/guarantees.md).
    shared : a parameter that must have the same value in this model as in
        the model feeding it, when that one declares the same name (an
        estimator's noise model and integration step, the simulated GINS's;
        docs/design.md §4.1): the orchestrator warns when they differ.
    choices : for an Integer parameter whose values are named, the names of 0, 1, …
        in order (a scenario may write the name for the integer); empty otherwise.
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
    required: bool = False
    shared: bool = False
    choices: tuple[str, ...] = ()


def parameter(name: str, unit: str, description: str, start: float = 0.0, display_unit: str | None = None,
              type: Literal["Real", "Integer"] = "Real", min: float | None = None, max: float | None = None,
              choices: Iterable[str] = ()) -> Variable:
    """A parameter declaration (``choices``: the names of an Integer parameter's values 0, 1, …)."""
    return Variable(name, "parameter", unit, description, start, display_unit, type, min, max,
                    choices=tuple(choices))


def input_(name: str, unit: str, description: str, start: float = 0.0, display_unit: str | None = None,
           required: bool = False) -> Variable:
    """An input declaration (``required``: its start value is a placeholder a host must replace)."""
    return Variable(name, "input", unit, description, start, display_unit, required=required)


def output(name: str, unit: str, description: str, display_unit: str | None = None) -> Variable:
    """An output declaration."""
    return Variable(name, "output", unit, description, 0.0, display_unit)


class ParameterError(ValueError):
    """A parameter value the model refuses; :attr:`name` says which parameter (the message names it too)."""

    def __init__(self, name: str, message: str):
        super().__init__(message)
        self.name = name


def check_declared(variables: tuple[Variable, ...], values: Mapping[str, Any]) -> dict[str, Any]:
    """The parameter values, checked against their declarations: finite, integral where Integer, in [min, max].

    The one place where a model's constructor checks its parameters, so that
    it refuses exactly the values the declaration (and so the FMU's
    ``min``/``max``) excludes.

    Parameters
    ----------
    variables : the model's declarations; only the parameters are read.
    values : parameter name → value, for every declared parameter.

    Returns
    -------
    name → value as float (Real) or int (Integer), for every declared parameter.

    Raises
    ------
    ParameterError
        Naming the parameter, its range and the value.
    """
    out: dict[str, float | int] = {}
    for v in variables:
        if v.causality != "parameter":
            continue
        raw = values[v.name]
        try:
            value = float(raw)
        except (TypeError, ValueError):
            raise ParameterError(v.name, f"{v.name} must be a number, got {raw!r}") from None
        unit = "" if v.unit == "1" else f" {v.unit}"
        if v.type == "Integer":
            if not (math.isfinite(value) and value == int(value)) or (v.min is not None and value < v.min) \
                    or (v.max is not None and value > v.max):
                allowed = (", ".join(str(i) for i in range(int(v.min), int(v.max) + 1))
                           if v.min is not None and v.max is not None and v.max - v.min < 10 else None)
                rule = f"one of {allowed}" if allowed else f"an integer in [{v.min}, {v.max}]"
                raise ParameterError(v.name, f"{v.name} must be {rule}, got {raw!r}")
            out[v.name] = int(value)
            continue
        low = "" if v.min is None else f" > 0{unit}" if v.min == POSITIVE else f" >= {v.min:g}{unit}"
        high = f" <= {v.max:g}{unit}" if v.max is not None else ""
        if not math.isfinite(value) or (v.min is not None and value < v.min) \
                or (v.max is not None and value > v.max):
            rule = " and".join(filter(None, (low, high))) or " finite"
            raise ParameterError(v.name, f"{v.name} must be{rule}, got {raw!r}")
        out[v.name] = value
    return out


def raise_if_interrupted(error: BaseException) -> None:
    """Raise KeyboardInterrupt if ``error`` was caused by one: a stop, not a model failure.

    A signal handler that raises KeyboardInterrupt (Ctrl-C, the ``ginscal``
    command's SIGTERM) while a compiled call is returning makes Python report
    ``SystemError: ... returned a result with an exception set``, caused by the
    KeyboardInterrupt; a model call caught as a failure would swallow the stop.
    """
    cause: BaseException | None = error
    while cause is not None:
        if isinstance(cause, KeyboardInterrupt):
            raise KeyboardInterrupt from None
        cause = cause.__cause__


class SimulationFailure(RuntimeError):
    """A call of :meth:`Model.simulate` raised at one step; the outputs before it are kept.

    Attributes
    ----------
    step : k of the step t_k → t_{k+1} that failed; −1 for the initial outputs.
    stage : "set_inputs", "do_step" or "outputs" (the model call that raised).
    outputs : (k + 1, n_outputs) the outputs at t_0 … t_k, every row the model gave.
    error : the model's exception (also ``__cause__``).
    """

    def __init__(self, step: int, stage: str, outputs: Array, error: Exception):
        super().__init__(f"{stage} raised {type(error).__name__} at step {step}: {error}")
        self.step, self.stage, self.outputs, self.error = step, stage, outputs, error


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
    order), which the FMU slave and the direct backend use every step. The array defaults here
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
    featured: ClassVar[Mapping[str, tuple[str, ...]]] = {}
    """Parameter name → the parameters that figures feature when that parameter is non-zero in a scenario
    (metadata for the orchestrator, which knows no physics; empty: nothing featured)."""
    inputs: dict[str, float]
    """The current input values by name (set by :meth:`set_inputs`; a model creates it)."""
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

    def set_input_array(self, values: Array) -> None:
        """Set every input, ``values`` (n_inputs,) in :meth:`input_names` order (values at t)."""
        self.set_inputs(dict(zip(self.input_names(), np.asarray(values, dtype=float).tolist())))

    def output_array(self) -> Array:
        """Every output, shape (n_outputs,) in :meth:`output_names` order.

        The caller only reads it before the next :meth:`do_step`: an
        override may return a buffer of its own that the next step overwrites.
        """
        values = self.outputs()
        return np.array([values[name] for name in self.output_names()], dtype=float)

    def simulate(self, t0: float, h: float, steps: int, inputs: Array, memo: dict[str, Any] | None = None) -> Array:
        """The whole record: the outputs at t_k = t0 + k h, k = 0 … steps, from the inputs at each t_k.

        What a fixed-step Jacobi master records for this model when its inputs
        are known in advance (docs/design.md §5): row 0 is :meth:`output_array`
        now; step k sets the inputs ``inputs[k]`` (values at t_k), steps
        t_k → t_k + h and records the outputs at t_{k+1} as row k + 1. This
        default loops the array interface (:meth:`set_input_array`,
        :meth:`do_step`, :meth:`output_array`), the calls a stepping master
        makes, so it gives the same values bit for bit; a model may override it
        with a faster equivalent, and leaves the model at t_{steps}.

        Parameters
        ----------
        t0 : time of row 0 [s]; h : communication step [s]; steps : number of steps.
        inputs : (≥ steps, n_inputs) float64, row k the inputs at t_k in :meth:`input_names` order.
        memo : a dict the caller keeps between calls for this instance (its runs with the same
            parameters): an override may keep there what does not depend on the run's data; the
            default does not use it.

        Returns
        -------
        (steps + 1, n_outputs) float64 in :meth:`output_names` order.

        Raises
        ------
        SimulationFailure
            A model call raised: the step, the call, the rows before it.
        """
        out = np.empty((steps + 1, len(self.output_names())))
        k, stage = -1, "outputs"
        try:
            out[0] = self.output_array()
            for k in range(steps):
                stage = "set_inputs"
                self.set_input_array(inputs[k])
                stage = "do_step"
                self.do_step(t0 + k * h, h)
                stage = "outputs"
                out[k + 1] = self.output_array()
        except Exception as error:  # any exception of the model is its failure at this step
            raise_if_interrupted(error)
            raise SimulationFailure(k, stage, out[:k + 1], error) from error
        return out

    def set_inputs(self, inputs: Mapping[str, float]) -> None:
        """Set input values (at the current communication point)."""
        for key, value in inputs.items():
            self.inputs[key] = float(value)

    def do_step(self, t: float, h: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def outputs(self) -> dict[str, float]:  # pragma: no cover - abstract
        raise NotImplementedError

    def get_state(self) -> dict[str, Any]:  # pragma: no cover - abstract
        """Every internal quantity, JSON-serialisable."""
        raise NotImplementedError

    def set_state(self, state: dict[str, Any]) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


_NAMES: dict[tuple[type[Model], str], tuple[str, ...]] = {}


def _names_of(model_class: type[Model], causality: Causality) -> tuple[str, ...]:
    """The names of ``model_class``'s variables of one causality, in declaration order (computed once)."""
    key = (model_class, causality)
    names = _NAMES.get(key)
    if names is None:
        names = _NAMES[key] = tuple(v.name for v in model_class.of_causality(causality))
    return names
