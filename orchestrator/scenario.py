"""Scenario files: loading, validation and the resolved :class:`Scenario`.

Format (see ``scenarios/paper_true_model.yaml``)::

    name: paper_true_model            # [A-Za-z0-9_-]+
    description: ...                  # optional
    time: {start: 0 s, stop: 5000 s, step: 1 s}
    parameters: {latitude0: 36.4 deg} # set on every instance declaring that parameter
    instances:                        # name -> {model: X} or {fmu: path.fmu}, + parameters
      truth: {model: TrueModel}
    connections:                      # "a.out -> b.in", or a group
      - from: gins                    #   one source, one or several targets,
        to: [case1, case2]            #   output -> input variable map
        variables: {latitude: gins_latitude}
    random: {seed: 1, normal: {gins.gyro_bias_x: 0.01 deg/h}, seeds: [gins.seed]}

The file is read with ``yaml.safe_load``, its structure checked with
pydantic (unknown keys refused everywhere), then its meaning: models and
FMUs exist, values have units of the right dimension
(:mod:`.quantities`), parameters are parameters, connections go from an
output to an input of the same dimension, an input has at most one
connection, the time grid is whole. Every problem is a
:class:`ScenarioError` of one line: ``FILE: FIELD.PATH: what is wrong``.
"""
from __future__ import annotations

import dataclasses
import difflib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pydantic
import yaml
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ..components import MODELS
from ..components.variables import Variable
from .interfaces import ModelInterface, builtin_interface, fmu_interface
from .draws import RandomSpec, draw_parameters
from .quantities import QuantityError, parse_quantity, same_dimension

INSTANCE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
CONNECTION = re.compile(r"\s*([A-Za-z_]\w*)\.(\S+)\s*->\s*([A-Za-z_]\w*)\.(\S+)\s*")
GRID_TOLERANCE = 1e-9
"""(stop − start)/step must be an integer within this relative tolerance."""


def _a(word: str) -> str:
    return f"{'an' if word[0] in 'aeiou' else 'a'} {word}"


class ScenarioError(ValueError):
    """An invalid scenario; the message is one line naming file and field."""


# --------------------------------------------------------------------------- file structure

class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class _Time(_Strict):
    start: Any
    stop: Any
    step: Any


class _Instance(_Strict):
    model: str | None = None
    fmu: str | None = None
    parameters: dict[str, Any] = {}

    @model_validator(mode="after")
    def _one_kind(self):
        if (self.model is None) == (self.fmu is None):
            raise ValueError("give exactly one of 'model' and 'fmu'")
        return self


class _Group(_Strict):
    source: str = Field(alias="from")
    to: list[str] = Field(min_length=1)
    variables: dict[str, str] = Field(min_length=1)

    @field_validator("to", mode="before")
    @classmethod
    def _one_target(cls, value):
        return [value] if isinstance(value, str) else value


class _Random(_Strict):
    seed: int = Field(ge=0)
    normal: dict[str, Any] = {}
    seeds: list[str] = []


class _File(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_-]+$")
    description: str | None = None
    time: _Time
    parameters: dict[str, Any] = {}
    instances: dict[str, _Instance] = Field(min_length=1)
    connections: list[Any] = []
    random: _Random | None = None


def field_path(*parts) -> str:
    """``("instances", "gins", "parameters")`` → ``instances.gins.parameters``; ints as ``[i]``."""
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "(top level)"


def _pydantic_message(source: str, error: pydantic.ValidationError, *prefix) -> ScenarioError:
    first = error.errors()[0]
    message = {"extra_forbidden": "unknown key", "missing": "required field missing"}.get(
        first["type"], first["msg"].removeprefix("Value error, "))
    if first["type"] not in ("extra_forbidden", "missing") and "input" in first:
        message += f" (got {first['input']!r})"
    more = error.error_count() - 1
    if more:
        message += f" (and {more} more problem{'s' if more > 1 else ''})"
    return ScenarioError(f"{source}: {field_path(*prefix, *first['loc'])}: {message}")


# --------------------------------------------------------------------------- resolved scenario

@dataclass(frozen=True)
class Connection:
    """``source.output -> target.input``."""

    source: str
    output: str
    target: str
    input: str

    def __str__(self) -> str:
        return f"{self.source}.{self.output} -> {self.target}.{self.input}"


