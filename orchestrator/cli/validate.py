"""``ginscal validate SCENARIO.yaml [--set PATH=VALUE ...]``: check a scenario file and say what it holds.

Each ``--set`` is echoed with what it set, resolved in SI (``--set parameters.v0_east=-1000 ft/s``:
every instance that declares ``v0_east``, ``-304.8 m/s``), so an override that lands elsewhere than
meant shows before a run.
"""
from __future__ import annotations

import argparse

from .common import CommandError, add_set_argument, load


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = "Validate a scenario file."
    parser.add_argument("scenario", metavar="SCENARIO.yaml")
    add_set_argument(parser)


def _si(value, unit: str) -> str:
    return f"{value!r} {unit}".strip() if unit and unit != "1" else repr(value)


def override_lines(scenario, sets) -> list[str]:
    """One line per ``--set``: the values it set in ``scenario``, in SI."""
    from ..scenario.overrides import parse_set

    s, lines = scenario, []
    times = {"start": s.start, "stop": s.stop, "step": s.step}
    for text in sets:
        path, _ = parse_set(text)
        keys = path.split(".")
        if keys[0] in s.instances and len(keys) == 2:  # INSTANCE.PARAMETER
            keys = ["instances", keys[0], "parameters", keys[1]]
        resolved: list[str] = []
        if keys[0] == "time" and len(keys) == 2 and keys[1] in times:
            resolved = [f"time.{keys[1]} = {_si(times[keys[1]], 's')} ({s.n_steps} steps)"]
        elif keys[0] == "parameters" and len(keys) == 2:
            resolved = [f"{name}.{keys[1]} = {_si(spec.parameters[keys[1]], spec.interface.by_name[keys[1]].unit)}"
                        for name, spec in s.instances.items() if keys[1] in spec.parameters]
        elif keys[:1] == ["instances"] and len(keys) == 4 and keys[1] in s.instances and keys[2] == "parameters":
            spec = s.instances[keys[1]]
            if keys[3] in spec.parameters:
                resolved = [f"{keys[1]}.{keys[3]} = {_si(spec.parameters[keys[3]], spec.interface.by_name[keys[3]].unit)}"]
        elif keys[:2] == ["random", "normal"] and s.random is not None:
            key = tuple(".".join(keys[2:]).split(".", 1))
            resolved = [f"random.normal {key[0]}.{key[1]}: 1-sigma "
                        f"{_si(sigma, s.instances[key[0]].interface.by_name[key[1]].unit)}"
                        for k, sigma in s.random.normal if k == key]
        elif keys[0] == "monte_carlo" and len(keys) == 2 and s.monte_carlo is not None:
            value = {"runs": s.monte_carlo.runs, "record_every": s.monte_carlo.record_every}.get(keys[1])
            resolved = [f"monte_carlo.{keys[1]} = {_si(value, '' if keys[1] == 'runs' else 's')}"]
        elif keys[:2] == ["random", "seed"] and s.random is not None:
            resolved = [f"random.seed = {s.random.seed}"]
        lines.append(f"--set {text}: " + ("; ".join(resolved) if resolved else "applied (as written)"))
    return lines


def run(args) -> int:
    """Load the scenario and print one line on what it holds."""
    from ..scenario import ScenarioError
    from ..scenario.sweep import load_file_scenarios

    s = load(args.scenario, args.set)
    try:
        points = load_file_scenarios(args.scenario, args.set).points
    except ScenarioError as error:  # a sweep point that does not resolve
        raise CommandError(str(error)) from None
    for line in override_lines(s, args.set):
        print(line)
    random = f", {len(s.random.normal) + len(s.random.seeds) + len(s.random.uniform) + len(s.random.fixed)} drawn parameters" if s.random else ""
    print(f"{args.scenario}: valid: {s.name}, {len(s.instances)} instances, "
          f"{len(s.connections)} connections, {s.n_steps} steps of {s.step:g} s{random}"
          + (f", a sweep of {len(points)} points" if points else ""))
    return 0
