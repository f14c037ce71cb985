"""Rerun recording of a Monte Carlo batch: every run's estimation error, RMS and mean σ.

One recording per batch (docs/design.md §6). For each filter case and estimated
parameter, the view ``/mc/<case>/<parameter>`` shows

- ``/mc/<case>/<parameter>/run-XXXXX``: x̂ − x of run XXXXX over time (thin grey
  lines; the first ``max_runs`` runs added);
- ``/mc/<case>/<parameter>/rms``: the Monte Carlo RMS of x̂ − x over time;
- ``/mc/<case>/<parameter>/mean_sigma``: ± the mean filter σ over time,
- ``/mc/<case>/legend``: what the lines are (the grid's spare cell),

all in the parameter's display unit (deg/h, deg/h/g, µg, ppm for the sensor
errors). Magnitudes on log axes (Rerun 0.41's plots have none: log10 series),
the blueprint's first tab, one plot per parameter with every case:

- ``/mc_log/<parameter>/<case>``: log10 of the RMS of x̂ − x and of the mean σ;
- ``/mc_log/<parameter>/crb``: log10 of the Cramér–Rao bound σ (when given to :meth:`McRecorder.finish`);
- ``/mc_log/legend``: what the lines are.

A post-run analysis (the batch estimator), whose values exist at the
final time only, is shown as points there. ``<case>`` is ``case<k>`` for an integer case k, else the key given.

Usage (the Monte Carlo driver)::

    rec = McRecorder(RerunOptions(save=Path("mc.rrd")), max_runs=20)
    for result in results:          # in any order
        rec.add_run(result.run_index, time, errors, sigmas)
    rec.finish(rms, mean_sigma, bound=crb)  # or finish() to use the runs added, without a bound

``errors[case][parameter]`` and ``sigmas[case][parameter]`` are (n,) arrays
in SI on the ``time`` grid (n,) [s]; ``rms``, ``mean_sigma`` and ``bound`` likewise.
"""
from __future__ import annotations

from typing import Callable, Mapping

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ...components.physics.sensors import short_name
from . import display
from .arrow import log_row, scalar_column, send_columns, time_column
from .blueprint import whole_run_axis
from .options import RerunOptions
from .stream import announce_on_stderr, close_recording, open_recording, serve_forever

Curves = Mapping[object, Mapping[str, np.ndarray]]
"""case -> parameter -> (n,) values [SI]."""

RUN_COLOR = (140, 140, 140)
RMS_COLOR = (255, 140, 30)
SIGMA_COLOR = (60, 150, 230)
LOG_ROOT = "/mc_log"
"""The log-magnitude plots: ``/mc_log/<parameter>/<case>``, ``/mc_log/<parameter>/crb``."""


def case_part(case) -> str:
    """The entity path part of a filter case: ``case<k>`` for an integer k."""
    if isinstance(case, (int, np.integer)) and not isinstance(case, bool):
        return f"case{int(case)}"
    return display.part(str(case))


def parameter_unit(parameter: str) -> str:
    """Display unit of the estimation error of ``parameter`` (that of the filter's ``est_``)."""
    return display.declared_display_unit(display.FILTER_MODEL, f"est_{parameter}", "1")


def _hex(color) -> str:
    return "#" + "".join(f"{c:02x}" for c in color)


def mc_legend_markdown(case, max_runs: int) -> str:
    """What the lines of a case's Monte Carlo plots are (the grid's spare cell)."""
    return (f"**{case_part(case)}: estimation error x̂ − x**\n\n"
            f"- grey ({_hex(RUN_COLOR)}): one run each (the first {max_runs})\n"
            f"- orange ({_hex(RMS_COLOR)}): Monte Carlo RMS over all runs\n"
            f"- blue ({_hex(SIGMA_COLOR)}): ± mean filter σ\n\n"
            "Plot titles are the GinsPlatform parameter names, in their display units.")


def trusted_first(cases) -> list:
    """The cases, the one to trust first (the batch estimator, then case 3, ..., case 1 last)."""
    return sorted(cases, key=lambda c: display.trust_rank(case_part(c)))


def case_color(case) -> tuple[int, int, int]:
    """Colour of a case in the log-magnitude plots (that of the run's views)."""
    name = case_part(case)
    return display.ANALYSIS_COLOR if display.trust_rank(name)[0] == 0 else display.case_color(name)


def log_title(parameter: str) -> str:
    """``log10 RMS δb_gx [deg/h]``: the title of a parameter's log-magnitude plot."""
    return f"log10 RMS δ{short_name(parameter)} [{parameter_unit(parameter)}]"


def parameters_of(curves: Curves) -> list[str]:
    """Every parameter of any case, in first-seen order."""
    return list(dict.fromkeys(p for per in curves.values() for p in per))


