"""The meaning of a scenario file, checked after its structure (:mod:`.schema`).

:class:`Resolver` checks, at the first problem one :class:`~.spec.ScenarioError`:
models and FMUs exist; ``fmu:`` paths (relative to the scenario's folder) stay
inside the scenario's folder, the project's FMU folder or a folder the caller
allows; values have units of the right dimension (:mod:`.quantities`) and lie
in the ranges the models declare; each built-in model accepts its parameters
(it is constructed once, as a run would); parameters are parameters;
connections go from an output to an input of the same dimension; an input has
at most one connection and every required input (:mod:`.interfaces`) has one;
the time grid is whole. An unconnected input that is not required (an FMU's)
is not an error: it goes to :attr:`~.spec.Scenario.warnings`.
"""
from __future__ import annotations



import difflib
import re
from pathlib import Path
from typing import Any, Mapping

import pydantic

from ...components import MODELS
from ...components.variables import Variable
from .builtin_fmus import project_fmu_dir
from .draws import RandomSpec
from .interfaces import ModelInterface, builtin_interface, fmu_interface
from .quantities import DISPLAY_UNITS, QuantityError, format_quantity, parse_quantity, same_dimension, shown
from .schema import File, Group, Instance, MonteCarlo, Random, pydantic_message
from .spec import Connection, InstanceSpec, MonteCarloSpec, Scenario, ScenarioError, time_grid
from .yaml_data import field_path

INSTANCE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
CONNECTION = re.compile(r"\s*([A-Za-z_]\w*)\.(\S+)\s*->\s*([A-Za-z_]\w*)\.(\S+)\s*")


def _a(word: str) -> str:
    return f"{'an' if word[0] in 'aeiou' else 'a'} {word}"


