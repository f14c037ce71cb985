"""Injection schedules in a scenario: ``injections: [{time: 0 s, v_east: -1500 ft/s}, ...]``.

GinsPlatform and TrueModel declare the injection at t = 0 (``v0_north``,
``v0_east``) and fixed FMI parameter slots ``injection{k}_time``,
``injection{k}_v_north``, ``injection{k}_v_east``, k = 1 … K (docs/design.md §3).
A ``parameters`` mapping (the scenario's or an instance's) may give the
schedule instead as a list under ``injections``; each entry is a mapping
with ``time`` (required), ``v_north`` and ``v_east`` (default 0), values with
units. :func:`expand_injections` maps it onto those parameters before the
values are resolved:

- the first entry at time 0 becomes ``v0_north``/``v0_east`` (0 without one),
- the other entries fill the slots 1, 2, … in the order given; the unused
  slots are set to 0, so the list is the whole schedule.

A schedule of one entry at t = 0 therefore sets exactly what ``v0_north``
and ``v0_east`` set (the run is the same bit for bit). More entries than
slots, or ``injections`` next to the parameters it sets, is refused with
one line.
"""
from __future__ import annotations

import difflib
import re
from typing import Any, Callable

from .interfaces import ModelInterface
from .quantities import QuantityError, parse_quantity, shown

INJECTIONS = "injections"
ENTRY_KEYS = ("time", "v_north", "v_east")
SLOT_TIME = re.compile(r"injection(\d+)_time")


def slot_count(interface: ModelInterface) -> int:
    """K: the number of consecutive slots ``injection1_time`` … ``injectionK_time`` the model declares."""
    declared = {v.name for v in interface.of_causality("parameter")}
    k = 0
    while {f"injection{k + 1}_{name}" for name in ENTRY_KEYS} <= declared:
        k += 1
    return k


def _schedule_parameters(slots: int) -> list[str]:
    return ["v0_north", "v0_east"] + [f"injection{k}_{name}" for k in range(1, slots + 1) for name in ENTRY_KEYS]


def expand_injections(values: dict[str, Any], interfaces: list[ModelInterface], path: tuple,
                      error: Callable[[tuple, str], Exception]) -> tuple[dict[str, Any], dict[str, tuple]]:
    """``values`` (a ``parameters`` mapping) with its ``injections`` list replaced by the parameters it sets.

    Parameters
    ----------
    values : parameter name → value as in the file.
    interfaces : the models ``values`` applies to (those declaring ``v0_east``).
    path : the field path of ``values`` in the file.
    error : builds the one-line error for a field path and a message.

    Returns
    -------
    (values, origins): the expanded mapping (the other entries unchanged, in
    order), and for each parameter set from the schedule the field path of
    the entry value it comes from.
    """
    if INJECTIONS not in values:
        return values, {}
    here = path + (INJECTIONS,)
    schedule = values[INJECTIONS]
    takers = [i for i in interfaces if "v0_east" in i.by_name]
    if not takers:
        raise error(here, "no instance here takes velocity-error injections")
    slots = min(slot_count(i) for i in takers)
    names = _schedule_parameters(slots)
    clash = [n for n in values if n in names or SLOT_TIME.fullmatch(n)]
    if clash:
        raise error(path + (clash[0],), f"{clash[0]} is set by '{INJECTIONS}' too: give one of them")
    if not isinstance(schedule, list):
        raise error(here, f"expected a list of {{time, v_north, v_east}} entries, got {shown(schedule)}")
    at_zero, later = None, []
    for i, entry in enumerate(schedule):
        where = here + (i,)
        if not isinstance(entry, dict):
            raise error(where, f"expected a mapping {{time, v_north, v_east}}, got {shown(entry)}")
        for key in entry:
            if key not in ENTRY_KEYS:
                hint = difflib.get_close_matches(str(key), ENTRY_KEYS, 1)
                raise error(where + (key,), "unknown key" + (f" (did you mean {hint[0]!r}?)" if hint else
                                                              f" (keys: {', '.join(ENTRY_KEYS)})"))
        if "time" not in entry:
            raise error(where + ("time",), "required field missing")
        try:
            time = parse_quantity(entry["time"], "s")
            for key in ENTRY_KEYS[1:]:
                parse_quantity(entry.get(key, 0.0), "m/s")
        except QuantityError as problem:
            bad = next(k for k in ENTRY_KEYS if k in entry and _refused(entry[k], "s" if k == "time" else "m/s"))
            raise error(where + (bad,), str(problem)) from None
        if time == 0.0 and at_zero is None:
            at_zero = i
        else:
            later.append(i)
    if len(later) > slots:
        model = takers[0].identifier
        raise error(here, f"{len(later)} injections after the one at t = 0, but {model} has {slots} slots "
                    f"(injection1 … injection{slots}): at most {slots + 1} entries with one at t = 0")
    expanded: dict[str, Any] = {}
    origins: dict[str, tuple] = {}

    def put(name: str, index: int | None, key: str) -> None:
        entry = schedule[index] if index is not None else {}
        expanded[name] = entry.get(key, 0.0)
        origins[name] = here + (index, key) if index is not None and key in entry else here

    for name, value in values.items():
        if name != INJECTIONS:
            expanded[name] = value
            continue
        put("v0_north", at_zero, "v_north")
        put("v0_east", at_zero, "v_east")
        for k in range(1, slots + 1):
            index = later[k - 1] if k <= len(later) else None
            for key in ENTRY_KEYS:
                put(f"injection{k}_{key}", index, key)
    return expanded, origins


def _refused(value: Any, unit: str) -> bool:
    try:
        parse_quantity(value, unit)
    except QuantityError:
        return True
    return False
