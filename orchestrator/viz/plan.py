"""What a run shows: which entity gets which recorded columns, in which unit, with which style.

:func:`plan_run` turns a run's :class:`~ginscal.orchestrator.cosim.sinks.RunInfo`
into a :class:`RunPlan`, plain data that :mod:`.blueprint` lays out and
:mod:`.sink` logs. Every entity path is documented in ``docs/rerun.md``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np
import rerun as rr

from ...components.units import DISPLAY_UNITS
from .attitude import actual_attitude_error
from .display import (CASE_COLORS, DIFFERENCE_COLOR, EULER_ERRORS, FILTER_MODEL, GINS_MODEL, INS_COLORS,
                      NAV_VARIABLES, QUATERNION_ERRORS, SENSOR_ERROR_NAMES, SIGMA_COLOR,
                      TRUE_COLOR, TRUE_MODEL, Color, declared_display_unit, error_display_unit, part,
                      sensor_display_unit, to_display)
from .options import DEFAULT_TILT_EXAGGERATION

if TYPE_CHECKING:  # the master's interface; duck-typed at run time
    from ..cosim.sinks import RunInfo


@dataclass(frozen=True)
class Series:
    """One time-series entity: k lines computed from the recorded values block.

    ``compute`` maps the values block (n, ncols), SI, to (n, k) in ``unit``.
    """

    path: str
    title: str
    unit: str
    names: tuple[str, ...]
    colors: tuple[Color, ...]
    widths: tuple[float, ...]
    compute: Callable[[np.ndarray], np.ndarray] = field(compare=False)

    def style(self) -> rr.SeriesLines:
        """The static SeriesLines styling of this entity."""
        return rr.SeriesLines(colors=list(self.colors), widths=list(self.widths), names=list(self.names))


@dataclass(frozen=True)
class Platform:
    """An INS instance (GinsPlatform or TrueModel) shown in the 3-D and map views."""

    instance: str
    model: str
    label: str
    color: Color
    offset: tuple[float, float, float]
    quaternion: tuple[int, int, int, int] | None  # column indices of q0..q3
    position: tuple[int, int] | None              # column indices of latitude, longitude
    tilt: int | None
    azimuth: int | None


@dataclass(frozen=True)
class FilterInfo:
    instance: str
    case: int | None

    @property
    def label(self) -> str:
        return f"case {self.case}" if self.case is not None else self.instance


@dataclass
class RunPlan:
    """Everything the sink logs for one run, derived from the RunInfo alone."""

    platforms: list[Platform]
    filters: list[FilterInfo]
    series: list[Series]
    site: tuple[float, float] | None  # deg
    tilt_exaggeration: float


def _band(est: int, sigma: int | None, scale: float, reference) -> Callable[[np.ndarray], np.ndarray]:
    """Columns [estimate, estimate + σ, estimate − σ, reference] in display units.

    ``reference`` is a constant (display unit) or a function of the block.
    """
    def compute(v: np.ndarray) -> np.ndarray:
        e = v[:, est] / scale
        cols = [e]
        if sigma is not None:
            s = v[:, sigma] / scale
            cols += [e + s, e - s]
        if reference is not None:
            cols.append(reference(v) if callable(reference) else np.full(len(v), reference))
        return np.column_stack(cols)
    return compute


def _band_style(color: Color, has_sigma: bool, reference_name: str | None):
    names, colors, widths = ["estimate"], [color], [2.0]
    if has_sigma:
        names += ["estimate + 1σ", "estimate − 1σ"]
        colors += [SIGMA_COLOR, SIGMA_COLOR]
        widths += [1.0, 1.0]
    if reference_name:
        names.append(reference_name)
        colors.append(TRUE_COLOR)
        widths.append(1.5)
    return tuple(names), tuple(colors), tuple(widths)


class _Columns:
    """Column lookup of a RunInfo: ``info.columns`` are "instance.variable"."""

    def __init__(self, info: RunInfo):
        self.index = {c: i for i, c in enumerate(info.columns)}
        self.unit = dict(zip(info.columns, info.units))

    def get(self, instance: str, variable: str) -> int | None:
        return self.index.get(f"{instance}.{variable}")

    def all(self, instance: str, variables) -> tuple[int, ...] | None:
        idx = tuple(self.get(instance, v) for v in variables)
        return None if None in idx else idx

    def si(self, instance: str, variable: str) -> str:
        return self.unit[f"{instance}.{variable}"]


def _platforms(info: RunInfo, cols: _Columns) -> list[Platform]:
    ins = [(n, m) for n, m in info.instances.items() if m in (TRUE_MODEL, GINS_MODEL)]
    ins.sort(key=lambda nm: (nm[1] != TRUE_MODEL, nm[0]))  # true model(s) first
    out = []
    for i, (name, model) in enumerate(ins):
        y = 2.6 * (i - (len(ins) - 1) / 2.0)
        pos = cols.all(name, ("latitude", "longitude"))
        out.append(Platform(
            name, model, f"{name} ({'GINS' if model == GINS_MODEL else 'true model'})",
            INS_COLORS[model], (0.0, y, 0.0), cols.all(name, ("q0", "q1", "q2", "q3")), pos,
            cols.get(name, "tilt"), cols.get(name, "azimuth")))
    return out


def _attitude_series(platforms: list[Platform]) -> list[Series]:
    out = []
    for var in ("tilt", "azimuth"):
        shown = [p for p in platforms if getattr(p, var) is not None]
        if not shown:
            continue
        idx = [getattr(p, var) for p in shown]
        unit = declared_display_unit(shown[0].model, var, "rad")
        out.append(Series(
            f"/attitude/{var}", f"{var} [{unit}]", unit, tuple(p.label for p in shown),
            tuple(p.color for p in shown), (2.0,) * len(shown),
            lambda v, idx=idx, unit=unit: to_display(v[:, idx], unit)))
    return out


def _pair(platforms: list[Platform]) -> tuple[Platform, Platform] | None:
    """The (GINS, true model) pair whose difference is the measurement, if unambiguous."""
    gins = [p for p in platforms if p.model == GINS_MODEL]
    true = [p for p in platforms if p.model == TRUE_MODEL]
    return (gins[0], true[0]) if len(gins) == 1 and len(true) == 1 else None


def _nav_error_series(pair, filters: list[FilterInfo], cols: _Columns) -> list[Series]:
    """GINS − true of each measured output, with each filter's estimate of it."""
    if pair is None:
        return []
    g, t = pair[0].instance, pair[1].instance
    out = []
    for var in NAV_VARIABLES:
        gi, ti = cols.get(g, var), cols.get(t, var)
        if gi is None or ti is None:
            continue
        unit = error_display_unit(cols.si(g, var))
        ests = [(f, cols.get(f.instance, f"est_d_{var}")) for f in filters]
        ests = [(f, e) for f, e in ests if e is not None]
        out.append(Series(
            f"/nav_error/{var}", f"δ{var} = GINS − true [{unit}]", unit,
            ("GINS − true", *(f"{f.label} estimate" for f, _ in ests)),
            (DIFFERENCE_COLOR, *(CASE_COLORS.get(f.case, SIGMA_COLOR) for f, _ in ests)),
            (2.0,) + (1.5,) * len(ests),
            lambda v, gi=gi, ti=ti, e=[e for _, e in ests], unit=unit: np.column_stack(
                [to_display(v[:, gi] - v[:, ti], unit), *(to_display(v[:, k], unit) for k in e)])))
    return out


