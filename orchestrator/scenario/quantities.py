"""Unit-bearing values in scenario files: ``-1500 ft/s``, ``0.01 deg/h``, ``5000 s``.

A value is either a number, taken as SI (or dimensionless), or a string
``"<number> [<unit>]"`` (the space is optional: ``600s`` is ``600 s``) whose unit is a key of
:data:`ginscal.components.units.DISPLAY_UNITS`. The unit's SI dimension must
equal the declared unit of the variable it is written to (docs/design.md §2:
SI inside the code).

Conversion is decimal-exact (:func:`ginscal.components.units.si_value`, the
same function that computes the models' defaults): the number as written is multiplied by the
shortest decimal form of the unit's factor and rounded once to the nearest
double, so ``-1500 ft/s`` is exactly ``-457.2`` m/s (a binary product
``-1500 * 0.3048`` would give ``-457.20000000000005``).
"""
from __future__ import annotations

import decimal
import difflib
import math
import re
import reprlib
from decimal import Decimal
from numbers import Integral, Real

from ...components.units import DISPLAY_UNITS, SI_UNITS, SIUnit, si_value

INT32_RANGE = (-2**31, 2**31 - 1)
"""Range of an FMI 2.0 Integer (C ``int``)."""

_CONTEXT = decimal.Context(prec=60)


class QuantityError(ValueError):
    """A value that cannot be used for a variable; the message is one line."""


_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxdict, _SHORT.maxlist, _SHORT.maxtuple = 2, 4, 4, 4
_SHORT.maxstring = _SHORT.maxother = 60


def shown(value) -> str:
    """A bounded, one-line ``repr`` of any value, for error messages.

    Scenario files can hold deeply nested or aliased structures (a YAML
    alias bomb repeats one list exponentially): a plain ``repr`` of such a
    value would not finish.
    """
    return " ".join(_SHORT.repr(value).split())


def dimension_of(unit: str) -> SIUnit | None:
    """The SI dimension of a unit name (SI or display unit), or None if unknown."""
    if unit in SI_UNITS:
        return SI_UNITS[unit]
    if unit in DISPLAY_UNITS:
        return SI_UNITS[DISPLAY_UNITS[unit].si]
    return None


def same_dimension(unit_a: str, unit_b: str) -> bool:
    """True if both units are known and have the same SI dimension."""
    a, b = dimension_of(unit_a), dimension_of(unit_b)
    return a is not None and a == b


def _factor(unit: str) -> Decimal:
    return Decimal(repr(DISPLAY_UNITS[unit].factor))


_DIGITS = r"\d(?:_?\d)*"
_NUMBER = re.compile(rf"""\s*(?P<number>[+-]?(?:
        (?:{_DIGITS}(?:\.(?:{_DIGITS})?)?|\.{_DIGITS})(?:[eE][+-]?{_DIGITS})?  # 600, -1.5, .5, 2.5e-3, 1_000
        |(?i:inf(?:inity)?|s?nan(?:{_DIGITS})?)                                 # refused below: not finite
    ))(?=\s|$|[^\d._+-])(?![eE][+-]?(?:[\d_]|\s|$))""", re.VERBOSE)
"""The number at the start of ``"<number> [<unit>]"`` (Python's decimal syntax).

The unit may follow with or without a space (``600 s``, ``600s``). The
exponent is part of the number whenever it has digits (``1e-3deg`` is
1e-3 deg, never 1 of a unit ``e-3deg``), and the number must end where the
unit (or a space) begins: ``1.5.3 s``, ``5-3 s`` or ``1e s`` (a broken
exponent, not a unit ``e``) is no number.
"""

_MICRO = ("u", "\u00b5", "\u03bc")
"""The spellings of the micro prefix: ``u``, the micro sign µ and the Greek mu μ."""


def _unit_name(unit: str) -> str | None:
    """The key of :data:`DISPLAY_UNITS` that ``unit`` names, or None.

    A micro prefix may be spelled u, µ (U+00B5) or μ (U+03BC) whichever
    spelling the table holds (``µg/sqrt(Hz)`` is ``ug/sqrt(Hz)``, ``ug/√Hz``
    is ``µg/√Hz``).
    """
    if unit in DISPLAY_UNITS:
        return unit
    if unit[:1] in _MICRO:
        for prefix in _MICRO:
            if prefix + unit[1:] in DISPLAY_UNITS:
                return prefix + unit[1:]
    return None


