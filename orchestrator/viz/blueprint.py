"""The default blueprints and the text documents of a run's recording.

Each view's content is one subtree (``origin/**``), since Rerun 0.41
blueprints only support a trailing ``/**``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import rerun.blueprint as rrb

from ...components.units import DISPLAY_UNITS
from .display import TIMELINE, declared, declared_display_unit, part, to_display
from .plan import FilterInfo, RunPlan, Series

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


def legend_markdown(f: FilterInfo) -> str:
    """What the lines of a filter's sensor-error plots are (the grid's spare cell)."""
    color = {1: "red", 2: "purple", 3: "green"}.get(f.case, "grey")
    return (f"**{f.instance} ({f.label})**\n\n- {color}: estimate x̂\n- grey: x̂ ± 1σ\n"
            "- yellow: true value x\n\nPlot titles are the GinsPlatform parameter names, in their display units.")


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
