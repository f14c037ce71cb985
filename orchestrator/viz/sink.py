"""Rerun streaming of a run: save to .rrd, spawn a viewer, connect to one, or serve.

:class:`RerunSink` implements the master's ``Sink`` protocol
(:mod:`ginscal.orchestrator.cosim.sinks`): ``start(info)`` opens one Rerun
recording with the default blueprint of :mod:`~ginscal.orchestrator.viz.views`,
``block(time, values)`` forwards rows with ``send_columns`` (coalesced to at
most one send per ``flush_interval`` of wall time, default 1 s, and at most
MAX_DUTY of the time between sends, so a live viewer fills in every second at
little cost), ``event`` logs a ``TextLog`` line,
``finish(status)`` flushes and closes. Any combination of outputs works at
once (Rerun's ``set_sinks`` with ``FileSink``/``GrpcSink``/``GrpcServerSink``).
All data goes through :func:`send_columns` and :func:`log_row`, which hand
Rerun arrays in Arrow's memory rather than over numpy's (see :class:`_PoolCopy`).

For the CLI: :func:`add_rerun_arguments` and :func:`sinks_from_args`.
Nothing here needs a display except ``spawn``, which fails at once without one.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import time as _time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable
from urllib.parse import quote

import numpy as np
import pyarrow as pa
import rerun as rr

from ginscal.orchestrator.viz import views as views

if TYPE_CHECKING:  # the master's interface; duck-typed at run time
    from ginscal.orchestrator.cosim.sinks import RunInfo

APPLICATION_ID = "ginscal"
TIMELINE = views.TIMELINE
MAX_DUTY = 0.05
"""At most this fraction of wall time goes into sends between two of them (the rest waits)."""
MAX_TRACK_POINTS = 500
"""The map track is thinned to at most this many points (≥ 100 per Schuler period for runs up
to 7 h); each logged row holds the whole track so far."""
TRACK_EVERY = 50
"""The map track (the whole track so far) is logged every this many rows, and at each send's last."""
_LEVELS = {"info": rr.TextLogLevel.INFO, "warning": rr.TextLogLevel.WARN, "error": rr.TextLogLevel.ERROR}


class _ArrowBatch:
    """A ready-made arrow array as a ``ComponentBatchLike`` (the interface ``ComponentColumn`` reads)."""

    def __init__(self, descriptor, array: pa.Array):
        self.descriptor, self.array = descriptor, array

    def component_descriptor(self):
        return self.descriptor

    def as_arrow_array(self) -> pa.Array:
        return self.array


def scalar_column(values: np.ndarray) -> rr.ComponentColumn:
    """``Scalars:scalars`` of (n,) or (n, k) float64 values, k scalars per row, for send_columns.

    Same column as ``rr.Scalars.columns(scalars=values)``, built directly from
    the numpy buffer (about half the cost per call, which is what bounds the
    sink's overhead).
    """
    v = np.asarray(values, dtype=np.float64)
    k = 1 if v.ndim == 1 else v.shape[1]
    d = rr.Scalars.descriptor_scalars()
    return rr.ComponentColumn(d, _ArrowBatch(d, pa.array(np.ascontiguousarray(v).reshape(-1))),
                              offsets=np.arange(0, v.size + 1, k, dtype=np.int32))


class _PoolCopy:
    """A time or component column whose arrow array is copied into Arrow's memory pool.

    A zero-copy array over numpy memory holds a Python reference; Rerun's
    writer thread releases it after encoding, which needs the GIL, so every
    release stalls the simulation thread (measured with the direct backend:
    +32 % wall time without the copy, +4 % with it; docs/performance.md). A
    copy owned by Arrow releases without Python.
    The copy is made once, so one time column can index many entities.
    """

    def __init__(self, column):
        self.column, self._array = column, None

    def __getattr__(self, name):  # timeline_name, component_descriptor, ...
        return getattr(self.column, name)

    def as_arrow_array(self) -> pa.Array | None:
        if self._array is None:
            array = self.column.as_arrow_array()
            self._array = None if array is None else pa.concat_arrays([array])
        return self._array


def _pooled(column):
    return column if isinstance(column, _PoolCopy) else _PoolCopy(column)


def send_columns(rec: rr.RecordingStream, path: str, indexes, columns) -> None:
    """``rec.send_columns(path, indexes, columns)`` with every array in Arrow-owned memory.

    Use this rather than ``rec.send_columns`` for data built from numpy
    arrays (see :class:`_PoolCopy`); the data sent is the same.
    """
    rec.send_columns(path, indexes=[_pooled(i) for i in indexes], columns=[_pooled(c) for c in columns])