def _filter_unit(f: FilterInfo, variable: str, cols: _Columns) -> str:
    """Declared display unit of a filter output, else that of an error of its SI unit."""
    si = cols.si(f.instance, variable)
    return declared_display_unit(FILTER_MODEL, variable, error_display_unit(si))


def _estimate_series(f: FilterInfo, cols: _Columns, name: str, path: str, title: str, unit: str,
                     reference, reference_name: str) -> list[Series]:
    """The estimate ``est_<name>`` of filter f with ± ``sigma_<name>`` and a reference.

    ``reference(scale)`` gives the reference in display units (a constant, or a
    function of the values block), or None when there is none.
    """
    est = cols.get(f.instance, f"est_{name}")
    if est is None:
        return []
    sig = cols.get(f.instance, f"sigma_{name}")
    scale = DISPLAY_UNITS[unit].factor
    ref = reference(scale)
    return [Series(path, f"{title} [{unit}]", unit, *_band_style(CASE_COLORS.get(f.case, SIGMA_COLOR),
                   sig is not None, reference_name if ref is not None else None), _band(est, sig, scale, ref))]


def _filter_series(f: FilterInfo, pair, info: RunInfo, cols: _Columns) -> list[Series]:
    base = f"/filters/{part(f.instance)}"
    color = CASE_COLORS.get(f.case, SIGMA_COLOR)
    gins = pair[0].instance if pair else next((n for n, m in info.instances.items() if m == GINS_MODEL), None)
    truth = info.parameters.get(gins, {}) if gins else {}
    out = []
    for name in SENSOR_ERROR_NAMES:  # the true value is the GinsPlatform parameter of that name
        out += _estimate_series(f, cols, name, f"{base}/sensor/{name}", name,
                                sensor_display_unit(name),
                                lambda scale, name=name: truth[name] / scale if name in truth else None,
                                "true value")
    for group, variables in (("position", ("latitude", "longitude")), ("velocity", ("v_north", "v_east"))):
        idx = cols.all(f.instance, [f"innovation_{v}" for v in variables])
        if idx is not None:
            unit = _filter_unit(f, f"innovation_{variables[0]}", cols)
            out.append(Series(f"{base}/innovation/{group}", f"innovation, {group} [{unit}]", unit, variables,
                              (color, SIGMA_COLOR), (1.5, 1.5),
                              lambda v, idx=idx, unit=unit: to_display(v[:, list(idx)], unit)))
    nis = cols.get(f.instance, "nis")
    if nis is not None:
        out.append(Series(f"{base}/nis", "NIS [1]", "1", ("NIS",), (color,), (1.5,),
                          lambda v, nis=nis: v[:, [nis]]))
    qg, qt = (pair[0].quaternion, pair[1].quaternion) if pair else (None, None)
    shown = {1: (EULER_ERRORS,), 2: (QUATERNION_ERRORS,), 3: (QUATERNION_ERRORS,)}.get(
        f.case, (EULER_ERRORS, QUATERNION_ERRORS))  # the filter outputs 0 for the other kind
    for names in shown:
        for k, name in enumerate(names):
            if cols.get(f.instance, f"est_{name}") is None:
                continue
            actual = None if qg is None or qt is None else (
                lambda scale, names=names, k=k: lambda v: actual_attitude_error(
                    v[:, list(qg)], v[:, list(qt)], names)[:, k] / scale)
            out += _estimate_series(f, cols, name, f"{base}/attitude/{name}", name,
                                    _filter_unit(f, f"est_{name}", cols),
                                    actual or (lambda scale: None), "GINS vs true")
    return out


def plan_run(info: RunInfo, tilt_exaggeration: float = DEFAULT_TILT_EXAGGERATION) -> RunPlan:
    """Decide what a run shows, from its RunInfo (instances, parameters, columns)."""
    cols = _Columns(info)
    platforms = _platforms(info, cols)
    filters = sorted((FilterInfo(n, int(info.parameters.get(n, {})["case"])
                                 if "case" in info.parameters.get(n, {}) else None)
                      for n, m in info.instances.items() if m == FILTER_MODEL),
                     key=lambda f: (f.case is None, f.case or 0, f.instance))
    pair = _pair(platforms)
    series = _attitude_series(platforms) + _nav_error_series(pair, filters, cols)
    for f in filters:
        series += _filter_series(f, pair, info, cols)
    site = None
    ins = next((p for p in platforms), None)
    if ins is not None:
        prm = info.parameters.get(ins.instance, {})
        if "latitude0" in prm and "longitude0" in prm:
            site = (float(np.degrees(prm["latitude0"])), float(np.degrees(prm["longitude0"])))
    return RunPlan(platforms, filters, series, site, float(tilt_exaggeration))
