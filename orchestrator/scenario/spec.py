"""The resolved scenario: what a run is made of, every value in SI.

:class:`Scenario` holds the time grid, the :class:`InstanceSpec` of every
instance (its :class:`~.interfaces.ModelInterface` and the parameters the
scenario sets), the :class:`Connection` list, the seeded draws
(:class:`~.draws.RandomSpec`) and the ``monte_carlo`` defaults.
:mod:`.load` builds one from a file; everything downstream reads it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .draws import RandomSpec, draw_parameters
from .interfaces import ModelInterface

GRID_TOLERANCE = 1e-9
"""(stop − start)/step must be an integer within this relative tolerance."""


class ScenarioError(ValueError):
    """An invalid scenario; the message is one line naming file and field."""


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

    @property
    def is_analysis(self) -> bool:
        """A post-run analysis: not stepped by the master, not an FMU (docs/design.md §4a)."""
        return self.interface.is_analysis


@dataclass(frozen=True)
class MonteCarloSpec:
    """The ``monte_carlo`` section: number of runs, record interval [s] (None: the default)."""

    runs: int
    record_every: float | None = None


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
    monte_carlo : the batch defaults of ``ginscal mc``, or None.
    warnings : one line each (``FILE: FIELD.PATH: ...``): what is allowed but
        probably unintended (an FMU input left unconnected).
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
    warnings: tuple[str, ...] = ()
    monte_carlo: MonteCarloSpec | None = None

    def with_time(self, start: float | None = None, stop: float | None = None,
                  step: float | None = None) -> "Scenario":
        """A copy on another time grid [s] (e.g. shortened for a test)."""
        start = self.start if start is None else float(start)
        stop = self.stop if stop is None else float(stop)
        step = self.step if step is None else float(step)
        return dataclasses.replace(self, start=start, stop=stop, step=step,
                                   n_steps=time_grid(start, stop, step))

    def cosim_only(self) -> "Scenario":
        """A copy without its analysis instances and their connections (what FMI hosts can run)."""
        analyses = {n for n, spec in self.instances.items() if spec.is_analysis}
        return dataclasses.replace(
            self, instances={n: spec for n, spec in self.instances.items() if n not in analyses},
            connections=tuple(c for c in self.connections if c.target not in analyses and c.source not in analyses))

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
