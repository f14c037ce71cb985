"""The default blueprints and the text documents of a run's recording.

Each view's content is one subtree (``origin/**``), since Rerun 0.41
blueprints only support a trailing ``/**``. Rerun 0.41's time series views
have no logarithmic axis (``ScalarAxis`` has a range and a zoom lock only), so
magnitudes that span decades are logged as log10 series and plotted linearly.

A plot title must fit its view's title bar: :func:`title_budget` is the number
of characters a view of a given width shows (:data:`TITLE_CHAR_PX`,
:data:`TITLE_CHROME_PX`, measured on the 1280 × 720 screenshot), and
:func:`view_widths` the width of every view of a blueprint in a window of a
given width.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import rerun.blueprint as rrb

from ...components.units import DISPLAY_UNITS
from .display import TIMELINE, declared, declared_display_unit, part, to_display
from .plan import ErrorView, FilterInfo, RunPlan, Series

if TYPE_CHECKING:  # the master's interface; duck-typed at run time
    from ..cosim.sinks import RunInfo


def scenario_markdown(info: RunInfo) -> str:
    """The run's instances and resolved parameters, in display units, as markdown."""
    lines = [f"# {info.scenario_name}, run {info.run_index}", "",
             f"t0 = {info.t0:g} s, step = {info.step:g} s, {info.n_steps} steps", ""]
    for inst, model in info.instances.items():
        lines += [f"## {inst} ({model})", "", "| parameter | value | unit |", "|---|---|---|"]
        for name, value in info.parameters.get(inst, {}).items():
            v = declared(model, name)
            unit = declared_display_unit(model, name, v.unit) if v is not None else ""
            shown = to_display(value, unit) if unit in DISPLAY_UNITS else value
            lines.append(f"| {name} | {float(shown):.6g} | {unit} |")
        lines.append("")
    return "\n".join(lines)


TITLE_CHAR_PX = 7.0
"""Mean width of a title character in the viewer's UI font [logical px] (Rerun 0.41)."""
TITLE_CHROME_PX = 135.0
"""Width of a view's title bar that is not the title [logical px]: the view icon on the left, four buttons
on the right (measured: a 213 px wide plot showed 10 characters of its title)."""
WINDOW_WIDTHS = (1280, 1920)
"""Window widths [logical px] at which every plot title must fit (the screenshots of docs/rerun.md)."""


def title_budget(view_width: float) -> int:
    """How many title characters a view ``view_width`` logical px wide shows."""
    return max(0, int((view_width - TITLE_CHROME_PX) // TITLE_CHAR_PX))


def view_widths(blueprint, window_width: float) -> list[tuple[object, float]]:
    """(view, width [logical px]) of every view of ``blueprint`` (or a container) in a window that wide,
    side panels collapsed: a Horizontal splits its width by its column shares, a Grid by its columns,
    Vertical and Tabs give theirs to every child."""
    out = []

    def walk(item, width):
        if not hasattr(item, "contents") or not isinstance(item.contents, (list, tuple)):
            out.append((item, width))  # a view (its contents are a query, not children)
            return
        kids = list(item.contents)
        kind = type(item).__name__
        if kind == "Horizontal":
            shares = list(item.column_shares or [1.0] * len(kids))
            for k, sh in zip(kids, shares):
                walk(k, width * sh / sum(shares))
        elif kind == "Grid":
            for k in kids:
                walk(k, width / (item.grid_columns or max(1, int(np.ceil(np.sqrt(len(kids)))))))
        else:  # Vertical, Tabs
            for k in kids:
                walk(k, width)

    walk(getattr(blueprint, "root_container", blueprint), float(window_width))
    return out


def legend_markdown(f: FilterInfo) -> str:
    """What the lines of a filter's sensor-error plots are (the grid's spare cell)."""
    return (f"**{f.instance} ({f.label})**\n\n- {_color_name(f.color)}: estimate x̂\n- grey: x̂ ± 1σ\n"
            "- yellow: true value x\n- white diamonds: the batch estimator at the end, ± 1σ\n\n"
            "b_g: gyro bias, m: mass unbalance, b_a: accelerometer bias, K_a: accelerometer scale factor.")


def errors_legend_markdown(plan: RunPlan) -> str:
    """What the log-magnitude plots and the navigation row of the default view show (short: it must fit)."""
    lines = ["**log10 |x̂ − x|, log10 σ** (−2: 0.01 of the unit)", ""]
    for e in plan.estimators:
        mark = " ◆ at the end" if e.analysis else ""
        lines.append(f"- {_color_name(e.color)}{mark}: {e.label}{' (to trust)' if e is plan.trusted else ''}")
    lines.append("- lighter, wider: its σ" + ("; yellow: CRB σ" if plan.bound else ""))
    lines.append("- top row: δ = GINS − true (white)")
    return "\n".join(lines)


_COLOR_NAMES = {(230, 70, 70): "red", (180, 110, 240): "purple", (70, 200, 90): "green",
                (235, 235, 235): "white", (150, 150, 150): "grey"}


def _color_name(color) -> str:
    return _COLOR_NAMES.get(tuple(color), "#" + "".join(f"{c:02x}" for c in color))


def _views(series: list[Series], prefix: str, legend: str = "all") -> list[rrb.TimeSeriesView]:
    """Plots of the series under ``prefix``; ``legend`` "all" or "none" (small grids)."""
    return [rrb.TimeSeriesView(origin=s.path, name=s.title, axis_x=whole_run_axis(), plot_legend=rrb.PlotLegend(
        visible=len(s.names) > 1 and legend == "all")) for s in series if s.path.startswith(prefix)]


def _error_views(views: list[ErrorView]) -> list[rrb.TimeSeriesView]:
    return [rrb.TimeSeriesView(origin=v.origin, name=v.title, axis_x=whole_run_axis(),
                               axis_y=rrb.ScalarAxis(range=v.range) if v.range is not None else None,
                               plot_legend=rrb.PlotLegend(visible=False)) for v in views]


def whole_run_axis() -> rrb.TimeAxis:
    """A time axis showing the whole run, whatever the time cursor."""
    everything = rrb.TimeRangeBoundary.infinite()
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=everything, end=everything))


