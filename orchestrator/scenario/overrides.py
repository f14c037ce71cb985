"""Command-line overrides of a scenario's values: ``--set PATH=VALUE`` (and the points of a sweep).

:func:`apply_overrides` sets values in a scenario file's parsed data before
it is validated, so an override is checked exactly like the file's own
value (units, ranges, the models' refusals). A PATH names a value by its
keys, dot-separated:

- a full path: ``time.stop``, ``parameters.latitude0``,
  ``instances.gins.parameters.v0_east``, ``random.seed``,
  ``random.normal.gins.gyro_bias_x`` (a key holding a dot, such as a draw's
  ``instance.parameter``, is matched whole), ``monte_carlo.runs``,
  ``parameters.injections.1.time`` (a list item by its index);
- a shorthand ``INSTANCE.PARAMETER`` for ``instances.INSTANCE.parameters.PARAMETER``
  (``gins.v0_east``), when INSTANCE is an instance and not a top-level key.

A path may name a value the file does not give yet when the file's
structure (:mod:`.schema`) or the model's declarations allow it (a
parameter the model declares, ``random.uniform``); any other path is
refused with one line proposing the closest key ("did you mean").
Setting ``...parameters.injections`` replaces the schedule: the
``v0_north``, ``v0_east`` and ``injection{k}_*`` values of that mapping are
removed (:mod:`.injections` refuses both in one mapping of a file).
A VALUE is read as YAML plain data: ``5000 s`` and ``-1500 ft/s`` are
strings (a value with its unit), ``3`` an integer, ``[1, 2]`` a list.
"""
from __future__ import annotations

import copy
import difflib
import re
from typing import Any, Iterable, Mapping

from ...components import MODELS
from .quantities import shown
from .schema import File, Instance, MonteCarlo, Random, Sweep, Time
from .spec import ScenarioError
from .yaml_data import YamlDataError, read_yaml

_SECTIONS = {"time": Time, "random": Random, "monte_carlo": MonteCarlo, "sweep": Sweep}
"""Top-level mappings whose keys the schema lists."""
_DOTTED = {("random", "normal"), ("random", "uniform"), ("random", "fixed"),
           ("sweep", "product"), ("sweep", "zip")}
"""Mappings keyed by a scenario path (which holds dots): the rest of an override's PATH is one key."""
INJECTIONS = "injections"
"""The key of an injection schedule in a ``parameters`` mapping (:mod:`.injections`)."""
SCHEDULE_PARAMETER = re.compile(r"v0_north|v0_east|injection\d+_(?:time|v_north|v_east)")
"""The parameters an ``injections`` list sets: an override of the list removes them from its mapping."""


def _fields(model) -> list[str]:
    return [f.alias or name for name, f in model.model_fields.items()]


def parse_set(text: str, source: str = "--set") -> tuple[str, Any]:
    """``"PATH=VALUE"`` → (PATH, VALUE read as YAML plain data). Raises :class:`ScenarioError`."""
    path, equals, value = text.partition("=")
    if not equals or not path.strip():
        raise ScenarioError(f"{source}: --set {shown(text)}: expected PATH=VALUE, e.g. gins.v0_east='-500 ft/s'")
    try:
        parsed = read_yaml(value) if value.strip() else None
    except YamlDataError as error:
        raise ScenarioError(f"{source}: --set {path.strip()}: {error}") from None
    if parsed is None:
        raise ScenarioError(f"{source}: --set {path.strip()}: no value after '='")
    return path.strip(), parsed


def _declared_parameters(data: dict, instance: str) -> list[str] | None:
    """The parameters a built-in instance's model declares (None: an FMU or unknown model, not known here)."""
    spec = (data.get("instances") or {}).get(instance)
    model = MODELS.get(spec.get("model")) if isinstance(spec, dict) and isinstance(spec.get("model"), str) else None
    return None if model is None else [v.name for v in model.variables if v.causality == "parameter"]


