"""Units: SI units of the models, display units and their factors.

docs/design.md §2: SI inside the code; user-facing files and FMU display units
may use ft/s, deg, deg/h, deg/h/g, µg, ppm.

Each SI unit is described by its exponents of the FMI base units
(``kg m s A K mol cd rad``) so that the FMU model descriptions can declare
``UnitDefinitions``; each display unit by the factor that converts it to SI
(``value_SI = factor * value_display``).
"""
from __future__ import annotations

import decimal
import math
from decimal import Decimal
from fractions import Fraction
from typing import NamedTuple

FOOT = 0.3048
"""1 ft in m (exact)."""
STANDARD_GRAVITY = 9.80665
"""1 g in m/s² (exact, the conventional value used for g-units)."""
DEG = math.pi / 180.0
"""1 deg in rad."""
DEG_PER_HOUR = DEG / 3600.0
"""1 deg/h in rad/s."""
DEG_PER_ROOT_HOUR = DEG / 60.0
"""1 deg/√h in rad/√s (√(3600 s) = 60 √s): angle random walk."""


class SIUnit(NamedTuple):
    """An SI unit as exponents of the FMI 2.0 base units.

    An exponent is an integer or, for the random-walk units (rad/√s,
    m/s/√s), a half-integer :class:`~fractions.Fraction`; FMI 2.0 and SSP 1.0
    base-unit exponents are integers, so such a unit is declared by name
    only (:func:`base_unit_exponents`).
    """

    m: int | Fraction = 0
    s: int | Fraction = 0
    rad: int | Fraction = 0


SI_UNITS: dict[str, SIUnit] = {
    "1": SIUnit(),
    "m": SIUnit(m=1),
    "s": SIUnit(s=1),
    "rad": SIUnit(rad=1),
    "m/s": SIUnit(m=1, s=-1),
    "m/s2": SIUnit(m=1, s=-2),
    "rad/s": SIUnit(s=-1, rad=1),
    # gyro drift per unit specific force: (rad/s) / (m/s²)
    "rad.s/m": SIUnit(m=-1, s=1, rad=1),
    # process-noise spectral densities
    "m2/s3": SIUnit(m=2, s=-3),
    "rad2/s": SIUnit(s=-1, rad=2),
    "1/s": SIUnit(s=-1),
    # white-noise amplitudes (random walks): angle rad/√s, velocity m/s/√s
    "rad/s0.5": SIUnit(s=Fraction(-1, 2), rad=1),
    "m/s1.5": SIUnit(m=1, s=Fraction(-3, 2)),
}
"""The SI units used by the models, by name."""


class DisplayUnit(NamedTuple):
    """A unit people write, with its SI unit and the factor to SI."""

    si: str
    factor: float


DISPLAY_UNITS: dict[str, DisplayUnit] = {
    # the SI units themselves
    **{name: DisplayUnit(name, 1.0) for name in SI_UNITS},
    "m/s^2": DisplayUnit("m/s2", 1.0),
    "ft": DisplayUnit("m", FOOT),
    "km": DisplayUnit("m", 1000.0),
    "min": DisplayUnit("s", 60.0),
    "h": DisplayUnit("s", 3600.0),
    "deg": DisplayUnit("rad", DEG),
    "arcmin": DisplayUnit("rad", DEG / 60.0),
    "arcsec": DisplayUnit("rad", DEG / 3600.0),
    "ft/s": DisplayUnit("m/s", FOOT),
    "knot": DisplayUnit("m/s", 1852.0 / 3600.0),
    "g": DisplayUnit("m/s2", STANDARD_GRAVITY),
    "mg": DisplayUnit("m/s2", 1e-3 * STANDARD_GRAVITY),
    "ug": DisplayUnit("m/s2", 1e-6 * STANDARD_GRAVITY),
    "µg": DisplayUnit("m/s2", 1e-6 * STANDARD_GRAVITY),
    "ppm": DisplayUnit("1", 1e-6),
    "%": DisplayUnit("1", 1e-2),
    "deg/s": DisplayUnit("rad/s", DEG),
    "deg/h": DisplayUnit("rad/s", DEG_PER_HOUR),
    "deg/h/g": DisplayUnit("rad.s/m", DEG_PER_HOUR / STANDARD_GRAVITY),
    # angle random walk (gyro white noise)
    "rad/sqrt(s)": DisplayUnit("rad/s0.5", 1.0),
    "rad/√s": DisplayUnit("rad/s0.5", 1.0),
    "deg/sqrt(h)": DisplayUnit("rad/s0.5", DEG_PER_ROOT_HOUR),
    "deg/√h": DisplayUnit("rad/s0.5", DEG_PER_ROOT_HOUR),
    # velocity random walk (accelerometer white noise): (m/s²)/√Hz = m/s/√s
    "m/s/sqrt(s)": DisplayUnit("m/s1.5", 1.0),
    "m/s/√s": DisplayUnit("m/s1.5", 1.0),
    "m/s/sqrt(h)": DisplayUnit("m/s1.5", 1.0 / 60.0),
    "ug/sqrt(Hz)": DisplayUnit("m/s1.5", 1e-6 * STANDARD_GRAVITY),
    "µg/√Hz": DisplayUnit("m/s1.5", 1e-6 * STANDARD_GRAVITY),
}
"""Every unit accepted in scenario files and used as an FMU display unit."""


def base_unit_exponents(si: str) -> dict[str, str] | None:
    """The non-zero FMI/SSP ``BaseUnit`` exponents of an SI unit, or None.

    None when the unit is unknown or a power is not an integer (rad/√s): the
    FMI 2.0 and SSP 1.0 schemas type the exponents ``xs:int``, so such a
    unit has no ``BaseUnit`` (FMI 2.0 makes it optional) and is known by its
    name only.
    """
    unit = SI_UNITS.get(si)
    if unit is None or any(Fraction(e).denominator != 1 for e in unit):
        return None
    return {base: str(int(e)) for base, e in unit._asdict().items() if e}


def display_units_of(si: str) -> list[str]:
    """The display units (other than ``si`` itself) whose SI unit is ``si``."""
    return [name for name, d in DISPLAY_UNITS.items() if d.si == si and name != si]


_CONTEXT = decimal.Context(prec=60)


def si_value(number: str | int | Decimal, unit: str) -> float:
    """``number`` written in ``unit`` as the nearest double in SI: value_SI = factor · number (docs/design.md §2).

    Decimal-exact: the number as written times the shortest decimal form of
    the unit's factor, rounded once to the nearest double, so
    ``si_value("-1500", "ft/s")`` is exactly −457.2 m/s (the binary product
    ``-1500 * 0.3048`` is −457.20000000000005). The one conversion of a written
    value: the models' defaults and the scenario files' values go through it.

    Parameters
    ----------
    number : the number as written (a decimal string, an int or a Decimal; not a float).
    unit : a key of :data:`DISPLAY_UNITS`.
    """
    if isinstance(number, float):
        raise TypeError("si_value takes the number as written (str, int or Decimal), not a float")
    return float(_CONTEXT.multiply(Decimal(number), Decimal(repr(DISPLAY_UNITS[unit].factor))))
