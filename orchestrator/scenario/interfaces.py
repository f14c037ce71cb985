"""Model interfaces: the variables of a model as the orchestrator sees them.

A :class:`ModelInterface` lists a model's variables (name, causality, type,
SI unit, display unit, start), their declared ranges and the inputs that must
be connected — from the :class:`~ginscal.components.variables.Model`
declarations of a built-in model (:func:`builtin_interface`), or from an
FMU's ``modelDescription.xml`` (:func:`fmu_interface`, with the value
references). The orchestrator knows nothing of
the physics: only instances, variables, units, ranges and connections.

Ranges are the model's own declarations: FMI ``min``/``max`` attributes of an
FMU variable (or of its declared type), and for a built-in model the
``min``/``max`` attributes of its :class:`Variable` declarations when they
have them. :meth:`ModelInterface.range_violation` is the one check used for
scenario values (:mod:`.resolve`) and drawn values (:mod:`ginscal.orchestrator.cosim.master`).

Required inputs: every input of a built-in model is required, because
the start values of a built-in model's inputs are placeholders, not data
(the CalibrationFilter's are the paper's site at rest: a filter fed by them
computes nonsense silently). An FMU's inputs are not required (FMI gives each
a start value and no way to say it must be fed), except for an FMU of a
built-in model, whose inputs are those of the model.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Mapping

from ...components import MODELS
from ...components.units import DISPLAY_UNITS
from ...components.variables import POSITIVE, Variable


@dataclass(frozen=True)
class ModelInterface:
    """The variables of one model, as the orchestrator sees them.

    Attributes
    ----------
    identifier : model identifier (FMU ``modelIdentifier``).
    description : one line.
    variables : declarations (parameters, inputs, outputs), declaration order.
    fmu : the FMU file for models read from an FMU, None for built-in models.
    value_references : variable name → FMI value reference (FMU models only).
    guid : the FMU's GUID (FMU models only).
    ranges : variable name → (min, max) [SI], either None when not declared;
        only variables that declare a bound are listed.
    required_inputs : the inputs a scenario must connect.
    kind : "cosim" (stepped by the master: an FMU or a built-in co-simulation model) or
        "analysis" (a built-in post-run analysis: not stepped, not an FMU; run once after the
        co-simulation on the recorded signals connected to its inputs, docs/design.md §4a).
    """

    identifier: str
    description: str
    variables: tuple[Variable, ...]
    fmu: Path | None = None
    value_references: Mapping[str, int] = field(default_factory=dict)
    guid: str | None = None
    ranges: Mapping[str, tuple[float | None, float | None]] = field(default_factory=dict)
    required_inputs: frozenset[str] = frozenset()
    kind: str = "cosim"

    @property
    def is_analysis(self) -> bool:
        """A post-run analysis (not stepped, not an FMU)."""
        return self.kind == "analysis"

    @cached_property
    def by_name(self) -> dict[str, Variable]:
        """Variable name → declaration."""
        return {v.name: v for v in self.variables}

    def of_causality(self, causality: str) -> tuple[Variable, ...]:
        """The variables of one causality, in declaration order."""
        return tuple(v for v in self.variables if v.causality == causality)

    @property
    def recorded_outputs(self) -> tuple[Variable, ...]:
        """The Real outputs: what the master records, in declaration order."""
        return tuple(v for v in self.of_causality("output") if v.type == "Real")

    def range_violation(self, name: str, value: float | int) -> str | None:
        """Why ``value`` [SI] is outside the declared range of ``name``, or None if it is not.

        The text names the bounds in the variable's display unit, e.g.
        ``"must be in [-90 deg, 90 deg] (GinsPlatform declares it)"``.
        """
        low, high = self.ranges.get(name, (None, None))
        if (low is None or value >= low) and (high is None or value <= high):
            return None
        variable = self.by_name[name]
        if low is not None and high is not None:
            bounds = f"must be in [{show_value(low, variable)}, {show_value(high, variable)}]"
        elif low == POSITIVE:  # the declaration of "> 0" (FMI min is inclusive)
            unit = variable.display_unit if variable.display_unit in DISPLAY_UNITS else variable.unit
            bounds = "must be > 0" + ("" if unit == "1" else f" {unit}")
        elif low is not None:
            bounds = f"must be >= {show_value(low, variable)}"
        else:
            bounds = f"must be <= {show_value(high, variable)}"
        return f"{bounds} ({self.identifier} declares it)"


def show_value(bound: float, variable: Variable) -> str:
    """A value [SI] of ``variable`` as the user reads it: in the display unit when the unit table knows it."""
    from .quantities import format_quantity

    if variable.type == "Integer":
        return str(int(bound))
    unit = variable.display_unit if variable.display_unit in DISPLAY_UNITS else variable.unit
    if unit == "1" or unit not in DISPLAY_UNITS:
        return repr(float(bound)) if unit == "1" else f"{float(bound)!r} {unit}"
    return format_quantity(bound, unit)


def _declared_bound(value) -> float | None:
    """A ``min``/``max`` declaration as a number (None when absent or not a finite number)."""
    if value is None:
        return None
    try:
        bound = float(value)
    except (TypeError, ValueError):
        return None
    return bound if math.isfinite(bound) else None


def _builtin_required_inputs(model) -> frozenset[str]:
    return frozenset(v.name for v in model.of_causality("input"))


def builtin_interface(identifier: str) -> ModelInterface:
    """The interface of a built-in model (a key of :data:`ginscal.components.MODELS`)."""
    model = MODELS[identifier]
    ranges = {}
    for v in model.variables:
        low, high = _declared_bound(v.min), _declared_bound(v.max)
        if low is not None or high is not None:
            ranges[v.name] = (low, high)
    return ModelInterface(identifier, model.description, tuple(model.variables), ranges=ranges,
                          required_inputs=_builtin_required_inputs(model), kind=model.kind)


def _fmu_range(v) -> tuple[float | None, float | None]:
    declared = v.declaredType
    low = _declared_bound(v.min if v.min is not None else getattr(declared, "min", None))
    high = _declared_bound(v.max if v.max is not None else getattr(declared, "max", None))
    return low, high


def _fmu_variable(v, model=None) -> Variable | None:
    if v.causality not in ("parameter", "input", "output") or v.type not in ("Real", "Integer"):
        return None
    declared = v.declaredType
    unit = v.unit or (declared.unit if declared is not None else None) or "1"
    display = v.displayUnit or (declared.displayUnit if declared is not None else None)
    cast = float if v.type == "Real" else int
    start = cast(v.start) if v.start is not None else cast(0)
    # FMI 2.0 Integers carry no names: an FMU of a built-in model names them as the model declares
    declared_here = {d.name: d for d in model.variables} if model is not None else {}
    choices = declared_here[v.name].choices if v.type == "Integer" and v.name in declared_here else ()
    return Variable(v.name, v.causality, unit, v.description or "", start, display, v.type, choices=choices)


_FMU_INTERFACES: dict[tuple[str, int, int], ModelInterface] = {}


def fmu_interface(path: str | os.PathLike) -> ModelInterface:
    """The interface of an FMI 2.0 co-simulation FMU, read from its model description.

    Variables other than Real/Integer parameters, inputs and outputs are left
    out. Cached per file (path, size, modification time).

    Raises
    ------
    ValueError
        Not an FMI 2.0 co-simulation FMU, or no binary for this platform
        (one line). fmpy's own errors for unreadable files pass through.
    """
    from fmpy import platform, read_model_description, supported_platforms

    path = Path(path).resolve()
    stat = path.stat()
    key = (str(path), stat.st_size, stat.st_mtime_ns)
    if key not in _FMU_INTERFACES:
        md = read_model_description(str(path))
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            kind = "co-simulation" if md.coSimulation is not None else "model-exchange only"
            raise ValueError(f"not an FMI 2.0 co-simulation FMU (FMI {md.fmiVersion}, {kind})")
        platforms = supported_platforms(str(path))
        if platform not in platforms:
            raise ValueError(f"has no binary for this platform ({platform}); it has: "
                             f"{', '.join(p for p in platforms) or 'none'}")
        identifier = md.coSimulation.modelIdentifier
        variables = [(v, _fmu_variable(v, MODELS.get(identifier))) for v in md.modelVariables]
        kept = [(v, var) for v, var in variables if var is not None]
        ranges = {var.name: _fmu_range(v) for v, var in kept if _fmu_range(v) != (None, None)}
        required = (_builtin_required_inputs(MODELS[identifier]) if identifier in MODELS else frozenset())
        _FMU_INTERFACES[key] = ModelInterface(
            identifier, md.description or "", tuple(var for _, var in kept), path,
            {var.name: v.valueReference for v, var in kept}, md.guid, ranges, required)
    return _FMU_INTERFACES[key]