@dataclass(frozen=True)
class InstanceSpec:
    """One instance: its model and the parameters the scenario sets (SI)."""

    name: str
    interface: ModelInterface
    parameters: dict[str, float | int]

    @property
    def model(self) -> str:
        """Model identifier."""
        return self.interface.identifier


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, every value in SI.

    Attributes
    ----------
    name, description : from the file.
    source : the file it came from (or a label).
    start, stop, step : time grid [s]; ``n_steps`` = (stop − start)/step.
    instances : name → :class:`InstanceSpec`, file order.
    connections : every connection, one per connected input.
    random : the seeded draws, or None.
    """

    name: str
    description: str
    source: str
    start: float
    stop: float
    step: float
    n_steps: int
    instances: dict[str, InstanceSpec]
    connections: tuple[Connection, ...]
    random: RandomSpec | None = None

    def with_time(self, start: float | None = None, stop: float | None = None,
                  step: float | None = None) -> "Scenario":
        """A copy on another time grid [s] (e.g. shortened for a test)."""
        start = self.start if start is None else float(start)
        stop = self.stop if stop is None else float(stop)
        step = self.step if step is None else float(step)
        return dataclasses.replace(self, start=start, stop=stop, step=step,
                                   n_steps=time_grid(start, stop, step))

    def drawn(self, run_index: int = 0) -> dict[tuple[str, str], float | int]:
        """The values drawn for run ``run_index`` (empty without a ``random`` section)."""
        return draw_parameters(self.random, run_index) if self.random else {}

    def resolved_parameters(self, run_index: int = 0) -> dict[str, dict[str, float | int]]:
        """Every parameter of every instance [SI]: defaults, scenario values, then draws."""
        resolved = {}
        for name, spec in self.instances.items():
            values = {v.name: float(v.start) if v.type == "Real" else int(v.start)
                      for v in spec.interface.of_causality("parameter")}
            values.update(spec.parameters)
            resolved[name] = values
        for (instance, parameter), value in self.drawn(run_index).items():
            resolved[instance][parameter] = value
        return resolved


def time_grid(start: float, stop: float, step: float) -> int:
    """The number of steps of a time grid; ValueError unless it is whole and forward."""
    if not step > 0.0:
        raise ValueError(f"step must be > 0 s, got {step} s")
    if not stop > start:
        raise ValueError(f"stop ({stop} s) must be after start ({start} s)")
    steps = (stop - start) / step
    n = round(steps)
    if n < 1 or abs(steps - n) > GRID_TOLERANCE * steps:
        raise ValueError(f"(stop - start)/step = {steps!r} is not a whole number of steps")
    return n


# --------------------------------------------------------------------------- loading

def load_scenario(path: str | Path) -> Scenario:
    """Read, validate and resolve a scenario file. Raises :class:`ScenarioError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ScenarioError(f"{path}: cannot read: {error.strerror or error}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "(top level)"
        what = getattr(error, "problem", None) or str(error)
        raise ScenarioError(f"{path}: {where}: invalid YAML: {' '.join(str(what).split())}") from None
    return scenario_from_dict(data, source=str(path), base_dir=path.parent)


def scenario_from_dict(data: Any, source: str = "<scenario>", base_dir: str | Path = ".") -> Scenario:
    """Validate and resolve a scenario given as parsed YAML. Raises :class:`ScenarioError`."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: (top level): expected a mapping, got {type(data).__name__}")
    try:
        raw = _File.model_validate(data)
    except pydantic.ValidationError as error:
        raise _pydantic_message(source, error) from None
    return _Resolver(source, Path(base_dir)).resolve(raw)


class _Resolver:
    """The semantic checks, one :class:`ScenarioError` at the first problem."""

    def __init__(self, source: str, base_dir: Path):
        self.source = source
        self.base_dir = base_dir

    def error(self, path: tuple, message: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {field_path(*path)}: {message}")

    def value(self, value: Any, variable: Variable, path: tuple) -> float | int:
        try:
            return parse_quantity(value, variable.unit, variable.type)
        except QuantityError as error:
            raise self.error(path, str(error)) from None

    def resolve(self, raw: _File) -> Scenario:
        t = raw.time
        start, stop, step = (self.value(getattr(t, key), Variable(key, "parameter", "s", ""), ("time", key))
                             for key in ("start", "stop", "step"))
        try:
            n_steps = time_grid(start, stop, step)
        except ValueError as error:
            raise self.error(("time",), str(error)) from None
        self.interfaces = {name: self.interface(name, spec) for name, spec in raw.instances.items()}
        parameters = self.parameters(raw)
        instances = {name: InstanceSpec(name, self.interfaces[name], parameters[name])
                     for name in raw.instances}
        connections = self.connections(raw.connections)
        random = self.random(raw.random) if raw.random is not None else None
        return Scenario(raw.name, raw.description or "", self.source, start, stop, step, n_steps,
                        instances, connections, random)

    def interface(self, name: str, spec: _Instance) -> ModelInterface:
        path = ("instances", name)
        if not INSTANCE_NAME.fullmatch(name):
            raise self.error(path, f"instance name {name!r} must match {INSTANCE_NAME.pattern}")
        if spec.model is not None:
            if spec.model not in MODELS:
                raise self.error(path + ("model",), f"unknown model {spec.model!r} "
                                 f"(built-in models: {', '.join(MODELS)})")
            return builtin_interface(spec.model)
        fmu = self.base_dir / spec.fmu
        if not fmu.is_file():
            raise self.error(path + ("fmu",), f"no FMU file {str(fmu)!r}")
        try:
            return fmu_interface(fmu)
        except Exception as error:  # fmpy raises several kinds for a bad file
            raise self.error(path + ("fmu",), f"cannot read {str(fmu)!r}: "
                             f"{' '.join(str(error).split())}") from None

    def variable(self, instance: str, name: str, causality: str, path: tuple) -> Variable:
        """The variable ``instance.name``, which must have ``causality``."""
        if instance not in self.interfaces:
            hint = difflib.get_close_matches(instance, self.interfaces, 1)
            raise self.error(path, f"no instance {instance!r}"
                             + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        iface = self.interfaces[instance]
        variable = iface.by_name.get(name)
        if variable is None:
            names = [v.name for v in iface.of_causality(causality)]
            hint = difflib.get_close_matches(name, names, 1)
            raise self.error(path, f"{instance} ({iface.identifier}) has no {causality} {name!r}"
                             + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        if variable.causality != causality:
            raise self.error(path, f"{instance}.{name} is {_a(variable.causality)}, "
                             f"not {_a(causality)}")
        return variable

    def parameters(self, raw: _File) -> dict[str, dict[str, float | int]]:
        values: dict[str, dict[str, float | int]] = {name: {} for name in raw.instances}
        for name, value in raw.parameters.items():
            declaring = [(instance, iface.by_name[name]) for instance, iface in self.interfaces.items()
                         if name in iface.by_name and iface.by_name[name].causality == "parameter"]
            if not declaring:
                raise self.error(("parameters", name), f"no instance declares a parameter {name!r}")
            for instance, variable in declaring:
                values[instance][name] = self.value(value, variable, ("parameters", name))
        for instance, spec in raw.instances.items():
            for name, value in spec.parameters.items():
                path = ("instances", instance, "parameters", name)
                variable = self.variable(instance, name, "parameter", path)
                values[instance][name] = self.value(value, variable, path)
        return values

    def connections(self, items: list[Any]) -> tuple[Connection, ...]:
        result: list[Connection] = []
        fed: dict[tuple[str, str], str] = {}
        for i, item in enumerate(items):
            path = ("connections", i)
            if isinstance(item, str):
                match = CONNECTION.fullmatch(item)
                if match is None:
                    raise self.error(path, f"{item!r} is not 'instance.output -> instance.input'")
                pairs = [(Connection(*match.groups()), path)]
            elif isinstance(item, dict):
                try:
                    group = _Group.model_validate(item)
                except pydantic.ValidationError as error:
                    raise _pydantic_message(self.source, error, *path) from None
                pairs = [(Connection(group.source, output, target, input_),
                          path + ("variables", output))
                         for target in group.to for output, input_ in group.variables.items()]
            else:
                raise self.error(path, f"expected a string or a mapping, got {type(item).__name__}")
            for connection, where in pairs:
                self.check_connection(connection, where, fed)
                result.append(connection)
        return tuple(result)

    def check_connection(self, c: Connection, path: tuple, fed: dict) -> None:
        out = self.variable(c.source, c.output, "output", path)
        inp = self.variable(c.target, c.input, "input", path)
        if c.source == c.target:
            raise self.error(path, f"{c} connects an instance to itself")
        if (out.type, inp.type) != ("Real", "Real"):
            raise self.error(path, f"{c}: only Real outputs and inputs can be connected")
        if not same_dimension(out.unit, inp.unit):
            raise self.error(path, f"{c} connects {out.unit!r} to {inp.unit!r}")
        key = (c.target, c.input)
        if key in fed:
            raise self.error(path, f"input {c.target}.{c.input} is already connected ({fed[key]})")
        fed[key] = str(c)

    def random(self, raw: _Random) -> RandomSpec:
        normal = []
        for key, sigma in raw.normal.items():
            path = ("random", "normal", key)
            variable = self.variable(*self.split(key, path), "parameter", path)
            if variable.type != "Real":
                raise self.error(path, f"{key} is an Integer parameter; draw it under 'seeds'")
            value = self.value(sigma, variable, path)
            if not value >= 0.0:
                raise self.error(path, f"1-sigma must be >= 0, got {sigma!r}")
            normal.append((self.split(key, path), value))
        seeds = []
        for i, key in enumerate(raw.seeds):
            path = ("random", "seeds", i)
            variable = self.variable(*self.split(key, path), "parameter", path)
            if variable.type != "Integer":
                raise self.error(path, f"{key} is not an Integer parameter")
            if key in raw.normal or self.split(key, path) in seeds:
                raise self.error(path, f"{key} is drawn twice")
            seeds.append(self.split(key, path))
        return RandomSpec(raw.seed, tuple(normal), tuple(seeds))

    def split(self, key: str, path: tuple) -> tuple[str, str]:
        instance, dot, name = key.partition(".")
        if not dot or not name:
            raise self.error(path, f"{key!r} is not 'instance.parameter'")
        return instance, name
