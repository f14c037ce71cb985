"""What a run shows in Rerun: entity layout, display units and the default blueprint.

Pure functions and plain data: :func:`plan_run` turns a run's
:class:`~ginscal.orchestrator.cosim.sinks.RunInfo` into a :class:`RunPlan` (which
entity gets which recorded columns, in which display unit, with which
styling), and :func:`run_blueprint` lays the plan out as the default
blueprint. :mod:`ginscal.orchestrator.viz.sink` does the logging. Every
entity path is documented in ``docs/rerun.md``; each view's content is one
subtree (``origin/**``), since Rerun 0.41 blueprints only support a trailing
``/**``.

Units: values are logged in display units (DESIGN.md §2): model outputs in
the ``display_unit`` of their :class:`~ginscal.components.variables.Variable`,
sensor-error estimates in the display unit of the matching GinsPlatform
parameter (deg/h, deg/h/g, ug, ppm), and error quantities (GINS − true,
``est_d_*``, innovations) in :data:`ERROR_DISPLAY_UNITS` (arcsec, ft/s), the
units the filter declares for its own outputs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ginscal.components import MODELS
from ginscal.components.sensors import SENSOR_ERROR_NAMES
from ginscal.components.transform import dcm_from_quat, euler_from_small_dcm, quat_product
from ginscal.components.units import DISPLAY_UNITS

if TYPE_CHECKING:  # the master's interface; duck-typed at run time
    from ginscal.orchestrator.cosim.sinks import RunInfo

TIMELINE = "time"
"""The one timeline: simulation time, as durations in seconds."""
GINS_MODEL, TRUE_MODEL, FILTER_MODEL = "GinsPlatform", "TrueModel", "CalibrationFilter"
NAV_VARIABLES = ("latitude", "longitude", "v_north", "v_east")
"""The measured navigation outputs (DESIGN.md §4): GINS − true is the filter's z."""
EULER_ERRORS = ("d_phi", "d_theta", "d_psi")
QUATERNION_ERRORS = ("d_q0", "d_q1", "d_q2", "d_q3")
ERROR_DISPLAY_UNITS = {"rad": "arcsec", "m/s": "ft/s"}
"""Display unit of an error quantity, by SI unit (others are shown in SI)."""
SENSOR_SYMBOLS = dict(zip(SENSOR_ERROR_NAMES, ("w_dx", "w_dy", "w_dz", "m_ix", "m_sx", "m_iy", "m_sy",
                                                "B_x", "B_y", "K_x", "K_y")))
"""The paper's symbol of each sensor error (DESIGN.md §3), used as plot title."""
DEFAULT_TILT_EXAGGERATION = 10.0
"""The 3-D view multiplies the platform tilt (~3.3 deg in the paper's test) by this."""

Color = tuple[int, int, int]
INS_COLORS: dict[str, Color] = {GINS_MODEL: (255, 140, 30), TRUE_MODEL: (60, 150, 230)}
CASE_COLORS: dict[int, Color] = {1: (230, 70, 70), 2: (180, 110, 240), 3: (70, 200, 90)}
TRUE_COLOR: Color = (250, 220, 60)
SIGMA_COLOR: Color = (150, 150, 150)
DIFFERENCE_COLOR: Color = (235, 235, 235)


def to_display(values_si: np.ndarray, unit: str) -> np.ndarray:
    """Convert SI values to the display ``unit`` (value_display = value_SI / factor)."""
    return np.asarray(values_si, dtype=float) / DISPLAY_UNITS[unit].factor


def _declared(model: str, variable: str):
    cls = MODELS.get(model)
    return next((v for v in getattr(cls, "variables", ()) if v.name == variable), None)


def declared_display_unit(model: str, variable: str, si_unit: str) -> str:
    """The ``display_unit`` declared for ``variable`` of ``model``, else ``si_unit``."""
    v = _declared(model, variable)
    return (v.display_unit or si_unit) if v is not None else si_unit


def sensor_display_unit(name: str) -> str:
    """Display unit of sensor error ``name`` (that of the GinsPlatform parameter)."""
    return declared_display_unit(GINS_MODEL, name, "1")


def error_display_unit(si_unit: str) -> str:
    """Display unit of an error (difference) quantity of SI unit ``si_unit``."""
    return ERROR_DISPLAY_UNITS.get(si_unit, si_unit)


def exaggerate_tilt(q: np.ndarray, factor: float) -> np.ndarray:
    """Multiply the tilt of platform attitudes by ``factor``, keeping their azimuth twist.

    Swing-twist decomposition about the platform z axis: q = s ⊗ w with the
    twist w = [q0, 0, 0, q3]/|·| (a rotation about platform z) and the swing
    s = q ⊗ w* (a rotation about a horizontal axis of n by exactly the tilt
    angle, since w leaves z fixed). The swing angle is scaled by ``factor``.

    Parameters
    ----------
    q : (n, 4) attitudes q_p^n, scalar first (DESIGN.md §2).
    factor : tilt multiplier (1 returns q).

    Returns
    -------
    (n, 4) attitudes, scalar first, whose tilt is ``factor`` times that of q.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    w, z = q[:, 0], q[:, 3]
    norm = np.hypot(w, z)
    safe = norm > 0.0  # a 180-degree tilt has no defined twist: use none
    tw = np.where(safe, w / np.where(safe, norm, 1.0), 1.0)
    tz = np.where(safe, z / np.where(safe, norm, 1.0), 0.0)
    zero = np.zeros_like(tw)
    s0, s1, s2, _ = quat_product(q.T, np.array([tw, zero, zero, -tz]))
    sin_half = np.hypot(s1, s2)
    half = np.arctan2(sin_half, s0) * factor
    has_axis = sin_half > 0.0
    ax = np.where(has_axis, s1 / np.where(has_axis, sin_half, 1.0), 1.0)
    ay = np.where(has_axis, s2 / np.where(has_axis, sin_half, 1.0), 0.0)
    swing = np.array([np.cos(half), np.sin(half) * ax, np.sin(half) * ay, zero])
    return np.asarray(quat_product(swing, np.array([tw, zero, zero, tz]))).T


def xyzw(q: np.ndarray) -> np.ndarray:
    """Scalar-first (n, 4) quaternions in Rerun's x, y, z, w order."""
    return np.asarray(q)[:, [1, 2, 3, 0]]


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