def log_row(rec: rr.RecordingStream, path: str, archetype, static: bool = False) -> None:
    """``rec.log(path, archetype, static=static)`` with every array in Arrow-owned memory.

    Rerun builds most arrays from numpy, so a plain ``rec.log`` has the cost
    that :class:`_PoolCopy` removes; the data logged is the same.
    """
    rec.log(path, [_PoolCopy(b) for b in archetype.as_component_batches()], static=static)


def time_column(seconds: np.ndarray) -> _PoolCopy:
    """The ``time`` timeline as durations, rounded to the nearest ns (not truncated).

    Already in Arrow's memory (:class:`_PoolCopy`), copied once however many
    entities it indexes.
    """
    ns = np.round(np.asarray(seconds, dtype=np.float64) * 1e9).astype(np.int64)
    return _PoolCopy(rr.TimeColumn(TIMELINE, duration=ns.astype("timedelta64[ns]")))


class RerunOptionError(ValueError):
    """A Rerun option that cannot work (one line naming what is wrong)."""


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def has_display() -> bool:
    """Whether a local viewer window can open ($DISPLAY or $WAYLAND_DISPLAY set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@dataclass(frozen=True)
class RerunOptions:
    """Where a recording goes; several outputs at once are allowed.

    Attributes
    ----------
    save : write the recording to this ``.rrd`` file.
    spawn : start a native viewer (needs a display) on ``spawn_port`` and stream to it.
    connect : stream to a running viewer or server, e.g. ``rerun+http://127.0.0.1:9876/proxy``.
    serve : host a gRPC server on 127.0.0.1:``grpc_port`` and a web viewer on ``web_port``.
    tilt_exaggeration : factor on the platform tilt in the 3-D view (1 = true scale).
    flush_interval : wall-time seconds between sends to Rerun (0 sends every block); a
        live viewer updates this often, and each send has a fixed cost per entity.
    """

    save: Path | None = None
    spawn: bool = False
    connect: str | None = None
    serve: bool = False
    spawn_port: int = 9876
    grpc_port: int = 9876
    web_port: int = 9090
    tilt_exaggeration: float = views.DEFAULT_TILT_EXAGGERATION
    flush_interval: float = 1.0

    @property
    def enabled(self) -> bool:
        return bool(self.save or self.spawn or self.connect or self.serve)

    def validate(self) -> "RerunOptions":
        """Check every option now, so that a bad one fails before the run starts."""
        if self.save is not None:
            check_rrd_path(str(self.save))
        if self.connect is not None:
            check_grpc_url(self.connect)
        if self.spawn and not has_display():
            raise RerunOptionError(
                "--rerun-spawn needs a display, and neither $DISPLAY nor $WAYLAND_DISPLAY is set; "
                "use --rerun-save PATH.rrd, --rerun-serve or --rerun-connect URL instead")
        if self.serve and self.spawn and self.grpc_port == self.spawn_port:
            raise RerunOptionError(f"--rerun-serve and --rerun-spawn both want port {self.grpc_port}")
        if not self.tilt_exaggeration > 0.0:
            raise RerunOptionError(f"tilt exaggeration must be > 0, got {self.tilt_exaggeration}")
        return self


def check_rrd_path(path: str) -> Path:
    """A writable ``.rrd`` path, or RerunOptionError."""
    p = Path(path)
    if p.suffix != ".rrd":
        raise RerunOptionError(f"Rerun recording file must end in .rrd, got {path!r}")
    if not p.parent.resolve().is_dir():
        raise RerunOptionError(f"folder of the Rerun recording does not exist: {p.parent}")
    return p


def check_grpc_url(url: str) -> str:
    """A Rerun gRPC URL (``rerun[+http|+https]://host:port/proxy``), or RerunOptionError."""
    if not url.startswith(("rerun://", "rerun+http://", "rerun+https://")) or not url.endswith("/proxy"):
        raise RerunOptionError(
            f"Rerun viewer URL must look like rerun+http://127.0.0.1:9876/proxy, got {url!r}")
    return url


def _rerun_executable() -> str | None:
    """The ``rerun`` CLI of this environment (the venv's bin need not be on PATH)."""
    local = Path(sys.executable).with_name("rerun")
    return str(local) if local.exists() else shutil.which("rerun")


_WEB_VIEWERS: set[int] = set()  # web viewer ports already served by this process


def open_recording(options: RerunOptions, name: str, blueprint,
                   announce: Callable[[str], None] = _stderr) -> rr.RecordingStream:
    """A new recording streaming to every output of ``options``, with ``blueprint`` as default.

    Raises RerunOptionError for an option that cannot work (checked before
    anything starts).
    """
    options.validate()
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4(), send_properties=True)
    rec.set_log_time_enabled(False)  # the one timeline is simulation time
    rec.set_log_tick_enabled(False)
    sinks = []
    if options.save is not None:
        sinks.append(rr.FileSink(str(options.save)))
    urls = set()
    if options.connect is not None:
        urls.add(options.connect)
    if options.spawn:
        rr.spawn(port=options.spawn_port, connect=False, recording=rec,
                 executable_path=_rerun_executable())
        urls.add(f"rerun+http://127.0.0.1:{options.spawn_port}/proxy")
    sinks += [rr.GrpcSink(u) for u in sorted(urls)]
    server = None
    if options.serve:
        server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=options.grpc_port)
        sinks.append(server)
    rec.set_sinks(*sinks, default_blueprint=blueprint)
    rec.send_recording_name(name)
    if server is not None:
        grpc_url = f"rerun+http://127.0.0.1:{options.grpc_port}/proxy"
        if options.web_port not in _WEB_VIEWERS:
            rr.serve_web_viewer(web_port=options.web_port, open_browser=False, connect_to=grpc_url)
            _WEB_VIEWERS.add(options.web_port)
        announce(f"Rerun: web viewer at http://127.0.0.1:{options.web_port}/?url={quote(grpc_url, safe='')}"
                 f" ; native viewer: rerun {grpc_url}")
    return rec


