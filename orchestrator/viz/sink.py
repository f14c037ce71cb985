"""The master's Rerun sink: one recording per run, streamed as the run goes.

:class:`RerunSink` implements the master's ``Sink`` protocol
(:mod:`ginscal.orchestrator.cosim.sinks`): ``start(info)`` opens one Rerun
recording with the default blueprint of :mod:`.blueprint`,
``block(time, values)`` forwards rows with ``send_columns`` (coalesced to at
most one send per ``flush_interval`` of wall time, default 1 s, and at most
MAX_DUTY of the time between sends, so a live viewer fills in every second at
little cost), ``event`` logs a ``TextLog`` line,
``finish(status)`` flushes and closes. Outputs: :mod:`.options`, :mod:`.stream`;
data goes to Rerun through :mod:`.arrow`.
"""
from __future__ import annotations

import time as _time
from typing import TYPE_CHECKING, Callable

import numpy as np
import rerun as rr

from . import attitude, display
from .arrow import log_row, scalar_column, send_columns, time_column
from .blueprint import ERRORS_LEGEND, errors_legend_markdown, legend_markdown, run_blueprint, scenario_markdown
from .display import TIMELINE
from .options import RerunOptions
from .plan import RunPlan, error_path, log_error_style, plan_run
from .stream import announce_on_stderr, close_recording, open_recording, serve_forever

if TYPE_CHECKING:  # the master's interface; duck-typed at run time
    from ..cosim.sinks import RunInfo

MAX_DUTY = 0.05
"""At most this fraction of wall time goes into sends between two of them (the rest waits)."""
MAX_TRACK_POINTS = 500
"""The map track is thinned to at most this many points (≥ 100 per Schuler period for runs up
to 7 h); each logged row holds the whole track so far."""
TRACK_EVERY = 50
"""The map track (the whole track so far) is logged every this many rows, and at each send's last."""
NED_ORIGIN = (-2.6, 0.0, 0.0)
"""Where the 3-D view's north, east and down arrows start: south of the platforms [view units]."""
NED_LENGTH = 1.2
NED_COLORS = [(230, 70, 70), (70, 200, 90), (60, 150, 230)]
"""north, east, down: the colours Rerun gives x, y, z."""
ANALYSIS_COLOR = display.ANALYSIS_COLOR
"""Colour of a post-run analysis's estimate (the batch estimator) in the filters' views."""
_LEVELS = {"info": rr.TextLogLevel.INFO, "warning": rr.TextLogLevel.WARN, "error": rr.TextLogLevel.ERROR}


