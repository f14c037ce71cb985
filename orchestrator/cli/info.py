"""``ginscal info [MODEL]``: the models, or one model's variables as its declarations say (like ``fmpy info``)."""
from __future__ import annotations

import argparse
import difflib
from pathlib import Path

from ...components import MODELS
from ..scenario.interfaces import POSITIVE, ModelInterface, builtin_interface, fmu_interface, show_value
from .common import CommandError

COLUMNS = ("name", "causality", "type", "unit", "display", "default", "range", "description")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.description = ("List the built-in models, or the variables of one (a built-in model's name or an "
                          "FMU file) with causality, type, SI unit, display unit, default and range.")
    parser.add_argument("model", nargs="?", metavar="MODEL",
                        help=f"one of {', '.join(MODELS)}, or a path to an .fmu")


def interface_of(model: str) -> ModelInterface:
    """The interface of a built-in model or of an FMU file; CommandError (exit 2) for anything else."""
    if model in MODELS:
        return builtin_interface(model)
    if model.endswith(".fmu") or Path(model).is_file():
        try:
            return fmu_interface(model)
        except Exception as error:  # fmpy raises several kinds for a bad file
            raise CommandError(f"{model} is not a usable FMU: {' '.join(str(error).split())}") from None
    hint = difflib.get_close_matches(model, MODELS, 1)
    raise CommandError(f"unknown model {model!r}" + (f" (did you mean {hint[0]!r}?)" if hint else "")
                       + f"; built-in models: {', '.join(MODELS)}")


def range_text(interface: ModelInterface, name: str) -> str:
    """The declared range of ``name`` in its display unit: ``[-90 deg, 90 deg]``, ``> 0 s``, ``>= 0 ft/s``; or ''."""
    low, high = interface.ranges.get(name, (None, None))
    v = interface.by_name[name]
    if low == POSITIVE and high is None:
        return f"> {show_value(0.0, v)}"
    if low is not None and high is not None:
        return f"[{show_value(low, v)}, {show_value(high, v)}]"
    if low is not None:
        return f">= {show_value(low, v)}"
    return "" if high is None else f"<= {show_value(high, v)}"


def rows(interface: ModelInterface) -> list[tuple[str, ...]]:
    """One row per variable, :data:`COLUMNS`; outputs have no default (their start is computed)."""
    return [(v.name, v.causality, v.type, v.unit, v.display_unit or "",
             "" if v.causality == "output" else show_value(v.start, v), range_text(interface, v.name),
             v.description) for v in interface.variables]


def table(lines: list[tuple[str, ...]]) -> str:
    """Left-aligned columns, the last one unpadded."""
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]) - 1)]
    return "\n".join("  ".join([*(cell.ljust(w) for cell, w in zip(line, widths)), line[-1]]).rstrip()
                     for line in lines)


def run(args) -> int:
    """Print the model list, or the model's description and its variable table."""
    if args.model is None:
        print(table([("model", "parameters", "inputs", "outputs", "description")]
                    + [(name, *(str(len(m.of_causality(c))) for c in ("parameter", "input", "output")),
                        m.description) for name, m in MODELS.items()]))
        print("\n`ginscal info MODEL` lists a model's variables.")
        return 0
    interface = interface_of(args.model)
    print(f"{interface.identifier}: {interface.description}")
    if interface.fmu is not None:
        print(f"FMU: {interface.fmu} (GUID {interface.guid})")
    print()
    print(table([COLUMNS, *rows(interface)]))
    return 0