def parse_number_with_unit(text: str) -> tuple[Decimal, str | None]:
    """Split ``"<number> [unit]"`` into the decimal number and the unit's table key (or None).

    The space between number and unit is optional: ``"600s"`` is ``"600 s"``.
    """
    match = _NUMBER.match(text)
    if match is None:
        raise QuantityError(f"{shown(text)} is not '<number> [<unit>]'")
    value = Decimal(match["number"])
    if not value.is_finite():
        raise QuantityError(f"{shown(text)} is not finite")
    unit = text[match.end():].strip() or None
    if unit is not None:
        name = _unit_name(unit)
        if name is None:
            hint = difflib.get_close_matches(unit, DISPLAY_UNITS, 1)
            known = f"did you mean {hint[0]!r}?" if hint else f"known: {', '.join(DISPLAY_UNITS)}"
            raise QuantityError(f"unknown unit {shown(unit)} in {shown(text)} ({known})")
        unit = name
    return value, unit


def parse_quantity(value, unit: str, type: str = "Real", choices: tuple[str, ...] = ()) -> float | int:
    """A scenario value for a variable declared in SI ``unit``, in SI.

    Parameters
    ----------
    value : int, float or str
        A number (SI) or ``"<number> [<display unit>]"`` (space optional). A string holding only a
        number is a number (YAML reads ``1e-3`` as a string).
    unit : str
        The variable's declared SI unit.
    type : "Real" or "Integer"
        Integer variables take integers only (no bool, float or unit).
    choices : str tuple
        For an Integer variable whose values are named (:attr:`~ginscal.components.variables.Variable.choices`):
        the names of 0, 1, …; the value may be one of these names, which stands for its index.

    Raises
    ------
    QuantityError
        Wrong type, non-finite number, unknown unit, a unit of another dimension or an unknown name.
    """
    if type == "Integer":
        if choices and isinstance(value, str):
            if value.strip() not in choices:
                named = ", ".join(f"{name} ({i})" for i, name in enumerate(choices))
                raise QuantityError(f"unknown name {shown(value)}; the choices are {named}")
            return choices.index(value.strip())
        if isinstance(value, bool) or not isinstance(value, Integral):
            raise QuantityError(f"expected an integer, got {shown(value)}")
        if not INT32_RANGE[0] <= value <= INT32_RANGE[1]:
            raise QuantityError(f"{value} is outside the 32-bit integer range")
        return int(value)
    if isinstance(value, bool) or not isinstance(value, (Real, str)):
        raise QuantityError(f"expected a number or '<number> [<unit>]', got {shown(value)}")
    if isinstance(value, Real):
        try:
            result = float(value)
        except OverflowError:  # an integer beyond the double range
            raise QuantityError(f"{shown(value)} overflows") from None
        if not math.isfinite(result):
            raise QuantityError(f"{shown(value)} is not finite")
        return result
    number, given = parse_number_with_unit(value)
    if given is not None and not same_dimension(given, unit):
        raise QuantityError(f"unit {given!r} converts to {DISPLAY_UNITS[given].si!r}, "
                            f"but the variable is in {unit!r}")
    result = float(number) if given is None else si_value(number, given)
    if not math.isfinite(result):
        raise QuantityError(f"{shown(value)} overflows")
    return result


def from_si(value: float, unit: str) -> float:
    """An SI value expressed in ``unit`` (binary division; for display only)."""
    return value / DISPLAY_UNITS[unit].factor


def format_quantity(value: float, unit: str) -> str:
    """``value`` [SI] as ``"<number> <unit>"`` with the fewest digits that round-trip.

    :func:`parse_quantity` of the result gives back exactly ``value``; 17
    significant digits always suffice (relative error 5e-17 < half an ulp).
    """
    if not math.isfinite(value):
        raise QuantityError(f"{value!r} is not finite")
    if value == 0.0:
        return f"{'-' if math.copysign(1.0, value) < 0 else ''}0 {unit}"
    exact = _CONTEXT.divide(Decimal(value), _factor(unit))
    for digits in range(1, 18):
        rounded = decimal.Context(prec=digits).plus(exact)
        text = format(rounded, "f" if -6 <= rounded.adjusted() < 17 else "g")
        if si_value(Decimal(text), unit) == value:
            break
    return f"{text} {unit}"
