"""Rerun visualisation: recordings read back, a live viewer, the default blueprint rendered.

The run is real: the direct models (GinsPlatform, TrueModel and one
CalibrationFilter per case) are stepped here in Jacobi order (docs/design.md §5)
and handed to the sink as the master does (a block every 100 steps, the
first starting at t0). Recordings are read back with
``rerun.chunk.RrdReader`` and compared with what was fed, in the unit logged.
Rerun's analytics are off for every viewer process (``CI=1``, HOME in a
temporary folder), so nothing is written to the home directory.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from ginscal.components import MODELS
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from ginscal.components.physics.transform import tilt_angle
from ginscal.components.units import DISPLAY_UNITS
from ginscal.orchestrator.viz import attitude, display
from ginscal.orchestrator.viz.options import DEFAULT_TILT_EXAGGERATION
from ginscal.orchestrator.viz.plan import plan_run
from ginscal.orchestrator.viz.mc import McRecorder
from ginscal.orchestrator.cli.rerun_options import add_rerun_arguments, sinks_from_args
from ginscal.orchestrator.viz.options import RerunOptionError, RerunOptions
from ginscal.orchestrator.viz.sink import RerunSink
from ginscal.orchestrator.cosim.sinks import RunInfo

HAS_FILTER = "CalibrationFilter" in MODELS
RERUN_CLI = str(Path(sys.executable).with_name("rerun"))
BLOCK_STEPS = 100

# Table 1 one-sigma values with alternating signs: every coefficient non-zero.
SENSOR_ERRORS = {n: (-1) ** i * getattr(TABLE1_SIGMA, n) for i, n in enumerate(SENSOR_ERROR_NAMES)}
FILTER_INPUTS = {**{f"gins_{v}": ("gins", v) for v in display.NAV_VARIABLES},
                 **{f"ref_{v}": ("truth", v) for v in (*display.NAV_VARIABLES, "q0", "q1", "q2", "q3",
                                                         "f_x", "f_y", "f_z")}}
"""Filter input -> (instance, output), the connections of scenarios/paper_east_1500.yaml."""


def viewer_env(home: Path) -> dict:
    """Environment of a viewer process: analytics off, HOME in a temporary folder."""
    return {**os.environ, "CI": "1", "HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"),
            "XDG_DATA_HOME": str(home / ".local/share"), "XDG_CACHE_HOME": str(home / ".cache")}


@dataclass
class DirectRun:
    info: RunInfo
    time: np.ndarray
    values: np.ndarray

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.info.columns.index(name)]


def drive(n_steps: int, sinks=(), step: float = 1.0, cases=(1, 2, 3), events=(),
          sensor_errors=SENSOR_ERRORS, seed: int = 7) -> DirectRun:
    """Step the direct models t0 = 0 -> n_steps·step in Jacobi order, feeding ``sinks``.

    ``events``: (step index, level, message) emitted when that step is reached.
    """
    instances = {"gins": "GinsPlatform", "truth": "TrueModel"}
    if HAS_FILTER:
        instances |= {f"case{c}": "CalibrationFilter" for c in cases}
    given = {"gins": {**sensor_errors, "seed": seed}, **{f"case{c}": {"case": c} for c in cases}}
    models, parameters = {}, {}
    for name, model in instances.items():
        cls = MODELS[model]
        parameters[name] = {k: float(v) for k, v in cls.with_defaults(given.get(name)).items()}
        models[name] = cls(parameters[name])
    outputs = {n: [v for v in MODELS[m].of_causality("output")] for n, m in instances.items()}
    columns = tuple(f"{n}.{v.name}" for n in instances for v in outputs[n])
    units = tuple(v.unit for n in instances for v in outputs[n])
    info = RunInfo("rerun_test", 0, 0.0, step, n_steps, instances, parameters, columns, units)
    time_ = np.arange(n_steps + 1) * step
    values = np.empty((n_steps + 1, len(columns)))

    def record(row):
        out = {n: m.outputs() for n, m in models.items()}
        values[row] = [out[n][v.name] for n in instances for v in outputs[n]]
        return out

    for s in sinks:
        s.start(info)
    out, sent = record(0), 0
    pending = {k: (lvl, msg) for k, lvl, msg in events}
    for k in range(n_steps):
        if k in pending:
            for s in sinks:
                s.event(time_[k], *pending[k])
        for name, m in models.items():
            if instances[name] == "CalibrationFilter":
                m.set_inputs({i: out[src][var] for i, (src, var) in FILTER_INPUTS.items()})
        for m in models.values():
            m.do_step(time_[k], step)
        out = record(k + 1)
        if k + 2 - sent >= BLOCK_STEPS or k == n_steps - 1:
            for s in sinks:
                s.block(time_[sent:k + 2], values[sent:k + 2])
            sent = k + 2
    for s in sinks:
        s.finish("ok")
    return DirectRun(info, time_, values)


def read_rrd(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> component -> [(times (n,) s or None if static, values list)]."""
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(path).stream().to_chunks():
        rb = chunk.to_record_batch()
        t = rb.column("time").cast("int64").to_numpy() / 1e9 if "time" in rb.schema.names else None
        for name in rb.schema.names:
            if ":" in name:
                out[chunk.entity_path][name].append((t, rb.column(name).to_pylist()))
    return out


def series(rrd: dict, path: str, component: str = "Scalars:scalars") -> tuple[np.ndarray, list]:
    """The temporal rows of one component, sorted by time: (times (n,), values)."""
    parts = [(t, v) for t, v in rrd[path][component] if t is not None]
    assert parts, f"no temporal {component} at {path}"
    t = np.concatenate([p[0] for p in parts])
    vals = [x for p in parts for x in p[1]]
    order = np.argsort(t, kind="stable")
    return t[order], [vals[i] for i in order]


