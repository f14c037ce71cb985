"""The built FMUs of the built-in models: where they are, and whether they may be used.

:func:`builtin_fmu` finds the FMU ``ginscal build-fmus`` wrote for a
built-in model and refuses it (:class:`FmuNotAvailable`) when it is missing,
stale or declares other variables than the model; :func:`project_fmu_dir` is
that folder, where scenario ``fmu:`` paths may also point.
"""
from __future__ import annotations

from pathlib import Path

from .interfaces import ModelInterface, builtin_interface, fmu_interface


class FmuNotAvailable(RuntimeError):
    """A built-in model's FMU is missing or older than its sources."""


def project_fmu_dir() -> Path:
    """The project's FMU folder (where ``ginscal build-fmus`` writes), resolved."""
    from ...fmus.build import DEFAULT_BUILD_DIR

    return Path(DEFAULT_BUILD_DIR).resolve()


def builtin_fmu(identifier: str) -> ModelInterface:
    """The built FMU of a built-in model, checked against the model's declarations.

    Raises
    ------
    FmuNotAvailable
        The FMU is missing, was built from other sources than the current
        ones (:func:`ginscal.fmus.build.is_stale`), or declares other
        variables than the model: run ``ginscal build-fmus``.
    """
    from ...fmus.build import DEFAULT_BUILD_DIR, is_stale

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
