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

from ...components.physics.sensors import short_name
from ...components.units import DISPLAY_UNITS
from .attitude import actual_attitude_error
from .display import (ANALYSIS_COLOR, DIFFERENCE_COLOR, EULER_ERRORS, FILTER_MODEL, GINS_MODEL, INS_COLORS,
                      NAV_SHORT_NAMES, NAV_VARIABLES, QUATERNION_ERRORS, SENSOR_ERROR_NAMES, SIGMA_COLOR,
                      TRUE_COLOR, TRUE_MODEL, Color, case_color, declared_display_unit, error_display_unit,
                      log_magnitude, part, sensor_display_unit, sigma_tint, to_display, trust_rank)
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

    @property
    def color(self) -> Color:
        return case_color(self.case)


@dataclass(frozen=True)
class Estimator:
    """A sensor-error estimator of the run: a filter (curves) or a post-run analysis (final values)."""

    instance: str
    label: str
    color: Color
    analysis: bool


@dataclass(frozen=True)
class ErrorView:
    """The log-magnitude view of one sensor error: every estimator's log10 |x̂ − x| and log10 σ."""

    sensor: str
    origin: str
    title: str
    unit: str
    range: tuple[float, float] | None = None
    """the y range [log10 of the unit]: from the prior σ (or |x|, if larger) down to the Cramér–Rao bound's
    lowest σ, so that the |x̂ − x| dips where the error crosses zero do not squeeze the plot; None: automatic"""


@dataclass
class RunPlan:
    """Everything the sink logs for one run, derived from the RunInfo alone."""

    platforms: list[Platform]
    filters: list[FilterInfo]
    """the filters, the one to trust first (:func:`~.display.trust_rank`)"""
    series: list[Series]
    site: tuple[float, float] | None  # deg
    tilt_exaggeration: float
    estimators: list[Estimator] = field(default_factory=list)
    """every sensor-error estimator (filters and the batch estimator), the one to trust first"""
    error_views: list[ErrorView] = field(default_factory=list)
    truth: dict[str, float] = field(default_factory=dict)
    """sensor error -> its true value [SI] (the GinsPlatform parameter), where known"""
    bound: dict[str, np.ndarray] = field(default_factory=dict)
    """sensor error -> Cramér–Rao bound σ [SI] at the n_steps + 1 times of the run (with the trusted
    filter's priors), where it can be computed"""
    bound_of: str | None = None
    """the estimator whose priors the bound uses"""

    @property
    def trusted(self) -> Estimator | None:
        """The estimator to trust: the batch estimator where the run has one, else case 3."""
        return self.estimators[0] if self.estimators else None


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
            f"/attitude/{var}", f"{'Schuler tilt' if var == 'tilt' else var} [{unit}]", unit, tuple(p.label for p in shown),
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
            f"/nav_error/{var}", f"δ{NAV_SHORT_NAMES.get(var, var)} [{unit}]", unit,
            ("GINS − true", *(f"{f.label} estimate" for f, _ in ests)),
            (DIFFERENCE_COLOR, *(f.color for f, _ in ests)),
            (3.5,) + (1.0,) * len(ests),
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
    return [Series(path, f"{title} [{unit}]", unit, *_band_style(f.color,
                   sig is not None, reference_name if ref is not None else None), _band(est, sig, scale, ref))]