@pytest.fixture(autouse=True)
def _no_analytics(monkeypatch, tmp_path):
    monkeypatch.setenv("CI", "1")  # Rerun's analytics stay off in every process the test starts
    monkeypatch.setenv("HOME", str(tmp_path / "home"))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A 300-step run with filters saved to .rrd and read back."""
    path = tmp_path_factory.mktemp("rrd") / "run.rrd"
    run = drive(300, [RerunSink(RerunOptions(save=path, flush_interval=0.0))],
                events=[(150, "warning", "synthetic FMU warning at step 150")])
    return run, path, read_rrd(path)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now."""
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Viewer:
    """A Rerun CLI process on 127.0.0.1 (own process group), its gRPC URL read from its log."""

    def __init__(self, home: Path, *args: str, timeout: float = 30.0):
        self.proc = subprocess.Popen([RERUN_CLI, "--port", "0", "--bind", "127.0.0.1", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env=viewer_env(home), start_new_session=True)
        self.log: list[str] = []
        deadline = time.monotonic() + timeout
        self.url = None
        while self.url is None:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError("Rerun viewer exited before listening:\n" + "".join(self.log[-20:]))
            self.log.append(line)
            m = re.search(r"Listening for gRPC connections on [\d.]+:(\d+)", line)
            if m:
                self.url = f"rerun+http://127.0.0.1:{m.group(1)}/proxy"
            elif time.monotonic() > deadline:
                raise RuntimeError(f"Rerun viewer did not listen within {timeout} s")
        import threading  # keep draining its log, or the viewer blocks on a full pipe
        threading.Thread(target=lambda: self.log.extend(iter(self.proc.stdout.readline, "")),
                         daemon=True).start()

    def stop(self, sig=None) -> None:
        import signal
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, sig or signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)


def check_run_recorded(run: DirectRun, rrd: dict, tilt_exaggeration: float = DEFAULT_TILT_EXAGGERATION):
    """Every per-row entity of the plan has n_steps + 1 samples equal to what was fed."""
    plan = plan_run(run.info, tilt_exaggeration)
    assert plan.series, "nothing planned"
    for s in plan.series:
        t, vals = series(rrd, s.path)
        assert np.array_equal(t, run.time), s.path  # exactly one sample per recorded row
        assert np.array_equal(np.array(vals), s.compute(run.values), equal_nan=True), s.path
    for p in plan.platforms:
        t, q = series(rrd, f"/platform3d/{p.instance}/body", "Transform3D:quaternion")
        assert len(t) == run.info.n_steps + 1
        logged = np.array([row[0] for row in q])  # float32, x y z w
        expected = attitude.xyzw(attitude.exaggerate_tilt(run.values[:, list(p.quaternion)], tilt_exaggeration))
        assert np.array_equal(logged, expected.astype(np.float32)), p.instance
        t, pos = series(rrd, f"/map/{p.instance}/position", "GeoPoints:positions")
        assert np.array_equal(np.array([row[0] for row in pos]), np.degrees(run.values[:, list(p.position)]))
        t, labels = series(rrd, f"/platform3d/{p.instance}/label", "Points3D:labels")
        assert len(labels) == run.info.n_steps + 1
        t, tracks = series(rrd, f"/map/{p.instance}/track", "GeoLineStrings:line_strings")
        assert t[-1] == run.time[-1] and np.all(np.diff(t) <= 50 * run.info.step)
        for tt, (strip,) in zip(t, tracks):  # the track so far ends where the platform is
            row = int(np.searchsorted(run.time, tt))
            assert strip[-1] == list(np.degrees(run.values[row, list(p.position)]))
            assert strip[0] == list(np.degrees(run.values[0, list(p.position)])) and len(strip) <= 2001


def test_saved_run_has_every_entity_and_the_exact_values(saved):
    run, path, rrd = saved
    assert len(run.time) == 301
    check_run_recorded(run, rrd)
    for path_ in ("/attitude/tilt", "/attitude/azimuth", "/nav_error/latitude", "/nav_error/v_east",
                  "/platform3d/gins/body", "/platform3d/truth/body", "/map/gins/position", "/map/site",
                  "/map/gins/track", "/events", "/scenario"):
        assert path_ in rrd, path_


def test_values_are_in_display_units(saved):
    """Independent of the plan: what a reader of docs/rerun.md expects at each path."""
    from ginscal.components.units import DEG, DEG_PER_HOUR, FOOT
    run, _, rrd = saved
    _, tilt = series(rrd, "/attitude/tilt")
    assert np.allclose(np.array(tilt)[:, 1], run.column("gins.tilt") / DEG, rtol=1e-15, atol=0)
    _, dv = series(rrd, "/nav_error/v_east")
    assert np.allclose(np.array(dv)[:, 0], (run.column("gins.v_east") - run.column("truth.v_east")) / FOOT,
                       rtol=1e-15, atol=0)
    _, dlat = series(rrd, "/nav_error/latitude")
    assert np.allclose(np.array(dlat)[:, 0],
                       (run.column("gins.latitude") - run.column("truth.latitude")) / (DEG / 3600),
                       rtol=1e-12, atol=0)
    if HAS_FILTER:
        _, b = series(rrd, "/filters/case1/sensor/gyro_bias_x")
        b = np.array(b)
        est, sig = run.column("case1.est_gyro_bias_x"), run.column("case1.sigma_gyro_bias_x")
        assert np.allclose(b[:, 0], est / DEG_PER_HOUR, rtol=1e-15, atol=0)
        assert np.allclose(b[:, 1] - b[:, 0], sig / DEG_PER_HOUR, rtol=1e-9, atol=0)
        assert np.allclose(b[:, 0] - b[:, 2], sig / DEG_PER_HOUR, rtol=1e-9, atol=0)
        assert np.all(b[:, 3] == SENSOR_ERRORS["gyro_bias_x"] / DEG_PER_HOUR)  # the true value, constant