class RerunSink:
    """The master's Sink that shows a run in Rerun (see the module docstring)."""

    def __init__(self, options: RerunOptions, announce: Callable[[str], None] = announce_on_stderr):
        self.options = options.validate()
        self.announce = announce
        self.rec: rr.RecordingStream | None = None
        self.plan: RunPlan | None = None
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._tracks: dict[str, np.ndarray] = {}
        self._next_send = 0.0
        self._last_time: float | None = None

    # -- Sink protocol -------------------------------------------------------------
    def start(self, info: RunInfo) -> None:
        """Open the recording for this run and log what does not change."""
        self.close()  # a sink reused for another run starts a new recording
        self.plan = plan_run(info, self.options.tilt_exaggeration)
        self.rec = open_recording(self.options, f"{info.scenario_name} run {info.run_index}",
                                  run_blueprint(self.plan), self.announce)
        self._pending, self._tracks = [], {p.instance: np.empty((0, 2)) for p in self.plan.platforms}
        self._last_time = None
        self._log_static(info)  # the master reports the start itself (Sink.event)
        injection = _injection_text(info)
        if injection:
            self.event(info.t0, "info", injection)
        self._next_send = _time.perf_counter() + self.options.flush_interval

    def block(self, time: np.ndarray, values: np.ndarray) -> None:
        """Take new rows (time (n,) s, values (n, ncols) SI); send when the interval is up."""
        self._pending.append((np.asarray(time, dtype=float), np.asarray(values, dtype=float)))
        if _time.perf_counter() >= self._next_send:
            self._send()

    def event(self, time: float, level: str, message: str) -> None:
        """One line of the event log at simulation time ``time`` [s]."""
        if self.rec is None:
            return
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(round(float(time) * 1e9)), "ns"))
        log_row(self.rec, "/events", rr.TextLog(message, level=_LEVELS.get(level, rr.TextLogLevel.INFO)))

    def analysis(self, time: float, columns: tuple[str, ...], units: tuple[str, ...], final: np.ndarray) -> None:
        """A post-run analysis's outputs at the end ``time`` [s]: its sensor-error estimates ± σ,
        as points in every filter's sensor-error view (``/filters/<f>/sensor/<name>/<analysis>``), and
        its log10 |x̂ − x| and log10 σ in the log-magnitude view (``/errors/<name>/<analysis>``)."""
        if self.rec is None or self.plan is None:
            return
        values = dict(zip(columns, np.asarray(final, dtype=float).tolist()))
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(round(float(time) * 1e9)), "ns"))
        for column, est in values.items():
            instance, _, variable = column.partition(".")
            name = variable.removeprefix("est_")
            sigma = values.get(f"{instance}.sigma_{name}")
            if not variable.startswith("est_") or sigma is None or name not in display.SENSOR_ERROR_NAMES:
                continue
            unit = display.sensor_display_unit(name)
            e, s = display.to_display(est, unit), display.to_display(sigma, unit)
            if name in self.plan.truth:
                mine = next((x for x in self.plan.estimators if x.instance == instance), None)
                if mine is None:  # an analysis the run's info did not announce
                    mine = plan_estimator(instance)
                names, colors, _ = log_error_style(mine, mine is self.plan.trusted)
                path = error_path(name, instance)
                log_row(self.rec, path, rr.SeriesPoints(colors=list(colors), markers=["diamond", "circle"],
                                                        marker_sizes=[6.0, 4.0], names=list(names)), static=True)
                x = display.to_display(self.plan.truth[name], unit)
                log_row(self.rec, path, rr.Scalars(display.log_magnitude(np.array([e - x, s]))))
            for f in self.plan.filters:
                path = f"/filters/{display.part(f.instance)}/sensor/{name}/{display.part(instance)}"
                log_row(self.rec, path, rr.SeriesPoints(
                    colors=[ANALYSIS_COLOR, display.SIGMA_COLOR, display.SIGMA_COLOR],
                    markers=["diamond", "down", "up"], marker_sizes=[6.0, 4.0, 4.0],
                    names=[f"{instance} estimate", f"{instance} + 1σ", f"{instance} − 1σ"]), static=True)
                log_row(self.rec, path, rr.Scalars([e, e + s, e - s]))

    def finish(self, status: str) -> None:
        """Send what is left, log the end and close (unless serving; see :meth:`serve_forever`)."""
        if self.rec is None:
            return
        self._send()
        end = self._last_time if self._last_time is not None else 0.0
        self.event(end, "info" if status == "ok" else "error", f"end: {status}")
        close_recording(self.rec, keep_serving=self.options.serve)
        if not self.options.serve:
            self.rec = None

    # -- helpers -------------------------------------------------------------------
    def serve_forever(self) -> None:
        """Keep the gRPC and web servers of ``--rerun-serve`` up until Ctrl-C (for the CLI)."""
        if self.rec is not None and self.options.serve:
            serve_forever(self.rec, self.announce)
            self.rec = None

    def close(self) -> None:
        """Close the recording now (stops serving)."""
        if self.rec is not None:
            self.rec.disconnect()
            self.rec = None

    def _log_static(self, info: RunInfo) -> None:
        rec, plan = self.rec, self.plan
        log_row(rec, "/scenario", rr.TextDocument(scenario_markdown(info), media_type="text/markdown"),
                static=True)
        log_row(rec, "/platform3d", rr.ViewCoordinates.FRD, static=True)  # x north, y east, z down (NED)
        log_row(rec, "/platform3d/ned", rr.Arrows3D(
            origins=[NED_ORIGIN] * 3, vectors=np.eye(3) * NED_LENGTH, colors=NED_COLORS,
            labels=["north", "east", "down"], show_labels=True, radii=0.03), static=True)
        for p in plan.platforms:
            base = f"/platform3d/{display.part(p.instance)}"
            log_row(rec, base, rr.Transform3D(translation=p.offset), static=True)
            log_row(rec, f"{base}/gravity", rr.Arrows3D(vectors=[[0.0, 0.0, 1.8]], colors=[(120, 220, 255)],
                                                       labels=["g"], radii=0.04), static=True)
            log_row(rec, f"{base}/body", rr.Boxes3D(half_sizes=[[1.0, 1.0, 0.12]], colors=[p.color],
                                                   fill_mode="solid"), static=True)
            log_row(rec, f"{base}/body", rr.TransformAxes3D(1.5), static=True)
            log_row(rec, f"{base}/label", rr.Points3D.from_fields(positions=[[0.0, 0.0, -0.9]], radii=0.02,
                                                                 colors=[p.color], show_labels=True), static=True)
            if p.position:
                name = display.part(p.instance)
                log_row(rec, f"/map/{name}/position", rr.GeoPoints.from_fields(
                    radii=rr.Radius.ui_points(6.0), colors=[p.color]), static=True)
                log_row(rec, f"/map/{name}/track", rr.GeoLineStrings.from_fields(
                    radii=rr.Radius.ui_points(2.0), colors=[p.color]), static=True)
        if plan.site is not None:
            log_row(rec, "/map/site", rr.GeoPoints(lat_lon=[plan.site], radii=rr.Radius.ui_points(8.0),
                                                  colors=[(255, 255, 255)]), static=True)
        for s in plan.series:
            log_row(rec, s.path, s.style(), static=True)
        for f in plan.filters:
            log_row(rec, f"/filters/{display.part(f.instance)}/legend", rr.TextDocument(
                legend_markdown(f), media_type="text/markdown"), static=True)
        if plan.bound:  # known before the run: the whole curve at once
            index = [time_column(info.t0 + info.step * np.arange(info.n_steps + 1))]
            for name, sigma in plan.bound.items():
                path = f"/errors/{name}/crb"
                log_row(rec, path, rr.SeriesLines(colors=[display.BOUND_COLOR], widths=[1.0],
                                                  names=[f"CRB σ ({plan.bound_of} priors)"]), static=True)
                send_columns(rec, path, index, [scalar_column(display.log_magnitude(
                    display.to_display(sigma, display.sensor_display_unit(name))))])
        if plan.error_views:
            log_row(rec, ERRORS_LEGEND, rr.TextDocument(errors_legend_markdown(plan), media_type="text/markdown"),
                    static=True)

    def _send(self) -> None:
        """Forward the pending rows to Rerun: one send_columns per entity.

        The next send waits ``flush_interval``, or longer if this one took more
        than MAX_DUTY of that: a send costs about the same whatever its rows,
        so the sink's share of the run's time stays small on any machine.
        """
        started = _time.perf_counter()
        try:
            self._send_pending()
        finally:
            took = _time.perf_counter() - started
            self._next_send = started + took + max(self.options.flush_interval, took / MAX_DUTY)

    def _send_pending(self) -> None:
        if not self._pending or self.rec is None:
            return
        t = np.concatenate([b[0] for b in self._pending])
        v = np.concatenate([b[1] for b in self._pending])
        self._pending = []
        self._last_time = float(t[-1])
        rec, plan = self.rec, self.plan
        index = [time_column(t)]
        for s in plan.series:
            send_columns(rec, s.path, index, [scalar_column(s.compute(v))])
        for p in plan.platforms:
            name = display.part(p.instance)
            if p.quaternion:
                q = attitude.exaggerate_tilt(v[:, list(p.quaternion)], plan.tilt_exaggeration)
                send_columns(rec, f"/platform3d/{name}/body", index,
                             rr.Transform3D.columns(quaternion=attitude.xyzw(q)))
            if p.tilt is not None:
                send_columns(rec, f"/platform3d/{name}/label", index, rr.Points3D.columns(
                    labels=[f"{p.instance}: tilt {a:.3f}°" for a in np.degrees(v[:, p.tilt])]))
            if p.position:
                lat_lon = np.degrees(v[:, list(p.position)])
                send_columns(rec, f"/map/{name}/position", index, rr.GeoPoints.columns(positions=lat_lon))
                first = len(self._tracks[p.instance])  # the run's row index of this send's first row
                track = self._tracks[p.instance] = np.concatenate([self._tracks[p.instance], lat_lon])
                ends = _track_rows(first, len(track))
                send_columns(rec, f"/map/{name}/track", [time_column(t[ends - first])], rr.GeoLineStrings.columns(
                    line_strings=[_thin(track[:e + 1]) for e in ends]))