def _filter_series(f: FilterInfo, pair, info: RunInfo, cols: _Columns) -> list[Series]:
    base = f"/filters/{part(f.instance)}"
    color = f.color
    truth = _truth(info, pair)
    out = []
    for name in SENSOR_ERROR_NAMES:  # the true value is the GinsPlatform parameter of that name
        out += _estimate_series(f, cols, name, f"{base}/sensor/{name}", short_name(name),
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


def _truth(info: RunInfo, pair) -> dict[str, float]:
    """Sensor error -> true value [SI]: the parameters of the GINS (the one of the pair, else the first)."""
    gins = pair[0].instance if pair else next((n for n, m in info.instances.items() if m == GINS_MODEL), None)
    prm = info.parameters.get(gins, {}) if gins else {}
    return {n: float(prm[n]) for n in SENSOR_ERROR_NAMES if n in prm}


def error_view_title(name: str, unit: str) -> str:
    """Title of the log-magnitude view of sensor error ``name``: ``log10 |δb_gx| [deg/h]`` (δ = x̂ − x)."""
    return f"log10 |δ{short_name(name)}| [{unit}]"


def error_path(name: str, instance: str) -> str:
    """Entity of an estimator's log10 |x̂ − x| and log10 σ of sensor error ``name``."""
    return f"/errors/{name}/{part(instance)}"


def log_error_style(e: Estimator, trusted: bool) -> tuple[tuple[str, str], tuple[Color, Color], tuple[float, float]]:
    """Names, colours and widths of [log10 |x̂ − x|, log10 σ] of estimator ``e`` (the trusted one wider)."""
    w = 2.0 if trusted else 1.2
    return ((f"{e.label} |x̂ − x|", f"{e.label} σ"), (e.color, sigma_tint(e.color)), (w, w + 0.8))


def _log_error_series(f: FilterInfo, e: Estimator, trusted: bool, cols: _Columns,
                      truth: dict[str, float]) -> list[Series]:
    """[log10 |x̂ − x|, log10 σ] of each sensor error of filter f, in its display unit (NaN where x̂ = x)."""
    out = []
    for name in SENSOR_ERROR_NAMES:
        est, sig = cols.get(f.instance, f"est_{name}"), cols.get(f.instance, f"sigma_{name}")
        if est is None or sig is None or name not in truth:
            continue
        unit = sensor_display_unit(name)
        scale = DISPLAY_UNITS[unit].factor
        out.append(Series(error_path(name, f.instance), error_view_title(name, unit), unit,
                          *log_error_style(e, trusted),
                          lambda v, est=est, sig=sig, x=truth[name], scale=scale: np.column_stack(
                              [log_magnitude((v[:, est] - x) / scale), log_magnitude(v[:, sig] / scale)])))
    return out


BOUND_TOP_MARGIN, BOUND_BOTTOM_MARGIN = 0.15, 0.3
"""Decades above the prior σ (or |x|) and below the bound's lowest σ in a log-magnitude plot's y range."""


def _bound(info: RunInfo, pair, filters: list[FilterInfo]) -> tuple[dict[str, np.ndarray], str | None]:
    """The Cramér–Rao bound σ(t) of the run's test (docs/design.md §4b), with the priors of the most
    trusted filter: about 1 s for the paper's 5000 steps. Empty when it cannot be computed."""
    from ...components.estimation.calibration_bound import report_for

    gins = pair[0].instance if pair else None
    if gins is None or not filters or info.n_steps < 1:
        return {}, None
    f = filters[0]
    prior = {k.removeprefix("prior_"): float(v) for k, v in info.parameters.get(f.instance, {}).items()
             if k.startswith("prior_")}
    try:
        report = report_for(info.parameters[gins], info.t0, info.t0 + info.n_steps * info.step, info.step,
                            prior).report
    except (ValueError, KeyError, ArithmeticError, np.linalg.LinAlgError):
        return {}, None
    if report.sigma_t.shape[0] != info.n_steps + 1:
        return {}, None
    return {n: report.sigma_t[:, k] for k, n in enumerate(report.names)}, f.label


def _error_range(name: str, unit: str, info: RunInfo, filters: list[FilterInfo], truth: dict[str, float],
                 bound: dict[str, np.ndarray]) -> tuple[float, float] | None:
    """y range [log10 of unit] of the log-magnitude plot of ``name`` (see :attr:`ErrorView.range`)."""
    if name not in bound or not filters:
        return None
    scale = DISPLAY_UNITS[unit].factor
    prior = info.parameters.get(filters[0].instance, {}).get(f"prior_{name}", 0.0)
    top = max(float(prior), abs(truth.get(name, 0.0)))
    low = float(np.nanmin(bound[name]))
    if not (top > 0 and low > 0 and np.isfinite(top) and np.isfinite(low)):
        return None
    return (float(np.log10(low / scale)) - BOUND_BOTTOM_MARGIN, float(np.log10(top / scale)) + BOUND_TOP_MARGIN)


def _estimators(info: RunInfo, filters: list[FilterInfo]) -> list[Estimator]:
    """Filters and post-run analyses that estimate the sensor errors, the one to trust first."""
    found = [(trust_rank(f.instance, f.case, FILTER_MODEL), Estimator(f.instance, f.label, f.color, False))
             for f in filters]
    analyses = getattr(info, "analyses", {}) or {}
    found += [(trust_rank(n, None, m), Estimator(n, n, ANALYSIS_COLOR, True)) for n, m in analyses.items()]
    return [e for _, e in sorted(found, key=lambda x: x[0])]


def plan_run(info: RunInfo, tilt_exaggeration: float = DEFAULT_TILT_EXAGGERATION) -> RunPlan:
    """Decide what a run shows, from its RunInfo (instances, parameters, columns)."""
    cols = _Columns(info)
    platforms = _platforms(info, cols)
    filters = sorted((FilterInfo(n, int(info.parameters.get(n, {})["case"])
                                 if "case" in info.parameters.get(n, {}) else None)
                      for n, m in info.instances.items() if m == FILTER_MODEL),
                     key=lambda f: trust_rank(f.instance, f.case, FILTER_MODEL))
    pair = _pair(platforms)
    truth = _truth(info, pair)
    estimators = _estimators(info, filters)
    series = _attitude_series(platforms) + _nav_error_series(pair, filters, cols)
    for f in filters:
        e = next(e for e in estimators if e.instance == f.instance)
        series += _log_error_series(f, e, e is estimators[0], cols, truth)
    for f in filters:
        series += _filter_series(f, pair, info, cols)
    logged = {s.path.rsplit("/", 2)[1] for s in series if s.path.startswith("/errors/")}
    bound, bound_of = _bound(info, pair, filters) if logged else ({}, None)
    views = [ErrorView(n, f"/errors/{n}", error_view_title(n, sensor_display_unit(n)), sensor_display_unit(n),
                       _error_range(n, sensor_display_unit(n), info, filters, truth, bound))
             for n in SENSOR_ERROR_NAMES if n in logged]
    site = None
    ins = next((p for p in platforms), None)
    if ins is not None:
        prm = info.parameters.get(ins.instance, {})
        if "latitude0" in prm and "longitude0" in prm:
            site = (float(np.degrees(prm["latitude0"])), float(np.degrees(prm["longitude0"])))
    return RunPlan(platforms, filters, series, site, float(tilt_exaggeration), estimators, views, truth,
                   {n: b for n, b in bound.items() if n in logged}, bound_of)
