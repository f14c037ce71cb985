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
from typing import Any

import pydantic

from ...components import MODELS
from ...components.variables import ParameterError, Variable
from .builtin_fmus import project_fmu_dir
from .draws import RandomSpec
from .injections import expand_injections
from .interfaces import ModelInterface, builtin_interface, fmu_interface
from .quantities import DISPLAY_UNITS, QuantityError, format_quantity, parse_quantity, same_dimension, shown
from .schema import File, Group, Instance, MonteCarlo, Random, pydantic_message
from .spec import Connection, InstanceSpec, MonteCarloSpec, Scenario, ScenarioError, time_grid
from .yaml_data import field_path

INSTANCE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
REFERENCE = re.compile(r"([A-Za-z_]\w*)\.([A-Za-z_]\w*)")
"""A 1σ given as another parameter: ``case3.prior_gyro_bias_x``."""
PATTERN = re.compile(r"([A-Za-z_]\w*)\.\*")
"""A ``normal`` key for every parameter of an instance: ``gins.*``."""
REFERENCE_PATTERN = re.compile(r"([A-Za-z_]\w*)\.(\w*)\*")
"""Its 1σ parameters: ``case3.prior_*``."""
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
            result = parse_quantity(value, variable.unit, variable.type, variable.choices)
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
        self.parameter_values = parameters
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

    def instance(self, instance: str, path: tuple) -> ModelInterface:
        """The interface of the instance named ``instance``, which must exist."""
        if instance not in self.interfaces:
            hint = difflib.get_close_matches(instance, self.interfaces, 1)
            raise self.error(path, f"no instance {shown(instance)}"
                             + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        return self.interfaces[instance]

    def variable(self, instance: str, name: str, causality: str, path: tuple) -> Variable:
        """The variable ``instance.name``, which must have ``causality``."""
        iface = self.instance(instance, path)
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
        top, origins = expand_injections(raw.parameters, list(self.interfaces.values()), ("parameters",),
                                         self.error)
        for name, value in top.items():
            declaring = [(instance, iface.by_name[name]) for instance, iface in self.interfaces.items()
                         if name in iface.by_name and iface.by_name[name].causality == "parameter"]
            if not declaring:
                raise self.error(("parameters", name), f"no instance declares a parameter {shown(name)}")
            for instance, variable in declaring:
                path = origins.get(name, ("parameters", name))
                values[instance][name] = self.value(value, variable, path, self.interfaces[instance])
                self.origin[instance, name] = path
        for instance, spec in raw.instances.items():
            where = ("instances", instance, "parameters")
            given, origins = expand_injections(spec.parameters, [self.interfaces[instance]], where, self.error)
            for name, value in given.items():
                path = origins.get(name, where + (name,))
                variable = self.variable(instance, name, "parameter", path)
                values[instance][name] = self.value(value, variable, path, self.interfaces[instance])
                self.origin[instance, name] = path
        return values

    def check_construction(self, spec: InstanceSpec) -> None:
        """Build a built-in model once with the scenario's values, as a run does.

        The model checks its parameters against their declarations
        (:func:`~ginscal.components.variables.check_declared`); a refusal is a
        :class:`~ginscal.components.variables.ParameterError` that names the
        parameter, and so the field that sets it. Any other refusal names the
        instance. FMU instances are checked when they are initialized (a run),
        against their declared ranges here.
        """
        if spec.interface.fmu is not None:
            return
        try:
            MODELS[spec.model](dict(spec.parameters))
        except ParameterError as error:
            where = self.origin.get((spec.name, error.name), ("instances", spec.name))
            raise self.error(where, f"the {spec.model} model of instance {spec.name} refuses {error.name} = "
                             f"{shown(spec.parameters.get(error.name))}: {error}") from None
        except Exception as error:  # any other exception of the model's constructor is its refusal
            why = " ".join(str(error).split()) or type(error).__name__
            raise self.error(("instances", spec.name), f"the {spec.model} model refuses its parameters: "
                             f"{why}") from None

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
        normal, means = [], []
        for key, sigma in self.expand_patterns(raw.normal).items():
            path = ("random", "normal", key)
            variable = self.variable(*self.split(key, path), "parameter", path)
            if variable.type != "Real":
                raise self.error(path, f"{key} is an Integer parameter; draw it under 'seeds'")
            if isinstance(sigma, dict):  # {mean: X, sigma: Y}
                mean, sigma, path = self.draw_fields(sigma, ("mean", "sigma"), ("sigma",), variable, path)
                if mean is not None:
                    means.append((self.split(key, ("random", "normal", key)), mean))
            value = self.sigma(sigma, variable, path)
            if not value >= 0.0:
                raise self.error(path, f"1-sigma must be >= 0, got {shown(sigma)}")
            normal.append((self.split(key, ("random", "normal", key)), value))
        uniform, fixed = self.uniform_and_fixed(raw, {k for k, _ in normal})
        seeds = []
        for i, key in enumerate(raw.seeds):
            path = ("random", "seeds", i)
            variable = self.variable(*self.split(key, path), "parameter", path)
            if variable.type != "Integer":
                raise self.error(path, f"{key} is not an Integer parameter")
            if key in raw.normal or self.split(key, path) in seeds or key in raw.uniform or key in raw.fixed:
                raise self.error(path, f"{key} is drawn twice")
            seeds.append(self.split(key, path))
        return RandomSpec(raw.seed, tuple(normal), tuple(seeds), tuple(means), tuple(uniform), tuple(fixed))

    def draw_fields(self, given: dict, keys: tuple, required: tuple, variable: Variable, path: tuple):
        """The fields ``keys`` of a draw's mapping: the first in SI (None when absent), the last raw, its path."""
        for key in given:
            if key not in keys:
                hint = difflib.get_close_matches(str(key), keys, 1)
                raise self.error(path + (key,), "unknown key" + (f" (did you mean {hint[0]!r}?)" if hint else ""))
        for key in required:
            if key not in given:
                raise self.error(path + (key,), "required field missing")
        first = (self.value(given[keys[0]], variable, path + (keys[0],), self.interfaces[path[2].split(".")[0]])
                 if keys[0] in given else None)
        return first, given[keys[-1]], path + (keys[-1],)

    def uniform_and_fixed(self, raw: Random, taken: set) -> tuple[list, list]:
        """``random.uniform`` ({low, high} or [low, high], with units) and ``random.fixed`` (a value)."""
        uniform, fixed = [], []
        for section, entries in (("uniform", raw.uniform), ("fixed", raw.fixed)):
            for key, given in entries.items():
                path = ("random", section, key)
                pair = self.split(key, path)
                variable = self.variable(*pair, "parameter", path)
                interface = self.interfaces[pair[0]]
                if variable.type != "Real":
                    raise self.error(path, f"{key} is an Integer parameter; draw it under 'seeds'")
                if pair in taken:
                    raise self.error(path, f"{key} is drawn twice")
                taken.add(pair)
                if section == "fixed":
                    fixed.append((pair, self.value(given, variable, path, interface)))
                    continue
                if isinstance(given, list) and len(given) == 2:
                    given = {"low": given[0], "high": given[1]}
                if not isinstance(given, dict):
                    raise self.error(path, f"expected {{low: X, high: Y}} or [X, Y], got {shown(given)}")
                low, high, high_path = self.draw_fields(given, ("low", "high"), ("low", "high"), variable, path)
                high = self.value(high, variable, high_path, interface)
                if not high >= low:
                    raise self.error(path, f"high must be >= low, got [{shown(given['low'])}, {shown(given['high'])}]")
                uniform.append((pair, low, high))
        return uniform, fixed

    def expand_patterns(self, normal: dict[str, Any]) -> dict[str, Any]:
        """``normal`` with each ``A.*: B.prefix*`` entry replaced by ``A.P: B.prefixP`` for every Real
        parameter P of instance A for which B declares a parameter ``prefixP``, in A's declaration order.

        An explicit ``A.P`` entry beside the pattern overrides it for that parameter and keeps the
        pattern's place in the draw order (there is one pattern per instance: YAML keys are unique)."""
        out: dict[str, Any] = {}
        for key, value in normal.items():
            match = PATTERN.fullmatch(key)
            if match is None:
                out.setdefault(key, value)
                continue
            path = ("random", "normal", key)
            target = REFERENCE_PATTERN.fullmatch(value) if isinstance(value, str) else None
            if target is None:
                raise self.error(path, f"a pattern {key!r} takes a pattern 'instance.prefix*' of the 1-sigma "
                                 f"parameters, got {shown(value)}")
            source, (instance, prefix) = match.group(1), target.groups()
            declared = self.instance(instance, path).by_name
            matched = {f"{source}.{v.name}": f"{instance}.{prefix}{v.name}"
                       for v in self.instance(source, path).of_causality("parameter")
                       if v.type == "Real" and prefix + v.name in declared}
            if not matched:
                raise self.error(path, f"{instance} declares no parameter {prefix}P for any parameter P of {source}")
            for drawn, sigma in matched.items():
                out.setdefault(drawn, normal.get(drawn, sigma))
        return out

    def sigma(self, value: Any, variable: Variable, path: tuple) -> float:
        """A 1σ [SI] for ``variable``: a quantity, or ``instance.parameter``, the value that parameter has in
        this scenario (the value set, else its declared default; never a drawn value)."""
        reference = REFERENCE.fullmatch(value) if isinstance(value, str) else None
        if reference is None:
            return self.value(value, variable, path)
        source = self.variable(*reference.groups(), "parameter", path)
        if not same_dimension(source.unit, variable.unit) or source.type != "Real":
            raise self.error(path, f"{value} is in {source.unit!r}, but {variable.name} is in {variable.unit!r}")
        instance, name = reference.groups()
        return float(self.parameter_values[instance].get(name, source.start))

    def split(self, key: str, path: tuple) -> tuple[str, str]:
        instance, dot, name = key.partition(".")
        if not dot or not name:
            raise self.error(path, f"{shown(key)} is not 'instance.parameter'")
        return instance, name
