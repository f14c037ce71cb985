"""Model interfaces: the variables of a model as the orchestrator sees them.

A :class:`ModelInterface` lists a model's variables (name, causality, type,
SI unit, display unit, start) — from the :class:`~ginscal.components.variables.Model`
declarations of a built-in model (:func:`builtin_interface`), or from an
FMU's ``modelDescription.xml`` (:func:`fmu_interface`, with the value
references). :func:`builtin_fmu` finds the built FMU of a built-in model and
refuses it when it is missing or stale. The orchestrator knows nothing of
the physics: only instances, variables, units and connections.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Mapping

from ..components import MODELS
from ..components.variables import Variable


class FmuNotAvailable(RuntimeError):
    """A built-in model's FMU is missing or older than its sources."""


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
    """

    identifier: str
    description: str
    variables: tuple[Variable, ...]
    fmu: Path | None = None
    value_references: Mapping[str, int] = field(default_factory=dict)
    guid: str | None = None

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


def builtin_interface(identifier: str) -> ModelInterface:
    """The interface of a built-in model (a key of :data:`ginscal.components.MODELS`)."""
    model = MODELS[identifier]
    return ModelInterface(identifier, model.description, tuple(model.variables))


def _fmu_variable(v) -> Variable | None:
    if v.causality not in ("parameter", "input", "output") or v.type not in ("Real", "Integer"):
        return None
    declared = v.declaredType
    unit = v.unit or (declared.unit if declared is not None else None) or "1"
    display = v.displayUnit or (declared.displayUnit if declared is not None else None)
    cast = float if v.type == "Real" else int
    start = cast(v.start) if v.start is not None else cast(0)
    return Variable(v.name, v.causality, unit, v.description or "", start, display, v.type)


_FMU_INTERFACES: dict[tuple[str, int, int], ModelInterface] = {}


def fmu_interface(path: str | os.PathLike) -> ModelInterface:
    """The interface of an FMI 2.0 co-simulation FMU, read from its model description.

    Variables other than Real/Integer parameters, inputs and outputs are left
    out. Cached per file (path, size, modification time).
    """
    from fmpy import read_model_description

    path = Path(path).resolve()
    stat = path.stat()
    key = (str(path), stat.st_size, stat.st_mtime_ns)
    if key not in _FMU_INTERFACES:
        md = read_model_description(str(path))
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            raise ValueError(f"{path} is not an FMI 2.0 co-simulation FMU")
        variables = [(v, _fmu_variable(v)) for v in md.modelVariables]
        _FMU_INTERFACES[key] = ModelInterface(
            md.coSimulation.modelIdentifier, md.description or "",
            tuple(var for _, var in variables if var is not None), path,
            {var.name: v.valueReference for v, var in variables if var is not None}, md.guid)
    return _FMU_INTERFACES[key]


def builtin_fmu(identifier: str) -> ModelInterface:
    """The built FMU of a built-in model, checked against the model's declarations.

    Raises
    ------
    FmuNotAvailable
        The FMU is missing, was built from other sources than the current
        ones (:func:`ginscal.fmus.build.is_stale`), or declares other
        variables than the model: run ``ginscal build-fmus``.
    """
    from ..fmus.build import DEFAULT_BUILD_DIR, is_stale

    path = Path(DEFAULT_BUILD_DIR) / f"{identifier}.fmu"
    hint = "run `ginscal build-fmus`"
    if not path.is_file():
        raise FmuNotAvailable(f"the {identifier} FMU is not built ({path} is missing): {hint}")
    if is_stale(identifier):
        raise FmuNotAvailable(f"the {identifier} FMU ({path}) was built from other sources "
                              f"than the current ones: {hint}")
    fmu = fmu_interface(path)
    declared = [(v.name, v.causality, v.type, v.unit) for v in builtin_interface(identifier).variables]
    built = [(v.name, v.causality, v.type, v.unit) for v in fmu.variables]
    if declared != built:
        raise FmuNotAvailable(f"the {identifier} FMU ({path}) declares other variables "
                              f"than the {identifier} model: {hint}")
    return fmu
