"""How a run is shown: the timeline, entity path parts, display units, colours, symbols.

Units: values are logged in display units (docs/design.md §2): model outputs in
the ``display_unit`` of their :class:`~ginscal.components.variables.Variable`,
sensor-error estimates in the display unit of the matching GinsPlatform
parameter, and error quantities (GINS − true, ``est_d_*``, innovations) in
:data:`ERROR_DISPLAY_UNITS` (arcsec, ft/s), the units the filter declares for
its own outputs. No Rerun import: plain data and functions.
"""
from __future__ import annotations

import numpy as np

from ...components import MODELS
from ...components.units import DISPLAY_UNITS

TIMELINE = "time"
"""The one timeline: simulation time, as durations in seconds."""
GINS_MODEL, TRUE_MODEL, FILTER_MODEL = "GinsPlatform", "TrueModel", "CalibrationFilter"
BATCH_MODEL, BATCH_INSTANCE = "BatchCalibration", "batch"
"""The batch estimator (a post-run analysis): the estimator to trust where a scenario has it."""
TRUSTED_CASE = 3
"""The filter case to trust when there is no batch estimator (case 1 is the least trustworthy)."""
NAV_VARIABLES = ("latitude", "longitude", "v_north", "v_east")
"""The measured navigation outputs (docs/design.md §4): GINS − true is the filter's z."""
NAV_SHORT_NAMES = {"latitude": "lat", "longitude": "lon", "v_north": "v_N", "v_east": "v_E"}
"""Short names of the navigation outputs in plot titles (``δlat [arcsec]``)."""
EULER_ERRORS = ("d_phi", "d_theta", "d_psi")
QUATERNION_ERRORS = ("d_q0", "d_q1", "d_q2", "d_q3")
ERROR_DISPLAY_UNITS = {"rad": "arcsec", "m/s": "ft/s"}
"""Display unit of an error quantity, by SI unit (others are shown in SI)."""
SENSOR_ERROR_NAMES = tuple(
    v.name.removeprefix("est_") for v in MODELS[FILTER_MODEL].of_causality("output")
    if v.name.startswith("est_") and v.name.removeprefix("est_") in MODELS[GINS_MODEL].default_parameters())
"""The GinsPlatform parameters the CalibrationFilter estimates (its ``est_<name>`` outputs), in its order."""

Color = tuple[int, int, int]
INS_COLORS: dict[str, Color] = {GINS_MODEL: (255, 140, 30), TRUE_MODEL: (60, 150, 230)}
CASE_COLORS: dict[int, Color] = {1: (230, 70, 70), 2: (180, 110, 240), 3: (70, 200, 90)}
TRUE_COLOR: Color = (250, 220, 60)
SIGMA_COLOR: Color = (150, 150, 150)
DIFFERENCE_COLOR: Color = (235, 235, 235)
ANALYSIS_COLOR: Color = (235, 235, 235)
"""A post-run analysis (the batch estimator): its values exist at the final time only (points)."""
BOUND_COLOR: Color = TRUE_COLOR
"""The Cramér–Rao bound σ."""


def case_color(case) -> Color:
    """Colour of a filter case: an int k, or an instance name ``case<k>``; grey otherwise."""
    if isinstance(case, str) and case.startswith("case") and case[4:].isdigit():
        case = int(case[4:])
    return CASE_COLORS.get(case, SIGMA_COLOR) if isinstance(case, int) else SIGMA_COLOR


def sigma_tint(color: Color) -> Color:
    """The lighter tint of an estimator's colour for its σ line (half way to white)."""
    return tuple(int(round(c + (255 - c) * 0.55)) for c in color)


def trust_rank(name: str, case: int | None = None, model: str | None = None) -> tuple:
    """Sort key of the estimators, the one to trust first: the batch estimator, then the filters
    from case :data:`TRUSTED_CASE` down (case 1, the least trustworthy, last), then the others by name.

    ``case`` is the filter's case (None: read ``case<k>`` from the name).
    """
    if model == BATCH_MODEL or (model is None and name == BATCH_INSTANCE):
        return (0, 0, name)
    if case is None and name.startswith("case") and name[4:].isdigit():
        case = int(name[4:])
    if case is not None:
        return (1, abs(TRUSTED_CASE - case) + (0 if case <= TRUSTED_CASE else 0.5), name)
    return (2, 0, name)


def log_magnitude(values: np.ndarray) -> np.ndarray:
    """log10 |values|, NaN where a value is 0 or not finite (a gap in the plot, not −inf)."""
    a = np.abs(np.asarray(values, dtype=float))
    out = np.full(a.shape, np.nan)
    ok = np.isfinite(a) & (a > 0)
    out[ok] = np.log10(a[ok])
    return out


def to_display(values_si: np.ndarray, unit: str) -> np.ndarray:
    """Convert SI values to the display ``unit`` (value_display = value_SI / factor)."""
    return np.asarray(values_si, dtype=float) / DISPLAY_UNITS[unit].factor


def declared(model: str, variable: str):
    """The declaration of ``variable`` in built-in ``model``, or None."""
    cls = MODELS.get(model)  # None for a model that is not built in
    return None if cls is None else next((v for v in cls.variables if v.name == variable), None)


def declared_display_unit(model: str, variable: str, si_unit: str) -> str:
    """The ``display_unit`` declared for ``variable`` of ``model``, else ``si_unit``."""
    v = declared(model, variable)
    return (v.display_unit or si_unit) if v is not None else si_unit


def sensor_display_unit(name: str) -> str:
    """Display unit of sensor error ``name`` (that of the GinsPlatform parameter)."""
    return declared_display_unit(GINS_MODEL, name, "1")


def error_display_unit(si_unit: str) -> str:
    """Display unit of an error (difference) quantity of SI unit ``si_unit``."""
    return ERROR_DISPLAY_UNITS.get(si_unit, si_unit)


def part(name: str) -> str:
    """An instance name as one entity path part."""
    import rerun as rr

    return rr.escape_entity_path_part(name)