def close_recording(rec: rr.RecordingStream, keep_serving: bool) -> None:
    """Flush everything sent so far; close files and connections unless still serving."""
    rec.flush()
    if not keep_serving:
        rec.disconnect()


def serve_forever(rec: rr.RecordingStream, announce: Callable[[str], None] = _stderr) -> None:
    """Block until Ctrl-C so that late viewers can still connect, then close ``rec``."""
    announce("Rerun: serving the recording; press Ctrl-C to stop")
    try:
        while True:
            _time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        rec.disconnect()


class RerunSink:
    """The master's Sink that shows a run in Rerun (see the module docstring)."""

    def __init__(self, options: RerunOptions, announce: Callable[[str], None] = _stderr):
        self.options = options.validate()
        self.announce = announce
        self.rec: rr.RecordingStream | None = None
        self.plan: views.RunPlan | None = None
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._tracks: dict[str, np.ndarray] = {}
        self._next_send = 0.0
        self._last_time: float | None = None

    # -- Sink protocol -------------------------------------------------------------
    def start(self, info: RunInfo) -> None:
        """Open the recording for this run and log what does not change."""
        self.close()  # a sink reused for another run starts a new recording
        self.plan = views.plan_run(info, self.options.tilt_exaggeration)
        self.rec = open_recording(self.options, f"{info.scenario_name} run {info.run_index}",
                                  views.run_blueprint(self.plan), self.announce)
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
        log_row(rec, "/scenario", rr.TextDocument(views.scenario_markdown(info), media_type="text/markdown"),
                static=True)
        log_row(rec, "/platform3d", rr.ViewCoordinates.FRD, static=True)  # x north, y east, z down (NED)
        for p in plan.platforms:
            base = f"/platform3d/{views.part(p.instance)}"
            log_row(rec, base, rr.Transform3D(translation=p.offset), static=True)
            log_row(rec, f"{base}/gravity", rr.Arrows3D(vectors=[[0.0, 0.0, 1.8]], colors=[(120, 220, 255)],
                                                       labels=["g"], radii=0.04), static=True)
            log_row(rec, f"{base}/body", rr.Boxes3D(half_sizes=[[1.0, 1.0, 0.12]], colors=[p.color],
                                                   fill_mode="solid"), static=True)
            log_row(rec, f"{base}/body", rr.TransformAxes3D(1.5), static=True)
            log_row(rec, f"{base}/label", rr.Points3D.from_fields(positions=[[0.0, 0.0, -0.9]], radii=0.02,
                                                                 colors=[p.color], show_labels=True), static=True)
            if p.position:
                name = views.part(p.instance)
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
            log_row(rec, f"/filters/{views.part(f.instance)}/legend", rr.TextDocument(
                views.legend_markdown(f), media_type="text/markdown"), static=True)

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
            name = views.part(p.instance)
            if p.quaternion:
                q = views.exaggerate_tilt(v[:, list(p.quaternion)], plan.tilt_exaggeration)
                send_columns(rec, f"/platform3d/{name}/body", index,
                             rr.Transform3D.columns(quaternion=views.xyzw(q)))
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
        if model in (views.GINS_MODEL, views.TRUE_MODEL) and ("v0_north" in prm or "v0_east" in prm):
            vn, ve = (views.to_display(prm.get(k, 0.0), "ft/s") for k in ("v0_north", "v0_east"))
            parts.append(f"{inst}: δV_N = {vn:g} ft/s, δV_E = {ve:g} ft/s")
    return "injection at t0: " + "; ".join(parts) if parts else None


