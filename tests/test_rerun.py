"""Rerun visualisation: recordings read back, a live viewer, the default blueprint rendered.

The run is real: the direct models (GinsPlatform, TrueModel and one
CalibrationFilter per case) are stepped here in Jacobi order (DESIGN.md §5)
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

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from ginscal.components import MODELS
from ginscal.components.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from ginscal.components.transform import tilt_angle
from ginscal.orchestrator import rerun_views as views
from ginscal.orchestrator.rerun_mc import McRecorder
from ginscal.orchestrator.rerun_sink import (RerunOptionError, RerunOptions, RerunSink,
                                             add_rerun_arguments, sinks_from_args)

try:
    from ginscal.orchestrator.sinks import RunInfo
except ImportError:  # stand-in with the fields the master's RunInfo has
    @dataclass(frozen=True)
    class RunInfo:
        scenario_name: str
        run_index: int
        t0: float
        step: float
        n_steps: int
        instances: dict
        parameters: dict
        columns: tuple
        units: tuple

HAS_FILTER = "CalibrationFilter" in MODELS
RERUN_CLI = str(Path(sys.executable).with_name("rerun"))
BLOCK_STEPS = 100

# Table 1 one-sigma values with alternating signs: every coefficient non-zero.
SENSOR_ERRORS = {n: (-1) ** i * getattr(TABLE1_SIGMA, n) for i, n in enumerate(SENSOR_ERROR_NAMES)}
FILTER_INPUTS = {**{f"gins_{v}": ("gins", v) for v in views.NAV_VARIABLES},
                 **{f"ref_{v}": ("truth", v) for v in (*views.NAV_VARIABLES, "q0", "q1", "q2", "q3",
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
                raise RuntimeError("Rerun viewer did not listen within {timeout} s")

    def stop(self, sig=None) -> None:
        import signal
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, sig or signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)


def check_run_recorded(run: DirectRun, rrd: dict, tilt_exaggeration: float = views.DEFAULT_TILT_EXAGGERATION):
    """Every per-row entity of the plan has n_steps + 1 samples equal to what was fed."""
    plan = views.plan_run(run.info, tilt_exaggeration)
    assert plan.series, "nothing planned"
    for s in plan.series:
        t, vals = series(rrd, s.path)
        assert np.array_equal(t, run.time), s.path  # exactly one sample per recorded row
        assert np.array_equal(np.array(vals), s.compute(run.values)), s.path
    for p in plan.platforms:
        t, q = series(rrd, f"/platform3d/{p.instance}/body", "Transform3D:quaternion")
        assert len(t) == run.info.n_steps + 1
        logged = np.array([row[0] for row in q])  # float32, x y z w
        expected = views.xyzw(views.exaggerate_tilt(run.values[:, list(p.quaternion)], tilt_exaggeration))
        assert np.array_equal(logged, expected.astype(np.float32)), p.instance
        t, pos = series(rrd, f"/map/{p.instance}/position", "GeoPoints:positions")
        assert np.array_equal(np.array([row[0] for row in pos]), np.degrees(run.values[:, list(p.position)]))
        t, labels = series(rrd, f"/platform3d/{p.instance}/label", "Points3D:labels")
        assert len(labels) == run.info.n_steps + 1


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
    k = views.DEFAULT_TILT_EXAGGERATION
    assert run.column("gins.tilt").max() > 0.01  # the test is not vacuous: the platform has tilted
    assert np.allclose(tilt_shown, k * run.column("gins.tilt"), rtol=0, atol=2e-6)  # float32 rounding


def test_exaggerate_tilt_scales_tilt_and_keeps_twist():
    rng = np.random.default_rng(5)
    axes = rng.normal(size=(200, 3))
    axes[:, 2] *= 0.3
    angles = rng.uniform(0.0, 0.2, size=200)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    q = np.column_stack([np.cos(angles / 2), np.sin(angles / 2)[:, None] * axes])
    assert np.allclose(views.exaggerate_tilt(q, 1.0), q, rtol=0, atol=1e-15)
    q7 = views.exaggerate_tilt(q, 7.0)
    assert np.allclose(np.linalg.norm(q7, axis=1), 1.0, atol=1e-15)
    assert np.allclose([tilt_angle(a) for a in q7], [7.0 * tilt_angle(a) for a in q], rtol=1e-12, atol=1e-15)
    twist = q[:, [0, 3]] / np.linalg.norm(q[:, [0, 3]], axis=1, keepdims=True)
    twist7 = q7[:, [0, 3]] / np.linalg.norm(q7[:, [0, 3]], axis=1, keepdims=True)
    assert np.allclose(twist7, twist, atol=1e-12)


def test_actual_attitude_error_recovers_a_small_rotation():
    """C(q_G) = (I + [ε×]) C(q_T) for q_G = [1, ε/2] ⊗ q_T: ε comes back to second order."""
    from ginscal.components.transform import normalize, quat_product
    eps = np.array([2e-5, -3e-5, 5e-5])
    qt = normalize(np.array([0.99, 0.05, -0.03, 0.1]))
    qg = normalize(quat_product(np.array([1.0, *(eps / 2)]), qt))
    got = views.actual_attitude_error(qg[None], qt[None], views.EULER_ERRORS)[0]
    assert np.allclose(got, eps, rtol=0, atol=1e-12)  # |ε|² ~ 4e-9 rad, the neglected order, times ε
    assert np.allclose(views.actual_attitude_error(qg[None], qt[None], views.QUATERNION_ERRORS)[0], qg - qt)


def test_event_log_and_blueprint(saved):
    run, path, rrd = saved
    t, texts = series(rrd, "/events", "TextLog:text")
    _, levels = series(rrd, "/events", "TextLog:level")
    lines = [x[0] for x in texts]
    assert lines[0].startswith("start: scenario rerun_test") and "injection at t0" in lines[1]
    assert "δV_E = -1500 ft/s" in lines[1]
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


def test_live_streaming_to_a_headless_viewer_saves_the_full_run(tmp_path):
    out, also = tmp_path / "live.rrd", tmp_path / "also.rrd"
    viewer = Viewer(tmp_path / "home", "--save", str(out))
    try:
        run = drive(300, [RerunSink(RerunOptions(connect=viewer.url, save=also, flush_interval=0.0))])
        path = "/attitude/tilt"
        deadline = time.monotonic() + 30.0
        while True:  # the viewer writes as data arrives: wait (bounded) for the last row
            try:
                with _quiet():
                    rows = series(read_rrd(out), path)[0]
                if len(rows) == len(run.time):
                    break
            except (AssertionError, OSError, ValueError):
                pass
            assert time.monotonic() < deadline, f"viewer saved only part of the run to {out}"
            time.sleep(0.2)
    finally:
        viewer.stop()
    with _quiet():
        check_run_recorded(run, read_rrd(out))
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
        assert said and f"rerun+http%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy" in said[0] and f":{web}/" in said[0]
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
            assert page.status == 200 and b"rerun" in page.read().lower()
        out = tmp_path / "served.rrd"  # a late client still gets the whole run from the server's buffer
        client = subprocess.run([RERUN_CLI, "rrd", "download", "--help"], capture_output=True)
        viewer = Viewer(tmp_path / "home", "--save", str(out), "--connect", f"rerun+http://127.0.0.1:{grpc}/proxy")
        try:
            deadline = time.monotonic() + 30.0
            while True:
                try:
                    with _quiet():
                        if len(series(read_rrd(out), "/attitude/tilt")[0]) == len(run.time):
                            break
                except (AssertionError, OSError, ValueError):
                    pass
                assert time.monotonic() < deadline, "the served run did not reach a late viewer"
                time.sleep(0.2)
        finally:
            viewer.stop()
    finally:
        sink.close()