def test_platform_tilt_is_exaggerated_as_documented(saved):
    """The 3-D attitude's tilt is K times the model's tilt output (float32 quaternions)."""
    run, _, rrd = saved
    _, q = series(rrd, "/platform3d/gins/body", "Transform3D:quaternion")
    logged = np.array([row[0] for row in q], dtype=float)[:, [3, 0, 1, 2]]  # back to scalar first
    tilt_shown = np.array([tilt_angle(x / np.linalg.norm(x)) for x in logged])
    k = DEFAULT_TILT_EXAGGERATION
    assert run.column("gins.tilt").max() > 0.01  # the test is not vacuous: the platform has tilted
    assert np.allclose(tilt_shown, k * run.column("gins.tilt"), rtol=0, atol=2e-6)  # float32 rounding


def test_exaggerate_tilt_scales_tilt_and_keeps_twist():
    rng = np.random.default_rng(5)
    axes = rng.normal(size=(200, 3))
    axes[:, 2] *= 0.3
    angles = rng.uniform(0.0, 0.2, size=200)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    q = np.column_stack([np.cos(angles / 2), np.sin(angles / 2)[:, None] * axes])
    assert np.allclose(attitude.exaggerate_tilt(q, 1.0), q, rtol=0, atol=1e-15)
    q7 = attitude.exaggerate_tilt(q, 7.0)
    assert np.allclose(np.linalg.norm(q7, axis=1), 1.0, atol=1e-15)
    assert np.allclose([tilt_angle(a) for a in q7], [7.0 * tilt_angle(a) for a in q], rtol=1e-12, atol=1e-15)
    twist = q[:, [0, 3]] / np.linalg.norm(q[:, [0, 3]], axis=1, keepdims=True)
    twist7 = q7[:, [0, 3]] / np.linalg.norm(q7[:, [0, 3]], axis=1, keepdims=True)
    assert np.allclose(twist7, twist, atol=1e-12)


def test_long_tracks_are_thinned_keeping_both_ends():
    from ginscal.orchestrator.viz.sink import MAX_TRACK_POINTS, _thin
    track = np.column_stack([np.arange(86401.0), -np.arange(86401.0)])  # one day at 1 s
    thin = _thin(track)
    assert len(thin) <= MAX_TRACK_POINTS + 1
    assert np.array_equal(thin[0], track[0]) and np.array_equal(thin[-1], track[-1])
    assert np.array_equal(_thin(track[:MAX_TRACK_POINTS]), track[:MAX_TRACK_POINTS])


def test_actual_attitude_error_recovers_a_small_rotation():
    """C(q_G) = (I + [ε×]) C(q_T) for q_G = [1, ε/2] ⊗ q_T: ε comes back to second order."""
    from ginscal.components.physics.transform import normalize, quat_product
    eps = np.array([2e-5, -3e-5, 5e-5])
    qt = normalize(np.array([0.99, 0.05, -0.03, 0.1]))
    qg = normalize(quat_product(np.array([1.0, *(eps / 2)]), qt))
    got = attitude.actual_attitude_error(qg[None], qt[None], display.EULER_ERRORS)[0]
    assert np.allclose(got, eps, rtol=0, atol=1e-12)  # |ε|² ~ 4e-9 rad, the neglected order, times ε
    assert np.allclose(attitude.actual_attitude_error(qg[None], qt[None], display.QUATERNION_ERRORS)[0], qg - qt)


def test_event_log_and_blueprint(saved):
    run, path, rrd = saved
    t, texts = series(rrd, "/events", "TextLog:text")
    _, levels = series(rrd, "/events", "TextLog:level")
    lines = [x[0] for x in texts]
    assert lines[0].startswith("injection at t0: gins: δV_N = 0 ft/s, δV_E = -1500 ft/s")
    assert ("synthetic FMU warning at step 150", "WARN", 150.0) in [(x, l[0], tt) for x, l, tt in zip(lines, levels, t)]
    assert lines[-1] == "end: ok" and t[-1] == run.time[-1]
    reader = RrdReader(path)
    assert len(reader.blueprints()) == 1
    origins = set()
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if name.endswith("space_origin"):
                origins.update(x[0] for x in rb.column(name).to_pylist() if x)
    assert {"/platform3d", "/map", "/events", "/scenario", "/attitude/tilt"} <= origins
    entities = set(rrd)
    for origin in origins:  # every view shows a subtree that holds data
        assert any(e == origin or e.startswith(origin + "/") for e in entities), origin


def wait_until_recorded(run: DirectRun, path: Path, timeout: float = 30.0) -> None:
    """Poll a file a viewer is writing until it holds the whole run (bounded), else fail."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with _quiet():
                return check_run_recorded(run, read_rrd(path))
        except (AssertionError, OSError, ValueError, RuntimeError):
            if time.monotonic() > deadline:
                raise
        time.sleep(0.3)


def test_live_streaming_to_a_headless_viewer_saves_the_full_run(tmp_path):
    out, also = tmp_path / "live.rrd", tmp_path / "also.rrd"
    viewer = Viewer(tmp_path / "home", "--save", str(out))
    try:
        run = drive(300, [RerunSink(RerunOptions(connect=viewer.url, save=also, flush_interval=0.0))])
        wait_until_recorded(run, out)  # what the viewer received and wrote
    finally:
        viewer.stop()
    check_run_recorded(run, read_rrd(also))  # two outputs at once


class _quiet:
    """Silence RrdReader's warning about a file without footer (a file still being written)."""

    def __enter__(self):
        import warnings
        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore")

    def __exit__(self, *exc):
        self._w.__exit__(*exc)