def plan_estimator(instance: str):
    """The Estimator of a post-run analysis the run's info did not list."""
    from .plan import Estimator
    return Estimator(instance, instance, display.ANALYSIS_COLOR, True)


def _track_rows(first: int, stop: int) -> np.ndarray:
    """Rows first..stop-1 of a run at which the track is logged: every TRACK_EVERY-th and the last."""
    rows = np.arange(-(-first // TRACK_EVERY) * TRACK_EVERY, stop, TRACK_EVERY)
    return rows if rows.size and rows[-1] == stop - 1 else np.append(rows, stop - 1)


def _thin(track: np.ndarray) -> np.ndarray:
    """Every k-th point of a (n, 2) track, with its last point, at most MAX_TRACK_POINTS."""
    stride = -(-len(track) // MAX_TRACK_POINTS)
    if stride <= 1:
        return track
    return np.vstack([track[::stride], track[-1:]])


def _injection_text(info: RunInfo) -> str | None:
    """'injection: ...' for the velocity error injected into each INS at t0, if any."""
    parts = []
    for inst, model in info.instances.items():
        prm = info.parameters.get(inst, {})
        if model in (display.GINS_MODEL, display.TRUE_MODEL) and ("v0_north" in prm or "v0_east" in prm):
            vn, ve = (display.to_display(prm.get(k, 0.0), "ft/s") for k in ("v0_north", "v0_east"))
            parts.append(f"{inst}: δV_N = {vn:g} ft/s, δV_E = {ve:g} ft/s")
    return "injection at t0: " + "; ".join(parts) if parts else None