ERRORS_LEGEND = "/errors/legend"
"""The legend of the log-magnitude plots (TextDocument)."""


def run_blueprint(plan: RunPlan) -> rrb.Blueprint:
    """The default blueprint of a run.

    Top row: the Schuler tilt and GINS − true position and velocity (what drives
    the estimates). Below, tabs; the first (shown) is log10 |x̂ − x| and log10 σ
    of every sensor error for the estimator to trust (the batch estimator where
    the run has it, else case 3) with the filters beside it; then the 3-D
    platforms, map and event log; each filter's estimates ± σ and its
    innovations; the scenario.
    """
    top = _views(plan.series, "/attitude/tilt", legend="none") + _views(plan.series, "/nav_error/", legend="none")
    tabs = []
    if plan.error_views:
        trusted = plan.trusted.label if plan.trusted is not None else "filters"
        tabs.append(rrb.Grid(*_error_views(plan.error_views), rrb.TextDocumentView(origin=ERRORS_LEGEND,
                                                                                  name="legend"),
                             name=f"{trusted} and filters: log10 |error|, σ", grid_columns=4))
    left = [rrb.Spatial3DView(
        origin="/platform3d", name=f"platforms (tilt ×{plan.tilt_exaggeration:g})",
        eye_controls=rrb.EyeControls3D(position=(-4.6, -3.2, -2.6), look_target=(0.0, 0.0, 0.2),
                                       eye_up=(0.0, 0.0, -1.0)),
        line_grid=rrb.LineGrid3D(visible=False)), rrb.TextLogView(origin="/events", name="events")]
    right = _views(plan.series, "/attitude/azimuth")
    if any(p.position for p in plan.platforms):
        right.insert(0, rrb.MapView(origin="/map", name="indicated tracks", zoom=6.0))
    tabs.append(rrb.Horizontal(rrb.Vertical(*left, row_shares=[2.0, 1.0]),
                               *([rrb.Vertical(*right)] if right else []), name="platforms, map, events"))
    for f in plan.filters:
        base = f"/filters/{part(f.instance)}/"
        sensors = _views(plan.series, base + "sensor/", legend="none")
        if sensors:
            tabs.append(rrb.Grid(*sensors, rrb.TextDocumentView(origin=base + "legend", name="legend"),
                                 name=f"{f.label}: estimates ± σ", grid_columns=4))
        rest = _views(plan.series, base + "innovation/") + _views(plan.series, base + "nis") \
            + _views(plan.series, base + "attitude/")
        if rest:
            tabs.append(rrb.Grid(*rest, name=f"{f.label}: innovations, attitude", grid_columns=3))
    tabs.append(rrb.TextDocumentView(origin="/scenario", name="scenario"))
    below = rrb.Tabs(*tabs, active_tab=0)
    body = rrb.Vertical(rrb.Horizontal(*top, column_shares=[1.3] + [1.0] * (len(top) - 1)), below,
                        row_shares=[0.7, 3.0]) if top else below
    return rrb.Blueprint(
        body,
        rrb.TimePanel(timeline=TIMELINE, state="hidden", play_state="following"),  # its height goes to the plots
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False)