def mc_log_legend_markdown(curves: Curves) -> str:
    """What the lines of the log-magnitude plots are."""
    names = {(230, 70, 70): "red", (180, 110, 240): "purple", (70, 200, 90): "green", (235, 235, 235): "white"}
    lines = ["**log10 RMS of x̂ − x, log10 mean σ** (−2: 0.01 of the unit)", ""]
    for i, case in enumerate(trusted_first(curves)):
        mark = " ◆ at the end" if display.trust_rank(case_part(case))[0] == 0 else ""
        lines.append(f"- {names.get(case_color(case), _hex(case_color(case)))}{mark}: {case_part(case)}"
                     f"{' (to trust)' if i == 0 else ''}")
    lines.append("- lighter, wider: its mean σ (≈ RMS: σ is honest)")
    lines.append("- yellow: Cramér–Rao bound σ")
    return "\n".join(lines)


def mc_blueprint(curves: Curves) -> rrb.Blueprint:
    """First tab: log10 RMS, mean σ and bound of every parameter, every case in each plot;
    then one tab per case, one plot per parameter (its runs, RMS and ± mean σ)."""
    logs = [rrb.TimeSeriesView(origin=f"{LOG_ROOT}/{p}", name=log_title(p), axis_x=whole_run_axis(),
                               plot_legend=rrb.PlotLegend(visible=False)) for p in parameters_of(curves)]
    tabs = [rrb.Grid(*logs, rrb.TextDocumentView(origin=f"{LOG_ROOT}/legend", name="legend"),
                     name="all cases: log10 RMS, σ, bound", grid_columns=4)]
    for case in trusted_first(curves):
        per = curves[case]
        plots = [rrb.TimeSeriesView(origin=f"/mc/{case_part(case)}/{p}",
                                    name=f"δ{short_name(p)} [{parameter_unit(p)}]",
                                    axis_x=whole_run_axis(),
                                    plot_legend=rrb.PlotLegend(visible=False)) for p in per]
        legend = rrb.TextDocumentView(origin=f"/mc/{case_part(case)}/legend", name="legend")
        tabs.append(rrb.Grid(*plots, legend, name=case_part(case), grid_columns=4))
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0),
                         rrb.TimePanel(timeline=display.TIMELINE, state="hidden", play_state="following"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"))


class McRecorder:
    """Streams a Monte Carlo batch to Rerun (see the module docstring).

    Parameters
    ----------
    options : where the recording goes (file, viewer, server).
    max_runs : how many runs get their own line (the first added); all runs
        count in the RMS and mean σ that :meth:`finish` computes when not given them.
    name : recording name.
    """

    def __init__(self, options: RerunOptions, max_runs: int = 20, name: str = "Monte Carlo",
                 announce: Callable[[str], None] = announce_on_stderr):
        self.options = options.validate()
        self.max_runs = int(max_runs)
        self.name = name
        self.announce = announce
        self.rec: rr.RecordingStream | None = None
        self.lined = 0
        self.count = 0
        self._time: np.ndarray | None = None
        self._sq: dict = {}
        self._sigma: dict = {}

    def _open(self, curves: Curves) -> None:
        if self.rec is None:
            self.rec = open_recording(self.options, self.name, mc_blueprint(curves), self.announce)
            log_row(self.rec, f"{LOG_ROOT}/legend", rr.TextDocument(mc_log_legend_markdown(curves),
                                                                   media_type="text/markdown"), static=True)
            for case, per in curves.items():
                log_row(self.rec, f"/mc/{case_part(case)}/legend", rr.TextDocument(
                    mc_legend_markdown(case, self.max_runs), media_type="text/markdown"), static=True)
                for p in per:
                    base = f"/mc/{case_part(case)}/{p}"
                    log_row(self.rec, f"{base}/rms", rr.SeriesLines(colors=[RMS_COLOR], widths=[2.5],
                                                                    names=["RMS"]), static=True)
                    log_row(self.rec, f"{base}/mean_sigma", rr.SeriesLines(
                        colors=[SIGMA_COLOR] * 2, widths=[2.0] * 2,
                        names=["+ mean σ", "− mean σ"]), static=True)

    def add_run(self, run_index: int, time: np.ndarray, errors: Curves, sigmas: Curves | None = None) -> bool:
        """Add one run: x̂ − x (and the filter σ) of every case and parameter, (n,) SI.

        Returns whether the run got its own lines (the first ``max_runs`` do).
        """
        time = np.asarray(time, dtype=float)
        if self._time is None:
            self._time = time
        elif time.shape != self._time.shape or not np.array_equal(time, self._time):
            raise ValueError(f"run {run_index}: time grid differs from the first run's "
                             f"({time.size} vs {self._time.size} points)")
        self._open(errors)
        self.count += 1
        for case, per in errors.items():
            for p, e in per.items():
                e = np.asarray(e, dtype=float)
                self._sq[case, p] = self._sq.get((case, p), 0.0) + e * e
                if sigmas is not None and p in sigmas.get(case, {}):
                    self._sigma[case, p] = self._sigma.get((case, p), 0.0) + np.asarray(sigmas[case][p], float)
        if self.lined >= self.max_runs:
            return False
        self.lined += 1
        index = [time_column(time)]
        for case, per in errors.items():
            for p, e in per.items():
                path = f"/mc/{case_part(case)}/{p}/run-{int(run_index):05d}"
                log_row(self.rec, path, rr.SeriesLines(colors=[RUN_COLOR], widths=[0.8],
                                                        names=[f"run {run_index}"]), static=True)
                self._points_if_sparse(path, e, [RUN_COLOR])
                send_columns(self.rec, path, index, [scalar_column(display.to_display(e, parameter_unit(p)))])
        return True

    def finish(self, rms: Curves | None = None, mean_sigma: Curves | None = None,
               time: np.ndarray | None = None, bound: Curves | None = None) -> None:
        """Log the RMS and mean σ curves (computed over the runs added when not given), their log10
        and that of the Cramér–Rao bound σ ``bound`` (case -> parameter -> (n,) SI, optional), and close."""
        time = self._time if time is None else np.asarray(time, dtype=float)
        if time is None:
            raise ValueError("McRecorder.finish needs the time grid when no run was added")
        if rms is None:
            rms = self._nested({k: np.sqrt(v / self.count) for k, v in self._sq.items()})
        if mean_sigma is None:
            mean_sigma = self._nested({k: v / self.count for k, v in self._sigma.items()})
        self._open(rms or mean_sigma)
        index = [time_column(time)]
        for case, per in rms.items():
            for p, r in per.items():
                self._points_if_sparse(f"/mc/{case_part(case)}/{p}/rms", r, [RMS_COLOR])
                send_columns(self.rec, f"/mc/{case_part(case)}/{p}/rms", index,
                             [scalar_column(display.to_display(r, parameter_unit(p)))])
        for case, per in mean_sigma.items():
            for p, s in per.items():
                s = display.to_display(s, parameter_unit(p))
                self._points_if_sparse(f"/mc/{case_part(case)}/{p}/mean_sigma", s, [SIGMA_COLOR] * 2)
                send_columns(self.rec, f"/mc/{case_part(case)}/{p}/mean_sigma", index,
                             [scalar_column(np.column_stack([s, -s]))])
        self._log_magnitudes(index, rms, mean_sigma, bound or {})
        close_recording(self.rec, keep_serving=self.options.serve)

    def _log_magnitudes(self, index, rms: Curves, mean_sigma: Curves, bound: Curves) -> None:
        """``/mc_log/<p>/<case>`` = [log10 RMS, log10 mean σ], ``/mc_log/<p>/crb`` = log10 CRB σ (display units)."""
        cases = trusted_first(dict.fromkeys([*rms, *mean_sigma]))
        for case in cases:
            color = case_color(case)
            for p in dict.fromkeys([*rms.get(case, {}), *mean_sigma.get(case, {})]):
                unit = parameter_unit(p)
                r, s = rms.get(case, {}).get(p), mean_sigma.get(case, {}).get(p)
                size = len(r if r is not None else s)
                cols = [display.log_magnitude(display.to_display(x, unit)) if x is not None else np.full(size, np.nan)
                        for x in (r, s)]
                path = f"{LOG_ROOT}/{p}/{case_part(case)}"
                label = case_part(case)
                log_row(self.rec, path, rr.SeriesLines(colors=[color, display.sigma_tint(color)], widths=[2.0, 2.8],
                                                        names=[f"{label} RMS", f"{label} mean σ"]), static=True)
                self._points_if_sparse(path, cols[0], [color, display.sigma_tint(color)])
                send_columns(self.rec, path, index, [scalar_column(np.column_stack(cols))])
        done = set()
        for case in trusted_first(bound):  # one bound per parameter: that of the most trusted case given
            for p, b in bound[case].items():
                if p in done:
                    continue
                done.add(p)
                path = f"{LOG_ROOT}/{p}/crb"  # after the cases: drawn on top
                log_row(self.rec, path, rr.SeriesLines(colors=[display.BOUND_COLOR], widths=[1.0],
                                                        names=[f"CRB σ ({case_part(case)})"]), static=True)
                send_columns(self.rec, path, index, [scalar_column(
                    display.log_magnitude(display.to_display(np.asarray(b, float), parameter_unit(p))))])

    def serve_forever(self) -> None:
        """Keep the servers of ``--rerun-serve`` up until Ctrl-C."""
        if self.rec is not None and self.options.serve:
            serve_forever(self.rec, self.announce)

    def _points_if_sparse(self, path: str, values: np.ndarray, colors: list) -> None:
        """A post-run analysis's series (finite at the final time only) is shown as points, not lines."""
        if np.count_nonzero(np.isfinite(values)) <= 2:
            log_row(self.rec, path, rr.SeriesPoints(colors=colors, markers=["diamond"] * len(colors),
                                                    marker_sizes=[5.0] * len(colors)), static=True)

    @staticmethod
    def _nested(flat: dict) -> dict:
        out: dict = {}
        for (case, p), v in flat.items():
            out.setdefault(case, {})[p] = v
        return out