class Resolver:
    """The semantic checks, one :class:`ScenarioError` at the first problem."""

    def __init__(self, source: str, base_dir: Path, fmu_dirs: tuple[Path, ...] = ()):
        self.source = source
        self.base_dir = base_dir
        self.fmu_dirs = fmu_dirs
        self.origin: dict[tuple[str, str], tuple] = {}
        """(instance, parameter) → field path of the value the scenario sets."""
        self.warnings: list[str] = []

    def error(self, path: tuple, message: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {field_path(*path)}: {message}")

    def value(self, value: Any, variable: Variable, path: tuple,
              interface: ModelInterface | None = None) -> float | int:
        """``value`` in SI for ``variable``, inside the range ``interface`` declares for it."""
        try:
            result = parse_quantity(value, variable.unit, variable.type)
        except QuantityError as error:
            raise self.error(path, str(error)) from None
        violation = interface.range_violation(variable.name, result) if interface else None
        if violation:
            raise self.error(path, f"{shown(value)} is out of range: {variable.name} {violation}")
        return result

    def resolve(self, raw: File) -> Scenario:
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
        for spec in instances.values():
            self.check_construction(spec)
        connections = self.connections(raw.connections)
        random = self.random(raw.random) if raw.random is not None else None
        self.check_inputs(instances, connections)
        self.check_shared(instances, connections)
        return Scenario(raw.name, raw.description or "", self.source, start, stop, step, n_steps,
                        instances, connections, random, tuple(self.warnings), self.monte_carlo(raw.monte_carlo))

    def monte_carlo(self, raw: MonteCarlo | None) -> MonteCarloSpec | None:
        """The ``monte_carlo`` section with its record interval in s."""
        if raw is None:
            return None
        every = None
        if raw.record_every is not None:
            every = self.value(raw.record_every, Variable("record_every", "parameter", "s", ""),
                               ("monte_carlo", "record_every"))
            if not every > 0.0:
                raise self.error(("monte_carlo", "record_every"), f"must be > 0 s, got {every:g} s")
        return MonteCarloSpec(raw.runs, every)

    def interface(self, name: str, spec: Instance) -> ModelInterface:
        path = ("instances", name)
        if not INSTANCE_NAME.fullmatch(name):
            raise self.error(path, f"instance name {name!r} must match {INSTANCE_NAME.pattern}")
        if spec.model is not None:
            if spec.model not in MODELS:
                hint = difflib.get_close_matches(spec.model, MODELS, 1)
                raise self.error(path + ("model",), f"unknown model {shown(spec.model)} "
                                 + (f"(did you mean {hint[0]!r}?)" if hint else
                                    f"(built-in models: {', '.join(MODELS)})"))
            return builtin_interface(spec.model)
        fmu = self.fmu_path(spec.fmu, path + ("fmu",))
        try:
            return fmu_interface(fmu)
        except Exception as error:  # fmpy raises several kinds for a bad file
            raise self.error(path + ("fmu",), f"{spec.fmu!r} is not a usable FMU: "
                             f"{' '.join(str(error).split()) or type(error).__name__}") from None

    def fmu_path(self, given: str, path: tuple) -> Path:
        """The FMU file ``given`` names (relative to the scenario's folder), if it may be used.

        The resolved path (symbolic links followed) must lie inside the
        scenario's folder, the project's FMU folder or a folder the caller
        allows: a scenario file is data and does not get to load code from
        anywhere else.
        """
        fmu = (self.base_dir / given).resolve()
        roots = (self.base_dir.resolve(), project_fmu_dir(), *(d.resolve() for d in self.fmu_dirs))
        if not any(fmu.is_relative_to(root) for root in roots):
            more = f" and {', '.join(map(str, roots[2:]))}" if roots[2:] else ""
            raise self.error(path, f"{given!r} leaves the scenario's folder ({roots[0]}) and the "
                             f"project's FMU folder ({roots[1]}){more}: FMUs must be in one of them")
        if not fmu.is_file():
            raise self.error(path, f"no FMU file {str(fmu)!r}")
        return fmu

    def variable(self, instance: str, name: str, causality: str, path: tuple) -> Variable:
        """The variable ``instance.name``, which must have ``causality``."""
        if instance not in self.interfaces:
            hint = difflib.get_close_matches(instance, self.interfaces, 1)
            raise self.error(path, f"no instance {shown(instance)}"
                             + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        iface = self.interfaces[instance]
        variable = iface.by_name.get(name)
        if variable is None:
            names = [v.name for v in iface.of_causality(causality)]
            hint = difflib.get_close_matches(name, names, 1)
            raise self.error(path, f"{instance} ({iface.identifier}) has no {causality} {shown(name)}"
                             + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        if variable.causality != causality:
            raise self.error(path, f"{instance}.{name} is {_a(variable.causality)}, "
                             f"not {_a(causality)}")
        return variable

    def parameters(self, raw: File) -> dict[str, dict[str, float | int]]:
        values: dict[str, dict[str, float | int]] = {name: {} for name in raw.instances}
        for name, value in raw.parameters.items():
            declaring = [(instance, iface.by_name[name]) for instance, iface in self.interfaces.items()
                         if name in iface.by_name and iface.by_name[name].causality == "parameter"]
            if not declaring:
                raise self.error(("parameters", name), f"no instance declares a parameter {shown(name)}")
            for instance, variable in declaring:
                values[instance][name] = self.value(value, variable, ("parameters", name),
                                                    self.interfaces[instance])
                self.origin[instance, name] = ("parameters", name)
        for instance, spec in raw.instances.items():
            for name, value in spec.parameters.items():
                path = ("instances", instance, "parameters", name)
                variable = self.variable(instance, name, "parameter", path)
                values[instance][name] = self.value(value, variable, path, self.interfaces[instance])
                self.origin[instance, name] = path
        return values

    def check_construction(self, spec: InstanceSpec) -> None:
        """Build a built-in model once with the scenario's values, as a run does.

        The model's own checks (``case`` must be 1, 2 or 3, ...) then give a
        scenario error naming the instance and, when one value alone is
        refused, the field that sets it. FMU instances are checked when they
        are initialized (a run), against their declared ranges here.
        """
        if spec.interface.fmu is not None:
            return
        model = MODELS[spec.model]

        def refusal(parameters: Mapping[str, float | int]) -> str | None:
            try:
                model(dict(parameters))
            except Exception as error:  # any exception of the model's constructor is its refusal
                return " ".join(str(error).split()) or type(error).__name__
            return None

        why = refusal(spec.parameters)
        if why is None:
            return
        alone = [name for name in spec.parameters if refusal({name: spec.parameters[name]})]
        named = [name for name in spec.parameters if re.search(rf"\b{re.escape(name)}\b", why)]
        culprit = next(iter([n for n in alone if n in named] or alone or named), None)
        if culprit is None:
            raise self.error(("instances", spec.name), f"the {spec.model} model refuses its parameters: {why}")
        raise self.error(self.origin[spec.name, culprit], f"the {spec.model} model of instance {spec.name} "
                         f"refuses {culprit} = {shown(spec.parameters[culprit])}: {why}")

    def connections(self, items: list[Any]) -> tuple[Connection, ...]:
        result: list[Connection] = []
        fed: dict[tuple[str, str], str] = {}
        for i, item in enumerate(items):
            path = ("connections", i)
            if isinstance(item, str):
                match = CONNECTION.fullmatch(item)
                if match is None:
                    raise self.error(path, f"{shown(item)} is not 'instance.output -> instance.input'")
                pairs = [(Connection(*match.groups()), path)]
            elif isinstance(item, dict):
                try:
                    group = Group.model_validate(item)
                except pydantic.ValidationError as error:
                    raise pydantic_message(self.source, error, *path) from None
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
        if self.interfaces[c.source].is_analysis:
            raise self.error(path, f"{c}: {c.source} is an analysis ({self.interfaces[c.source].identifier}); "
                             f"its outputs exist only after the run and cannot feed an input")
        if (out.type, inp.type) != ("Real", "Real"):
            raise self.error(path, f"{c}: only Real outputs and inputs can be connected")
        if not same_dimension(out.unit, inp.unit):
            raise self.error(path, f"{c} connects {out.unit!r} to {inp.unit!r}")
        key = (c.target, c.input)
        if key in fed:
            raise self.error(path, f"input {c.target}.{c.input} is already connected ({fed[key]})")
        fed[key] = str(c)

    def check_inputs(self, instances: dict[str, InstanceSpec], connections: tuple[Connection, ...]) -> None:
        """A required input left unconnected is an error; any other one a warning."""
        fed = {(c.target, c.input) for c in connections}
        for name, spec in instances.items():
            loose = [v for v in spec.interface.of_causality("input") if (name, v.name) not in fed]
            required = [v.name for v in loose if v.name in spec.interface.required_inputs]
            if required:
                listed = ", ".join(required[:3]) + (f" (and {len(required) - 3} more)" if len(required) > 3 else "")
                raise self.error(("instances", name), f"input{'s' if len(required) > 1 else ''} {listed} "
                                 f"of {spec.model} must be connected (its start values are placeholders, "
                                 f"not data)")
            for v in loose:
                self.warnings.append(f"{self.source}: {field_path('instances', name)}: input {v.name} is "
                                     f"not connected; it keeps its start value {v.start!r}")

    def check_shared(self, instances: dict[str, InstanceSpec], connections: tuple[Connection, ...]) -> None:
        """Warn where a target's ``shared`` parameter differs from the same-named parameter of its source.

        ``shared`` (:class:`~ginscal.components.variables.Variable`) marks what
        an estimator must have in common with the simulation feeding it — its
        noise model and integration step (docs/design.md §4.1); the values
        compared are the resolved ones (defaults and scenario values, not draws).
        """
        def value(spec: InstanceSpec, variable: Variable):
            return spec.parameters.get(variable.name, variable.start)

        for source, target in dict.fromkeys((c.source, c.target) for c in connections):
            src, dst = instances[source], instances[target]
            for variable in dst.interface.of_causality("parameter"):
                theirs = src.interface.by_name.get(variable.name)
                if not variable.shared or theirs is None or theirs.causality != "parameter":
                    continue
                mine, other = value(dst, variable), value(src, theirs)
                if float(mine) != float(other):
                    unit = variable.display_unit if variable.display_unit in DISPLAY_UNITS else None
                    show = (lambda v: format_quantity(v, unit)) if unit else (lambda v: f"{v!r} {variable.unit}")
                    self.warnings.append(
                        f"{self.source}: {field_path('instances', target)}: {target}.{variable.name} = "
                        f"{show(mine)} differs from {source}.{variable.name} = {show(other)} (the estimator's "
                        f"noise model must be the simulation's)")

    def random(self, raw: Random) -> RandomSpec:
        normal = []
        for key, sigma in raw.normal.items():
            path = ("random", "normal", key)
            variable = self.variable(*self.split(key, path), "parameter", path)
            if variable.type != "Real":
                raise self.error(path, f"{key} is an Integer parameter; draw it under 'seeds'")
            value = self.value(sigma, variable, path)
            if not value >= 0.0:
                raise self.error(path, f"1-sigma must be >= 0, got {shown(sigma)}")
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
            raise self.error(path, f"{shown(key)} is not 'instance.parameter'")
        return instance, name