# -- CLI ---------------------------------------------------------------------------

def _argument(check: Callable):
    """An argparse ``type`` that reports a RerunOptionError as argparse's own error line."""
    def convert(value: str):
        try:
            return check(value)
        except RerunOptionError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    convert.__name__ = check.__name__
    return convert


def add_rerun_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--rerun-*`` options (see docs/rerun.md) to ``parser``."""
    g = parser.add_argument_group("Rerun visualisation (any combination)")
    g.add_argument("--rerun-save", metavar="PATH.rrd", type=_argument(check_rrd_path),
                   help="save the recording to an .rrd file (open it later with `rerun PATH.rrd`)")
    g.add_argument("--rerun-spawn", action="store_true",
                   help="start a native Rerun viewer and stream to it (needs a display)")
    g.add_argument("--rerun-connect", metavar="URL", type=_argument(check_grpc_url),
                   help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    g.add_argument("--rerun-serve", action="store_true",
                   help="serve the recording over gRPC on 127.0.0.1 and a web viewer; prints the URL")
    g.add_argument("--rerun-grpc-port", metavar="PORT", type=int, default=9876,
                   help="gRPC port of --rerun-serve and of the viewer of --rerun-spawn (the next port "
                        "when both are given); default 9876")
    g.add_argument("--rerun-web-port", metavar="PORT", type=int, default=9090,
                   help="HTTP port of the web viewer of --rerun-serve (default 9090)")
    g.add_argument("--rerun-tilt-exaggeration", metavar="K", type=float,
                   default=views.DEFAULT_TILT_EXAGGERATION,
                   help="multiply the platform tilt in the 3-D view by K (default %(default)g; 1 = true)")
    g.add_argument("--rerun-runs", metavar="K", type=int, default=20,
                   help="Monte Carlo: record the estimation errors of the first K runs (default 20)")


def options_from_args(args: argparse.Namespace) -> RerunOptions:
    """RerunOptions from the parsed ``--rerun-*`` options."""
    serve = bool(getattr(args, "rerun_serve", False))
    port = int(getattr(args, "rerun_grpc_port", 9876))
    return RerunOptions(
        save=getattr(args, "rerun_save", None), spawn=bool(getattr(args, "rerun_spawn", False)),
        connect=getattr(args, "rerun_connect", None), serve=serve,
        spawn_port=port + 1 if serve else port, grpc_port=port,
        web_port=int(getattr(args, "rerun_web_port", 9090)),
        tilt_exaggeration=float(getattr(args, "rerun_tilt_exaggeration", views.DEFAULT_TILT_EXAGGERATION)))


def sinks_from_args(args: argparse.Namespace, info_kind: str = "run") -> list:
    """The Rerun outputs the ``--rerun-*`` options ask for ([] when none).

    ``info_kind="run"`` gives ``[RerunSink]`` (a master Sink); ``"mc"`` gives
    ``[McRecorder]`` (one recording for the whole batch, see
    :mod:`~ginscal.orchestrator.viz.mc`). Raises RerunOptionError at once
    for an option that cannot work (e.g. ``--rerun-spawn`` without a display).
    """
    options = options_from_args(args)
    if not options.enabled:
        return []
    if info_kind == "run":
        return [RerunSink(options)]
    if info_kind == "mc":
        from ginscal.orchestrator.viz.mc import McRecorder
        runs = int(getattr(args, "rerun_runs", 20))
        if runs < 0:
            raise RerunOptionError(f"--rerun-runs must be >= 0, got {runs}")
        return [McRecorder(options, max_runs=runs)]
    raise ValueError(f"info_kind must be 'run' or 'mc', got {info_kind!r}")