def test_spawn_without_a_display_fails_at_once(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    parser = argparse.ArgumentParser()
    add_rerun_arguments(parser)
    started = time.monotonic()
    with pytest.raises(RerunOptionError, match=r"--rerun-spawn needs a display.*\$DISPLAY"):
        sinks_from_args(parser.parse_args(["--rerun-spawn"]))
    assert time.monotonic() - started < 1.0  # not Rerun's ~11 s wait for a viewer that never comes


def test_cli_options(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_rerun_arguments(parser)
    assert sinks_from_args(parser.parse_args([])) == []
    args = parser.parse_args(["--rerun-save", str(tmp_path / "a.rrd"), "--rerun-connect",
                              "rerun+http://127.0.0.1:9/proxy", "--rerun-tilt-exaggeration", "1"])
    (sink,) = sinks_from_args(args)
    assert isinstance(sink, RerunSink)
    assert sink.options.save == tmp_path / "a.rrd" and sink.options.tilt_exaggeration == 1.0
    (mc,) = sinks_from_args(parser.parse_args(["--rerun-save", str(tmp_path / "m.rrd"), "--rerun-runs", "3"]),
                            info_kind="mc")
    assert isinstance(mc, McRecorder) and mc.max_runs == 3
    for bad, said in ((["--rerun-save", str(tmp_path / "a.txt")], "must end in .rrd"),
                      (["--rerun-save", str(tmp_path / "no" / "a.rrd")], "does not exist"),
                      (["--rerun-connect", "http://127.0.0.1:9876"], "rerun+http://127.0.0.1:9876/proxy")):
        with pytest.raises(SystemExit):
            parser.parse_args(bad)
        assert said in capsys.readouterr().err
    with pytest.raises(RerunOptionError, match="tilt exaggeration must be > 0"):
        RerunSink(RerunOptions(save=tmp_path / "a.rrd", tilt_exaggeration=0.0))


def test_serve_hosts_grpc_and_web_viewer_on_localhost(tmp_path):
    import urllib.request
    grpc, web = free_port(), free_port()
    said = []
    sink = RerunSink(RerunOptions(serve=True, grpc_port=grpc, web_port=web), announce=said.append)
    run = drive(100, [sink], cases=(1,))
    try:
        url = f"rerun+http://127.0.0.1:{grpc}/proxy"
        assert said and f"http://127.0.0.1:{web}/?url={quote(url, safe='')}" in said[0] and url in said[0]
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
            assert page.status == 200 and b"rerun" in page.read().lower()
        out = tmp_path / "served.rrd"  # a late client still gets the whole run from the server's buffer
        viewer = Viewer(tmp_path / "home", "--save", str(out), "--connect", url)
        try:
            wait_until_recorded(run, out)
        finally:
            viewer.stop()
    finally:
        sink.close()


@pytest.mark.skipif(not HAS_FILTER, reason="components/estimation/filters.py (CalibrationFilter) does not exist yet")
def test_monte_carlo_recording(tmp_path):
    from ginscal.components.units import DEG_PER_HOUR
    rng = np.random.default_rng(11)
    runs = []
    for k in range(3):  # three real runs with their own Table 1 draws
        draw = {n: rng.normal() * getattr(TABLE1_SIGMA, n) for n in SENSOR_ERROR_NAMES}
        runs.append((draw, drive(150, cases=(1, 3), sensor_errors=draw, seed=k)))
    errors = [{c: {n: r.column(f"case{c}.est_{n}") - draw[n] for n in SENSOR_ERROR_NAMES} for c in (1, 3)}
              for draw, r in runs]
    sigmas = [{c: {n: r.column(f"case{c}.sigma_{n}") for n in SENSOR_ERROR_NAMES} for c in (1, 3)}
              for _, r in runs]
    t = runs[0][1].time
    path = tmp_path / "mc.rrd"
    rec = McRecorder(RerunOptions(save=path), max_runs=2)
    assert [rec.add_run(i, t, errors[i], sigmas[i]) for i in range(3)] == [True, True, False]
    rec.finish()
    rrd = read_rrd(path)
    assert "/mc/case1/gyro_bias_x/run-00001" in rrd and "/mc/case3/accel_scale_y/run-00000" in rrd
    assert "/mc/case1/gyro_bias_x/run-00002" not in rrd  # beyond max_runs: no line of its own
    tt, e = series(rrd, "/mc/case1/gyro_bias_x/run-00001")
    assert np.array_equal(tt, t) and np.array_equal(np.array(e)[:, 0], errors[1][1]["gyro_bias_x"] / DEG_PER_HOUR)
    rms = np.sqrt(sum(x[3]["mass_unbalance_ix"] ** 2 for x in errors) / 3)  # all three runs count
    _, got = series(rrd, "/mc/case3/mass_unbalance_ix/rms")
    unit = DISPLAY_UNITS["deg/h/g"].factor
    assert np.allclose(np.array(got)[:, 0], rms / unit, rtol=1e-12, atol=0)
    _, sig = series(rrd, "/mc/case1/accel_bias_y/mean_sigma")
    mean = sum(x[1]["accel_bias_y"] for x in sigmas) / 3 / DISPLAY_UNITS["ug"].factor
    assert np.allclose(np.array(sig), np.column_stack([mean, -mean]), rtol=1e-12, atol=0)
    assert len(RrdReader(path).blueprints()) == 1
    given = McRecorder(RerunOptions(save=tmp_path / "mc2.rrd"))  # the MC engineer's own RMS and σ
    given.finish({1: {"gyro_bias_x": np.full(len(t), 2 * DEG_PER_HOUR)}},
                 {1: {"gyro_bias_x": np.full(len(t), DEG_PER_HOUR)}}, time=t)
    _, got = series(read_rrd(tmp_path / "mc2.rrd"), "/mc/case1/gyro_bias_x/rms")
    assert np.allclose(np.array(got)[:, 0], 2.0, rtol=1e-15)


def _color_pixels(region: np.ndarray, color, tol: int = 40) -> int:
    return int((np.abs(region.astype(int) - np.array(color)).max(axis=2) <= tol).sum())


def test_screenshot_of_the_default_blueprint(tmp_path):
    """The default blueprint rendered by a headless viewer (CPU Vulkan, Mesa lavapipe).

    Through :func:`ginscal.orchestrator.viz.screenshot.screenshot`, which waits
    for the load (``--screenshot-to`` alone often shoots before it). The picture
    in docs/rerun.md is the paper's scenario, made by the recipe there.
    """
    from PIL import Image

    from ginscal.orchestrator.viz.screenshot import screenshot
    n, shown = 1500, 1300.0  # the cursor near a quarter Schuler period: the tilt is near its peak
    rrd, png = tmp_path / "shot.rrd", tmp_path / "shot.png"
    drive(n, [RerunSink(RerunOptions(save=rrd))],
          events=[(600, "warning", "example FMU warning (synthetic, from the test)")])
    try:
        screenshot(rrd, png, shown)
    except RuntimeError as e:
        if "did not start" in str(e) or "Failed to get render context" in str(e):
            pytest.skip(f"the headless Rerun viewer cannot run here (install Debian mesa-vulkan-drivers): {e}")
        raise
    image = np.asarray(Image.open(png).convert("RGB"))
    h, w, _ = image.shape
    assert (w, h) == (1280, 720)
    top = image[int(0.07 * h):int(0.22 * h), :]                 # tilt and GINS − true row
    tilt = image[int(0.07 * h):int(0.22 * h), :int(0.24 * w)]
    logs = image[int(0.28 * h):, :int(0.74 * w)]                  # the log-magnitude grid (first tab)
    bins, counts = np.unique((logs // 32).reshape(-1, 3), axis=0, return_counts=True)
    assert (counts >= 50).sum() >= 12, "the plot area is nearly uniform"
    assert _color_pixels(tilt, display.INS_COLORS["GinsPlatform"]) > 150, "no GINS tilt line"
    assert _color_pixels(top[:, int(0.25 * w):], display.DIFFERENCE_COLOR) > 150, "no GINS − true lines"
    if HAS_FILTER:  # the first tab: case 3 (the trusted filter here) log10 |x̂ − x| and the bound
        assert _color_pixels(logs, display.CASE_COLORS[3]) > 300, "no case-3 lines"
        assert _color_pixels(logs, display.BOUND_COLOR) > 300, "no Cramér–Rao bound lines"


def test_sent_columns_do_not_hold_numpy_memory_and_carry_the_same_data(tmp_path):
    """send_columns copies into Arrow's pool: the numpy source can change after the call (so
    Rerun's writer thread never releases Python memory), and the file holds the values sent."""
    from ginscal.orchestrator.viz.arrow import _PoolCopy, scalar_column, send_columns, time_column
    values = np.random.default_rng(3).normal(size=(50, 3))
    column = scalar_column(values)
    copied = _PoolCopy(column).as_arrow_array()
    source = column.as_arrow_array()
    assert copied.equals(source)
    assert copied.values.buffers()[1].address != source.values.buffers()[1].address
    rec = rr.RecordingStream("ginscal-test", recording_id="pool-copy")
    rec.set_sinks(rr.FileSink(str(tmp_path / "c.rrd")))
    t = np.arange(50.0)
    send_columns(rec, "/x", [time_column(t)], [column])
    values[:] = np.nan  # the sent data must not change with it
    rec.flush()
    rec.disconnect()
    times, got = series(read_rrd(tmp_path / "c.rrd"), "/x")
    assert np.array_equal(times, t)
    assert np.array_equal(np.array(got), np.random.default_rng(3).normal(size=(50, 3)))


@pytest.mark.skipif(not Path("/usr/bin/Xvfb").exists(), reason="needs Xvfb (Debian xvfb) for a display")
def test_spawn_opens_a_viewer_that_gets_the_run(tmp_path, monkeypatch):
    import psutil
    from rerun.experimental import ViewerClient
    xvfb = subprocess.Popen(["/usr/bin/Xvfb", "-displayfd", "1", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    spawned = []
    try:
        monkeypatch.setenv("DISPLAY", f":{xvfb.stdout.readline().strip()}")
        port = free_port()
        run = drive(300, [RerunSink(RerunOptions(spawn=True, spawn_port=port))], cases=(1,))
        spawned = [p for p in psutil.process_iter(["cmdline"]) if f"--port={port}" in (p.info["cmdline"] or [])]
        assert spawned, "no viewer process was started"
        client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
        deadline = time.monotonic() + 30.0
        while True:
            ends = [tl.end for r in client.get_state().recordings for tl in r.timelines if tl.name == "time"]
            if ends and max(e or 0 for e in ends) == round(run.time[-1] * 1e9):
                break
            assert time.monotonic() < deadline, "the spawned viewer did not get the whole run"
            time.sleep(0.2)
    finally:
        for p in spawned:  # the viewer we spawned, by its id
            p.terminate()
        psutil.wait_procs(spawned, timeout=10)
        os.killpg(xvfb.pid, 15)
        xvfb.wait(10)


def test_the_3d_view_labels_north_east_down(saved):
    """The platforms' frame is x north, y east, z down (FRD); three labelled arrows say so."""
    _, _, rrd = saved
    [(_, [labels])] = rrd["/platform3d/ned"]["Arrows3D:labels"]
    [(_, [vectors])] = rrd["/platform3d/ned"]["Arrows3D:vectors"]
    assert labels == ["north", "east", "down"]
    assert np.array_equal(np.sign(np.array(vectors)), np.eye(3))  # along the view's x, y, z


def test_run_and_mc_plot_titles_are_the_short_names_and_display_units(tmp_path):
    from ginscal.components.physics.sensors import SENSOR_ERROR_SHORT_NAMES
    from ginscal.orchestrator.viz.mc import mc_blueprint, parameter_unit

    declared = {v.name: v for v in MODELS["GinsPlatform"].of_causality("parameter")}
    assert SENSOR_ERROR_SHORT_NAMES == ("b_gx", "b_gy", "b_gz", "m_ix", "m_sx", "m_iy", "m_sy",
                                        "b_ax", "b_ay", "K_ax", "K_ay")
    short = dict(zip(SENSOR_ERROR_NAMES, SENSOR_ERROR_SHORT_NAMES))
    tabs = mc_blueprint({1: {n: None for n in SENSOR_ERROR_NAMES}}).root_container
    logs, linear = tabs.contents[0], tabs.contents[1]
    titles = [v.name for v in logs.contents if type(v).__name__ == "TimeSeriesView"]
    assert titles == [f"log10 RMS δ{short[n]} [{declared[n].display_unit}]" for n in SENSOR_ERROR_NAMES]
    assert [v.origin for v in logs.contents][:2] == ["/mc_log/gyro_bias_x", "/mc_log/gyro_bias_y"]
    titles = [v.name for v in linear.contents if type(v).__name__ == "TimeSeriesView"]
    assert titles == [f"δ{short[n]} [{declared[n].display_unit}]" for n in SENSOR_ERROR_NAMES]
    assert parameter_unit("accel_bias_y") == "µg"
    legends = [v for v in linear.contents if type(v).__name__ == "TextDocumentView"]
    assert [v.origin for v in legends] == ["/mc/case1/legend"]
    plan = plan_run(drive(3).info)
    sensor = [s for s in plan.series if "/sensor/" in s.path]
    assert len(sensor) == 3 * 11 and all(
        s.title == f"{short[s.path.rsplit('/', 1)[1]]} [{declared[s.path.rsplit('/', 1)[1]].display_unit}]"
        for s in sensor)
    assert [v.title for v in plan.error_views] == [
        f"log10 |δ{short[n]}| [{declared[n].display_unit}]" for n in SENSOR_ERROR_NAMES]


def test_the_mc_recording_has_a_legend(tmp_path):
    t = np.arange(0.0, 11.0)
    rec = McRecorder(RerunOptions(save=tmp_path / "mc.rrd"), max_runs=4)
    rec.add_run(0, t, {1: {"gyro_bias_x": np.ones(11) * 1e-8}}, {1: {"gyro_bias_x": np.ones(11)}})
    rec.finish()
    [(_, [[text]])] = read_rrd(tmp_path / "mc.rrd")["/mc/case1/legend"]["TextDocument:text"]
    assert "one run each (the first 4)" in text and "Monte Carlo RMS" in text and "mean filter σ" in text


# --- the default layout: what an engineer looks for first (issue 24) ------------------------------

KINDS = {1: "Tabs", 2: "Horizontal", 3: "Vertical", 4: "Grid"}
"""Rerun's ContainerKind enum, as stored in a blueprint."""


@dataclass
class Node:
    """A container or view of a blueprint read back from an .rrd."""
    path: str
    kind: str                  # Tabs, Horizontal, Vertical, Grid, or the view class (TimeSeries, ...)
    name: str | None
    origin: str | None = None
    children: list = None
    shares: list | None = None
    columns: int | None = None
    active: str | None = None
    y_range: list | None = None


def read_blueprint(path: Path) -> Node:
    """The default blueprint of a saved recording, as a tree of containers and views."""
    import uuid

    reader = RrdReader(path)
    (store,) = reader.blueprints()
    comps: dict[str, dict] = defaultdict(dict)
    for chunk in reader.stream(store=store).to_chunks():
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if ":" in name:
                values = [x for x in rb.column(name).to_pylist() if x is not None]
                if values:
                    comps[chunk.entity_path.lstrip("/")][name.split(":", 1)[1]] = values[-1]

    def node(p: str) -> Node:
        c = comps[p]
        if p.startswith("container/"):
            return Node(p, KINDS[c["container_kind"][0]], (c.get("display_name") or [None])[0],
                        children=[node(k) for k in c.get("contents", [])], shares=c.get("col_shares"),
                        columns=(c.get("grid_columns") or [None])[0], active=(c.get("active_tab") or [None])[0])
        return Node(p, c["class_identifier"][0], (c.get("display_name") or [None])[0], c["space_origin"][0],
                    y_range=(comps.get(p + "/ScalarAxis", {}).get("range") or [None])[0])

    root = comps["viewport"]["root_container"][0]
    return node(f"container/{uuid.UUID(bytes=bytes(root))}")


def shown(n: Node) -> list[Node]:
    """The views visible when the blueprint opens: every child of a split, the active tab of a Tabs."""
    if n.children is None:
        return [n]
    if n.kind == "Tabs":
        active = next((k for k in n.children if k.path == n.active), n.children[0])
        return shown(active)
    return [v for k in n.children for v in shown(k)]


def widths(n: Node, width: float) -> list[tuple[Node, float]]:
    """(view, width [logical px]) of every view, as the viewer lays them out (splits by shares, grids by columns)."""
    if n.children is None:
        return [(n, width)]
    out = []
    if n.kind == "Horizontal":
        shares = n.shares or [1.0] * len(n.children)
        for k, s in zip(n.children, shares):
            out += widths(k, width * s / sum(shares))
    else:
        per = width / n.columns if n.kind == "Grid" else width
        for k in n.children:
            out += widths(k, per)
    return out


def first_tab(n: Node) -> Node:
    """The Tabs container of the default view and its active (first) tab."""
    tabs = n if n.kind == "Tabs" else next(k for k in n.children if k.kind == "Tabs")
    return next(k for k in tabs.children if k.path == tabs.active) if tabs.active else tabs.children[0]


class WithBatch(RerunSink):
    """A RerunSink told that the run has a batch estimator, whose (synthetic) final estimates come at the end."""

    finals = {n: (0.5 if i % 2 else -0.25) * getattr(TABLE1_SIGMA, n) for i, n in enumerate(SENSOR_ERROR_NAMES)}

    def start(self, info):
        import dataclasses
        super().start(dataclasses.replace(info, analyses={"batch": "BatchCalibration"}))

    def finish(self, status):
        columns, final = [], []
        for n in SENSOR_ERROR_NAMES:  # estimate = x + error, σ = 2 |error|
            columns += [f"batch.est_{n}", f"batch.sigma_{n}"]
            final += [SENSOR_ERRORS[n] + self.finals[n], 2 * abs(self.finals[n])]
        self._send()  # the rows still pending: the analysis comes at the run's end time
        self.analysis(self._last_time, tuple(columns), ("1",) * len(columns), np.array(final))
        super().finish(status)


@pytest.fixture(scope="module")
def saved_batch(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "batch.rrd"
    run = drive(200, [WithBatch(RerunOptions(save=path, flush_interval=0.0))])
    return run, path, read_rrd(path)


@pytest.mark.skipif(not HAS_FILTER, reason="needs the CalibrationFilter")
def test_the_first_view_is_the_trusted_estimator(saved, saved_batch):
    """No batch estimator: case 3 first (not case 1, the least trustworthy); with one: the batch estimator."""
    for (run, path, rrd), trusted in ((saved, "case 3"), (saved_batch, "batch")):
        bp = read_blueprint(path)
        tab = first_tab(bp)
        assert tab.name.startswith(f"{trusted} and filters"), tab.name
        plots = [v for v in shown(tab) if v.kind == "TimeSeries"]
        assert [v.origin for v in plots] == [f"/errors/{n}" for n in SENSOR_ERROR_NAMES]
        for v in plots:  # every estimator is in each plot, the trusted one drawn widest
            inside = {e.rsplit("/", 1)[1] for e in rrd if e.startswith(v.origin + "/")}
            assert {"case1", "case2", "case3", "crb"} <= inside, (v.origin, inside)
            assert ("batch" in inside) == (trusted == "batch")
        [(_, [w3])] = rrd["/errors/gyro_bias_x/case3"]["SeriesLines:widths"]
        [(_, [w1])] = rrd["/errors/gyro_bias_x/case1"]["SeriesLines:widths"]
        assert (w3[0] > w1[0]) == (trusted == "case 3")
    _, _, rrd = saved
    [(_, [legend])] = rrd["/errors/legend"]["TextDocument:text"]
    assert "case 3 (to trust)" in legend[0] and "case 1 (to trust)" not in legend[0]


def test_every_plot_title_has_a_unit_and_fits_its_view(saved, tmp_path):
    """Each time-series title ends with ``[unit]`` and is at most blueprint.title_budget(width) characters
    for the view's width at 1280 and 1920 px: (width − 135 px of icon and buttons) / 7 px per character,
    measured on the 1280 × 720 screenshot (a 213 px plot showed 10 characters). At 1280 px the log
    plots are 320 px wide: 26 characters; the top row's 242 px plots: 15."""
    from ginscal.orchestrator.viz.blueprint import TITLE_CHAR_PX, TITLE_CHROME_PX, WINDOW_WIDTHS, title_budget

    assert title_budget(213) == 11 and title_budget(320) == 26  # the stated rule: (w - 135) // 7
    assert (TITLE_CHAR_PX, TITLE_CHROME_PX) == (7.0, 135.0)
    t = np.arange(0.0, 11.0)
    mc = McRecorder(RerunOptions(save=tmp_path / "mc.rrd"))
    mc.add_run(0, t, {c: {n: np.ones(11) * 1e-8 for n in SENSOR_ERROR_NAMES} for c in ("batch", "case1", "case3")},
               {c: {n: np.ones(11) * 1e-8 for n in SENSOR_ERROR_NAMES} for c in ("batch", "case1", "case3")})
    mc.finish()
    for path in (saved[1], tmp_path / "mc.rrd"):
        bp = read_blueprint(path)
        for window in WINDOW_WIDTHS:
            laid = [(v, w) for v, w in widths(bp, window) if v.kind == "TimeSeries"]
            assert len(laid) >= 11 * 2, path
            for v, w in laid:
                assert re.fullmatch(r".*\S \[[^\[\]]+\]", v.name), v.name
                assert len(v.name) <= title_budget(w), (v.name, round(w), title_budget(w))
    longest = max(len(v.name) for v, _ in widths(read_blueprint(saved[1]), 1280) if v.kind == "TimeSeries")
    assert longest == len("innovation, position [arcsec]")  # the titles checked are the real, long ones


@pytest.mark.skipif(not HAS_FILTER, reason="needs the CalibrationFilter")
def test_log_magnitude_series_are_log10_of_the_error_and_sigma(saved_batch):
    """/errors/<sensor>/<filter> = [log10 |x̂ − x|, log10 σ] in the display unit, finite where x̂ ≠ x."""
    run, _, rrd = saved_batch
    k = 137  # a sampled time
    for name in SENSOR_ERROR_NAMES:
        unit = DISPLAY_UNITS[display.sensor_display_unit(name)].factor
        for f in ("case1", "case2", "case3"):
            t, v = series(rrd, f"/errors/{name}/{f}")
            v = np.array(v)
            assert np.array_equal(t, run.time) and v.shape == (len(t), 2)
            error = run.column(f"{f}.est_{name}") - SENSOR_ERRORS[name]
            sigma = run.column(f"{f}.sigma_{name}")
            assert np.all(np.isfinite(v[error != 0, 0])) and np.all(np.isfinite(v[:, 1]))
            assert v[k, 0] == pytest.approx(np.log10(abs(error[k]) / unit), abs=1e-12)
            assert v[k, 1] == pytest.approx(np.log10(sigma[k] / unit), abs=1e-12)
            _, lin = series(rrd, f"/filters/{f}/sensor/{name}")  # the same as the linear plot's, logged there
            lin = np.array(lin)
            assert 10 ** v[k, 0] == pytest.approx(abs(lin[k, 0] - lin[k, 3]), rel=1e-9)
            assert 10 ** v[k, 1] == pytest.approx(lin[k, 1] - lin[k, 0], rel=1e-9)
        tb, (vb,) = series(rrd, f"/errors/{name}/batch")  # the batch estimator: points at the final time
        assert tb[-1] == run.time[-1]
        e = WithBatch.finals[name] / unit
        assert vb == pytest.approx([np.log10(abs(e)), np.log10(2 * abs(e))], abs=1e-9)
        tc, c = series(rrd, f"/errors/{name}/crb")  # the Cramér–Rao bound, decreasing from the prior
        c = np.array(c)[:, 0]
        assert np.array_equal(tc, run.time) and np.all(np.isfinite(c)) and np.all(np.diff(c) <= 1e-12)


def test_the_default_view_shows_the_tilt_and_gins_minus_true(saved):
    run, path, rrd = saved
    views = shown(read_blueprint(path))
    origins = [v.origin for v in views if v.kind == "TimeSeries"]
    assert origins[:5] == ["/attitude/tilt", "/nav_error/latitude", "/nav_error/longitude",
                           "/nav_error/v_north", "/nav_error/v_east"]
    assert "Schuler tilt [deg]" in [v.name for v in views]
    _, tilt = series(rrd, "/attitude/tilt")
    assert np.array(tilt).max() > 0.01  # the Schuler tilt has grown: the view is not empty
    assert "/platform3d" not in origins  # the 3-D view is one tab further


@pytest.mark.skipif(not HAS_FILTER, reason="components/estimation/filters.py (CalibrationFilter) does not exist yet")
def test_the_mc_blueprint_shows_log10_rms_sigma_and_bound(tmp_path):
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 101.0)
    cases = ("case1", "case3")
    path = tmp_path / "mc.rrd"
    rec = McRecorder(RerunOptions(save=path))
    errors = []
    for k in range(4):
        e = {c: {n: rng.normal(size=t.size) * 1e-6 * np.exp(-t / 30) for n in SENSOR_ERROR_NAMES} for c in cases}
        errors.append(e)
        rec.add_run(k, t, e, {c: {n: np.full(t.size, 1e-6) * np.exp(-t / 30) for n in SENSOR_ERROR_NAMES}
                              for c in cases})
    bound = {"case3": {n: np.full(t.size, 5e-7) for n in SENSOR_ERROR_NAMES}}
    rec.finish(bound=bound)
    rrd = read_rrd(path)
    bp = read_blueprint(path)
    tab = first_tab(bp)
    plots = [v for v in shown(tab) if v.kind == "TimeSeries"]
    assert [v.origin for v in plots] == [f"/mc_log/{n}" for n in SENSOR_ERROR_NAMES]
    assert all(v.name.startswith("log10 RMS δ") for v in plots)
    name = "mass_unbalance_iy"
    unit = DISPLAY_UNITS["deg/h/g"].factor
    rms = np.sqrt(sum(x["case3"][name] ** 2 for x in errors) / 4)
    _, v = series(rrd, f"/mc_log/{name}/case3")
    v = np.array(v)
    assert np.allclose(v[:, 0], np.log10(rms / unit), rtol=0, atol=1e-12)
    assert np.allclose(v[:, 1], np.log10(1e-6 * np.exp(-t / 30) / unit), rtol=0, atol=1e-12)
    assert v[0, 1] - v[-1, 1] == pytest.approx(100 / 30 / np.log(10))  # decays over decades, not flat
    _, b = series(rrd, f"/mc_log/{name}/crb")
    assert np.allclose(np.array(b)[:, 0], np.log10(5e-7 / unit), rtol=0, atol=1e-12)
    assert [x[1][0][0] for x in rrd[f"/mc_log/{name}/crb"]["SeriesLines:names"]] == ["CRB σ (case3)"]
    assert first_tab(bp).name.startswith("all cases")