def _allowed(data: dict, keys: tuple, node: Any) -> list[str] | None:
    """The keys that may be set in the mapping at ``keys`` (None: any key; the resolver checks it)."""
    existing = list(node) if isinstance(node, dict) else []
    if not keys:
        return existing + _fields(File)
    if len(keys) == 1 and keys[0] in _SECTIONS:
        return existing + _fields(_SECTIONS[keys[0]])
    if len(keys) == 1 and keys[0] == "instances":
        return existing  # a new instance is not an override
    if len(keys) == 2 and keys[0] == "instances":
        return existing + _fields(Instance)
    if keys == ("parameters",):
        declared = set()
        for instance in data.get("instances") or {}:
            names = _declared_parameters(data, instance)
            if names is None:
                return None
            declared.update(names)
        return existing + sorted(declared) + [INJECTIONS]
    if len(keys) == 3 and keys[0] == "instances" and keys[2] == "parameters":
        names = _declared_parameters(data, keys[1])
        return None if names is None else existing + names + [INJECTIONS]
    if keys in _DOTTED:
        instances = data.get("instances") or {}
        dotted = [f"{i}.{p}" for i in instances for p in (_declared_parameters(data, i) or [])]
        return None if keys[0] == "sweep" else existing + dotted
    return existing


def _refuse(source: str, path: str, keys: tuple, key: str, allowed: list[str]) -> ScenarioError:
    where = ".".join(map(str, keys)) or "the top level"
    hint = difflib.get_close_matches(key, allowed, 1)
    if not hint and "." in key:  # a misspelt shorthand: propose among the last segment's neighbours
        hint = difflib.get_close_matches(key.rsplit(".", 1)[-1], allowed, 1)
    return ScenarioError(f"{source}: --set {path}: no {shown(key)} in {where}"
                         + (f" (did you mean {hint[0]!r}?)" if hint else ""))


def expand_path(data: dict, path: str, source: str = "--set") -> tuple:
    """The keys (str for mappings, int for list items) that ``path`` names in ``data``.

    Raises :class:`ScenarioError` for a path the scenario's structure and
    models do not have (see the module docstring).
    """
    parts = path.split(".")
    if parts[0] not in data and parts[0] not in _fields(File) and parts[0] in (data.get("instances") or {}):
        parts = ["instances", parts[0], "parameters", *parts[1:]]
    keys: tuple = ()
    node: Any = data
    i = 0
    while i < len(parts):
        rest = ".".join(parts[i:])
        if isinstance(node, list):
            if not parts[i].isdigit() or int(parts[i]) >= len(node):
                raise ScenarioError(f"{source}: --set {path}: {'.'.join(map(str, keys))} has items "
                                    f"0 … {len(node) - 1}, not {shown(parts[i])}")
            key: Any = int(parts[i])
            i += 1
        else:
            if node is not None and not isinstance(node, dict):
                raise ScenarioError(f"{source}: --set {path}: {'.'.join(map(str, keys))} is a value, "
                                    f"not a mapping")
            whole = keys in _DOTTED or (isinstance(node, dict) and rest in node)
            key = rest if whole else parts[i]
            i = len(parts) if whole else i + 1
            allowed = _allowed(data, keys, node)
            if allowed is not None and key not in allowed:
                shorthands = list(data.get("instances") or {}) if not keys else []
                raise _refuse(source, path, keys, key, allowed + shorthands)
        keys += (key,)
        node = node[key] if isinstance(node, (dict, list)) and (isinstance(node, list) or key in node) else None
    return keys


def _set(data: dict, keys: tuple, value: Any) -> None:
    node = data
    for key in keys[:-1]:
        if isinstance(node, dict) and not isinstance(node.get(key), (dict, list)):
            node[key] = {}
        node = node[key]
    node[keys[-1]] = value


def apply_overrides(data: Any, sets: Iterable[str] | Mapping[str, Any], source: str = "--set") -> Any:
    """A copy of a scenario file's parsed ``data`` with the overrides ``sets`` applied, in order.

    Parameters
    ----------
    data : the parsed scenario file (a mapping; returned unchanged, copied, when ``sets`` is empty).
    sets : ``"PATH=VALUE"`` strings (the command line's ``--set``), or a mapping PATH → value.
    source : the file, for the error messages.

    Raises
    ------
    ScenarioError
        One line, ``SOURCE: --set PATH: ...``, for a malformed override or a
        path the scenario does not have (with the closest key proposed).
    """
    result = copy.deepcopy(data)
    items = list(sets.items()) if isinstance(sets, Mapping) else [parse_set(s, source) for s in sets]
    if items and not isinstance(result, dict):
        raise ScenarioError(f"{source}: (top level): expected a mapping, got {type(result).__name__}")
    for path, value in items:
        keys = expand_path(result, path, source)
        _set(result, keys, copy.deepcopy(value))
        if keys[-1] == INJECTIONS:  # a new schedule replaces the one the mapping gave parameter by parameter
            parent = result
            for key in keys[:-1]:
                parent = parent[key]
            for name in [n for n in parent if SCHEDULE_PARAMETER.fullmatch(str(n))]:
                del parent[name]
    return result
