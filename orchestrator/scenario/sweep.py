"""Sweeps: a ``sweep:`` section makes one scenario file a list of scenarios, its points.

::

    sweep:
      product:                          # every combination (cartesian product), first path slowest
        gins.v0_east: [-250 ft/s, -1000 ft/s, -4000 ft/s]
        time.stop: [600 s, 1200 s]
      zip:                              # lists of one length, taken together (one axis of the product)
        parameters.latitude0: [0 deg, 35 deg, 70 deg]
        parameters.longitude0: [0 deg, 127 deg, 127 deg]

Each key is a scenario path as ``--set`` takes it (:mod:`.overrides`:
``instances.gins.parameters.v0_east`` or ``gins.v0_east``, ``time.stop``,
``parameters.injections``, ``random.normal.gins.gyro_bias_x``, a noise level
``gins.gyro_random_walk``), each value what the file would hold there. With
both, the zipped group is one more axis after the product's. Point i is the
file without its ``sweep`` section, its values set, and named
``NAME-point-iii``; nothing else changes, so its ``random`` section (seed
included) is the file's: run k of every point draws the same standard
normals and seeds (docs/design.md §6) — the same sensor errors, unless the
sweep changes a draw's σ.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from .load import scenario_from_dict
from .overrides import apply_overrides
from .quantities import shown
from .spec import Scenario, ScenarioError
from .yaml_data import YamlDataError, read_yaml_file

SWEEP = "sweep"


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: its index, folder label and the values it sets (path → value as in the file)."""

    index: int
    values: dict[str, Any]

    @property
    def label(self) -> str:
        """``point-iii``: its folder under the sweep's output folder."""
        return f"point-{self.index:03d}"


def sweep_points(data: dict, source: str) -> list[SweepPoint] | None:
    """The points of the ``sweep`` section of a parsed file (None without one). Raises :class:`ScenarioError`."""
    section = data.get(SWEEP) if isinstance(data, dict) else None
    if section is None:
        return None
    if not isinstance(section, dict) or not section or set(section) - {"product", "zip"}:
        raise ScenarioError(f"{source}: sweep: expected 'product' and/or 'zip' (scenario paths -> lists of "
                            f"values), got {shown(section)}")
    axes: list[list[dict[str, Any]]] = []
    for kind in ("product", "zip"):
        group = section.get(kind) or {}
        if not isinstance(group, dict):
            raise ScenarioError(f"{source}: sweep.{kind}: expected a mapping path -> list of values")
        for path, values in group.items():
            if not isinstance(values, list) or not values:
                raise ScenarioError(f"{source}: sweep.{kind}.{path}: expected a non-empty list of values, "
                                    f"got {shown(values)}")
        if kind == "product":
            axes += [[{path: v} for v in values] for path, values in group.items()]
        elif group:
            lengths = {path: len(values) for path, values in group.items()}
            if len(set(lengths.values())) > 1:
                raise ScenarioError(f"{source}: sweep.zip: the lists must have one length, got "
                                    + ", ".join(f"{p}: {n}" for p, n in lengths.items()))
            axes.append([dict(zip(group, row)) for row in zip(*group.values())])
    points = []
    for i, combination in enumerate(itertools.product(*axes)):
        values: dict[str, Any] = {}
        for part in combination:
            values.update(part)
        points.append(SweepPoint(i, values))
    return points


def point_data(data: dict, point: SweepPoint, source: str) -> dict:
    """The parsed file of ``point``: ``data`` without its sweep, the point's values set, the name suffixed."""
    base = {key: value for key, value in data.items() if key != SWEEP}
    where = f"{source}: sweep {point.label}"
    result = apply_overrides(base, point.values, where)
    result["name"] = f"{base.get('name')}-{point.label}"
    return result


@dataclass(frozen=True)
class FileScenarios:
    """A scenario file as a list of scenarios: itself, or its sweep's points.

    Attributes
    ----------
    path : the file.
    scenarios : the scenario of each point (one, ``points`` None, for a file without a sweep).
    points : the sweep's points, or None.
    """

    path: Path
    scenarios: tuple[Scenario, ...]
    points: tuple[SweepPoint, ...] | None


def read_scenario_data(path: str | Path, sets: Iterable[str] = ()) -> Any:
    """A scenario file's parsed data with the overrides ``sets`` applied. Raises :class:`ScenarioError`."""
    path = Path(path)
    try:
        data = read_yaml_file(path)
    except YamlDataError as error:
        raise ScenarioError(f"{path}: {error}") from None
    return apply_overrides(data, list(sets), str(path)) if sets else data


def has_sweep(path: str | Path, sets: Iterable[str] = ()) -> bool:
    """Whether the file, with ``sets``, has a ``sweep`` section (False when it cannot be read: loading says why)."""
    try:
        data = read_scenario_data(path, sets)
    except ScenarioError:
        return False
    return isinstance(data, dict) and SWEEP in data


def load_file_scenarios(path: str | Path, sets: Iterable[str] = ()) -> FileScenarios:
    """Every scenario of a file: the file itself, or each point of its sweep. Raises :class:`ScenarioError`."""
    path = Path(path)
    data = read_scenario_data(path, sets)
    points = sweep_points(data, str(path))
    if points is None:
        return FileScenarios(path, (scenario_from_dict(data, str(path), path.parent),), None)
    scenarios = tuple(scenario_from_dict(point_data(data, p, str(path)), f"{path} ({p.label})", path.parent)
                      for p in points)
    return FileScenarios(path, scenarios, tuple(points))