def part(name: str) -> str:
    """An instance name as one entity path part."""
    return rr.escape_entity_path_part(name)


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


def actual_attitude_error(qg: np.ndarray, qt: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """The true attitude error GINS vs true model, (n, len(names)) SI.

    ``d_phi/d_theta/d_psi``: ε from C(q_G) C(q_T)ᵀ = I + [ε×] (DESIGN.md §4,
    case 1); ``d_q0..3``: δq = q_G − q_T (cases 2 and 3).

    Parameters
    ----------
    qg, qt : (n, 4) quaternions q_p^n of the GINS and of the true model.
    """
    if names == EULER_ERRORS:
        cg, ct = dcm_from_quat(qg.T), dcm_from_quat(qt.T)  # (3, 3, n)
        # C_G C_Tᵀ, summed element by element so that every row is computed alike
        dc = np.array([[sum(cg[i, j] * ct[k, j] for j in range(3)) for k in range(3)] for i in range(3)])
        return np.asarray(euler_from_small_dcm(dc)).T
    return qg - qt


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
        out += _estimate_series(f, cols, name, f"{base}/sensor/{name}", SENSOR_SYMBOLS[name],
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


def scenario_markdown(info: RunInfo) -> str:
    """The run's instances and resolved parameters, in display units, as markdown."""
    lines = [f"# {info.scenario_name}, run {info.run_index}", "",
             f"t0 = {info.t0:g} s, step = {info.step:g} s, {info.n_steps} steps", ""]
    for inst, model in info.instances.items():
        lines += [f"## {inst} ({model})", "", "| parameter | value | unit |", "|---|---|---|"]
        for name, value in info.parameters.get(inst, {}).items():
            v = _declared(model, name)
            unit = declared_display_unit(model, name, v.unit) if v is not None else ""
            shown = to_display(value, unit) if unit in DISPLAY_UNITS else value
            lines.append(f"| {name} | {float(shown):.6g} | {unit} |")
        lines.append("")
    return "\n".join(lines)


def legend_markdown(f: FilterInfo) -> str:
    """What the lines of a filter's sensor-error plots are (the grid's spare cell)."""
    color = {1: "red", 2: "purple", 3: "green"}.get(f.case, "grey")
    return (f"**{f.instance} ({f.label})**\n\n- {color}: estimate x̂\n- grey: x̂ ± 1σ\n"
            "- yellow: true value x\n\nw_d gyro bias, m mass unbalance, B accel. bias, K scale factor")


def _views(series: list[Series], prefix: str, legend: str = "all") -> list[rrb.TimeSeriesView]:
    """Plots of the series under ``prefix``; ``legend`` "all" or "none" (small grids)."""
    return [rrb.TimeSeriesView(origin=s.path, name=s.title, axis_x=whole_run_axis(), plot_legend=rrb.PlotLegend(
        visible=len(s.names) > 1 and legend == "all")) for s in series if s.path.startswith(prefix)]


def whole_run_axis() -> rrb.TimeAxis:
    """A time axis showing the whole run, whatever the time cursor."""
    everything = rrb.TimeRangeBoundary.infinite()
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=everything, end=everything))


def run_blueprint(plan: RunPlan) -> rrb.Blueprint:
    """The default blueprint of a run: 3-D, map and log on the left, plots in tabs."""
    left = [rrb.Spatial3DView(
        origin="/platform3d", name=f"platforms (tilt ×{plan.tilt_exaggeration:g})",
        eye_controls=rrb.EyeControls3D(position=(-4.6, -3.2, -2.6), look_target=(0.0, 0.0, 0.2),
                                       eye_up=(0.0, 0.0, -1.0)),
        line_grid=rrb.LineGrid3D(visible=False))]
    if any(p.position for p in plan.platforms):
        left.append(rrb.MapView(origin="/map", name="indicated tracks", zoom=6.0))
    left.append(rrb.TextLogView(origin="/events", name="events"))
    tabs = [rrb.Grid(*_views(plan.series, "/attitude/"), *_views(plan.series, "/nav_error/"),
                     name="navigation", grid_columns=2)]
    active = 0
    for f in plan.filters:
        base = f"/filters/{part(f.instance)}/"
        sensors = _views(plan.series, base + "sensor/", legend="none")
        if sensors:
            if active == 0:
                active = len(tabs)
            tabs.append(rrb.Grid(*sensors, rrb.TextDocumentView(origin=base + "legend", name="legend"),
                                 name=f"{f.label}: sensor errors", grid_columns=4))
        rest = _views(plan.series, base + "innovation/") + _views(plan.series, base + "nis") \
            + _views(plan.series, base + "attitude/")
        if rest:
            tabs.append(rrb.Grid(*rest, name=f"{f.label}: innovations, attitude", grid_columns=3))
    tabs.append(rrb.TextDocumentView(origin="/scenario", name="scenario"))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*left, row_shares=[3.0] * (len(left) - 1) + [1.4]),
                       rrb.Tabs(*tabs, active_tab=active), column_shares=[1.0, 2.0]),
        rrb.TimePanel(timeline=TIMELINE, state="collapsed", play_state="following"),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False)
