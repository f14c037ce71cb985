"""Loading a scenario: read the file as plain data, check its structure, resolve its meaning.

:func:`load_scenario` (a file) and :func:`scenario_from_dict` (parsed YAML)
give a :class:`~.spec.Scenario` or raise :class:`~.spec.ScenarioError`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

import pydantic

from .overrides import apply_overrides
from .resolve import Resolver
from .schema import File, pydantic_message
from .spec import Scenario, ScenarioError
from .yaml_data import YamlDataError, read_yaml_file


def load_scenario(path: str | Path, fmu_dirs: Iterable[str | Path] = (), sets=()) -> Scenario:
    """Read, validate and resolve a scenario file. Raises :class:`ScenarioError`.

    The file is read as plain YAML data (:func:`.yaml_data.read_yaml_file`);
    ``sets`` are overrides applied to it first (``"PATH=VALUE"`` strings or a
    mapping, :func:`.overrides.apply_overrides`).
    ``fmu_dirs``: folders besides the scenario's own and the project's FMU
    folder that ``fmu:`` paths may point into.
    """
    path = Path(path)
    try:
        data = read_yaml_file(path)
    except YamlDataError as error:
        raise ScenarioError(f"{path}: {error}") from None
    if sets:
        data = apply_overrides(data, sets, str(path))
    return scenario_from_dict(data, source=str(path), base_dir=path.parent, fmu_dirs=fmu_dirs)


def scenario_from_dict(data: Any, source: str = "<scenario>", base_dir: str | Path = ".",
                       fmu_dirs: Iterable[str | Path] = ()) -> Scenario:
    """Validate and resolve a scenario given as parsed YAML. Raises :class:`ScenarioError`.

    ``base_dir`` is the scenario's folder: ``fmu:`` paths are relative to it
    and must stay inside it, the project's FMU folder or one of ``fmu_dirs``.
    """
    if data is None:
        raise ScenarioError(f"{source}: (top level): the scenario is empty")
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: (top level): expected a mapping, got {type(data).__name__}")
    try:
        raw = File.model_validate(data)
    except pydantic.ValidationError as error:
        raise pydantic_message(source, error) from None
    except RecursionError:
        raise ScenarioError(f"{source}: (top level): nested too deeply") from None
    return Resolver(source, Path(base_dir), tuple(Path(d) for d in fmu_dirs)).resolve(raw)
