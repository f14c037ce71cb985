"""``scenario.resolved.yaml``: the scenario of a run with every parameter in SI.

Loadable as a scenario: running it repeats the run. Each parameter of every
instance is written as ``"<repr> <SI unit>"`` (an int for Integer
parameters), which reads back exactly; the drawn values are marked.
"""
from __future__ import annotations

import json

from .recording import Recording


def _yaml_string(text: str) -> str:
    return json.dumps(text, ensure_ascii=False)  # a JSON string is a YAML double-quoted scalar


def _yaml_value(value: float | int, unit: str) -> str:
    """A parameter value that reads back exactly: an int, or "<repr> <SI unit>"."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    return _yaml_string(repr(float(value)) if unit == "1" else f"{float(value)!r} {unit}")


def resolved_yaml(result: Recording) -> str:
    """The text of ``scenario.resolved.yaml`` for a run."""
    s = result.scenario
    lines = [
        "# Resolved scenario: every parameter of every instance in SI, with the values",
        f"# drawn for run {result.run_index} marked; running this file repeats the run.",
        f"# source: {s.source}; backend: {result.backend}; run index: {result.run_index}",
    ]
    if s.random is not None:
        lines.append(f"# random: seed {s.random.seed}, run generator "
                     f"SeedSequence({s.random.seed}, spawn_key=({result.run_index},))")
    lines += [f"name: {_yaml_string(s.name)}", f"description: {_yaml_string(s.description)}",
              "time:"]
    lines += [f"  {key}: {_yaml_value(getattr(s, key), 's')}" for key in ("start", "stop", "step")]
    lines.append("instances:")
    for name, spec in s.instances.items():
        iface = spec.interface
        kind = (f"fmu: {_yaml_string(str(iface.fmu))}" if iface.fmu is not None
                else f"model: {_yaml_string(iface.identifier)}")
        lines += [f"  {name}:", f"    {kind}", "    parameters:"]
        for parameter in iface.of_causality("parameter"):
            value = result.parameters[name][parameter.name]
            line = f"      {parameter.name}: {_yaml_value(value, parameter.unit)}"
            if (name, parameter.name) in result.drawn:
                unit = "" if parameter.unit == "1" else f" {parameter.unit}"
                how = s.random.describe((name, parameter.name)) if s.random is not None else "seed"
                line += "  # drawn" + (f" {how}" if how in ("seed", "fixed") else f", {how}{unit}")
            lines.append(line)
    lines.append("connections:" + ("" if s.connections else " []"))
    lines += [f"  - {_yaml_string(str(c))}" for c in s.connections]
    return "\n".join(lines) + "\n"
