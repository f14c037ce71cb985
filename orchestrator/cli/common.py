"""What the commands share: one-line errors and warnings, the FMU build step, the output check."""
from __future__ import annotations

import os
import sys
from pathlib import Path


class CommandError(Exception):
    """A refusal of the command: one line on stderr and the exit status (2 unless said)."""

    def __init__(self, message: str, status: int = 2):
        super().__init__(message)
        self.status = status


def fail(message: str, status: int = 2) -> int:
    """Print ``ginscal: error: MESSAGE`` (one line) and return ``status``."""
    print(f"ginscal: error: {' '.join(message.split())}", file=sys.stderr)
    return status


def warn(message: str) -> None:
    """Print ``ginscal: warning: MESSAGE`` (one line)."""
    print(f"ginscal: warning: {' '.join(str(message).split())}", file=sys.stderr)


def ensure_fmus(scenario, build: bool) -> None:
    """Build the stale built-in FMUs of ``scenario`` (``build``) or refuse them (FmuNotAvailable)."""
    from ...fmus.build import build_fmu, is_stale
    from ..scenario.builtin_fmus import builtin_fmu

    for model in dict.fromkeys(spec.model for spec in scenario.instances.values()
                               if spec.interface.fmu is None and not spec.is_analysis):
        if build and is_stale(model):
            print(f"ginscal: building the {model} FMU (missing or out of date) ...", file=sys.stderr)
            build_fmu(model)
        builtin_fmu(model)  # raises FmuNotAvailable when still unusable


def output_problem(out_dir: Path) -> str | None:
    """Why results cannot be written to ``out_dir`` (checked before a run), or None."""
    existing = out_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"cannot write results to {out_dir}: {existing} is not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"cannot write results to {out_dir}: {existing} is not writable"
    return None


def load(path: str):
    """The scenario at ``path``, its warnings printed; CommandError when it is invalid."""
    from ..scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(path)
    except ScenarioError as error:
        raise CommandError(str(error)) from None
    for warning in scenario.warnings:
        warn(warning)
    return scenario
