"""Unhappy paths through the real command (docs/guarantees.md): viewers, big batches, Ctrl-C, clusters, hosts."""
import csv
import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
import yaml

from ginscal.components import MODELS
from ginscal.orchestrator import cli
from ginscal.orchestrator.export import ssp, ssp_check
from ginscal.orchestrator.montecarlo.execution import IN_FLIGHT_PER_WORKER, run_on_dask
from ginscal.orchestrator.montecarlo.runs import RUNS_DIR, scan_runs
from ginscal.orchestrator.montecarlo.worker import BatchJob
from ginscal.orchestrator.montecarlo.summary import SUMMARY_CSV
from ginscal.orchestrator.results import SIGNALS, read_signals
from ginscal.orchestrator.scenario import load_scenario
from ginscal.orchestrator.viz.options import viewer_listening

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
TRUE_MODEL = ROOT / "scenarios" / "paper_true_model.yaml"
CTRL_C_PROMISE = 2.0
"""Seconds within which Ctrl-C ends `ginscal mc` (issue 12, docs/guarantees.md)."""


def shortened(source: Path, folder: Path, stop: float, name: str | None = None) -> Path:
    data = yaml.safe_load(source.read_text())
    data["time"]["stop"] = f"{stop:g} s"
    if name:
        data["name"] = name
    path = folder / f"{name or source.stem}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def free_port() -> int:
    """A local TCP port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ginscal(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "ginscal", *map(str, args)], capture_output=True, text=True,
                          timeout=300, **kwargs)


def group_alive(pgid: int) -> list[int]:
    """The processes of group ``pgid`` that are running (not zombies waiting to be reaped)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(") ", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            alive.append(int(stat.parent.name))
    return alive


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.replace("\r", "\n").splitlines() if line.startswith("ginscal: ")]


# --------------------------------------------------------------------------- Rerun viewer

def test_viewer_probe_sees_a_listening_port_and_not_a_closed_one():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        assert viewer_listening(f"rerun+http://127.0.0.1:{server.getsockname()[1]}/proxy")
    assert not viewer_listening(f"rerun+http://127.0.0.1:{free_port()}/proxy")


def test_rerun_connect_without_a_viewer_warns_once_and_the_run_keeps_its_files(tmp_path):
    scenario = shortened(TRUE_MODEL, tmp_path, 30.0)
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    started = time.monotonic()
    child = ginscal("run", scenario, "-o", tmp_path / "out", "--backend", "direct", "--rerun-connect", url)
    elapsed = time.monotonic() - started
    assert child.returncode == 0, child.stderr
    lines = child.stderr.replace("\r", "\n").splitlines()
    assert error_lines(child.stderr) == [f"ginscal: warning: no Rerun viewer answers at {url} (within 1 s): "
                                         f"running without streaming to it; start one with `rerun` first"]
    assert all(line.startswith(("ginscal: ", "paper_true_model: ")) for line in lines if line), child.stderr
    assert read_signals(tmp_path / "out" / SIGNALS).time[-1] == 30.0
    assert elapsed < 10.0, f"the probe must not wait like Rerun's own retries ({elapsed:.1f} s)"


# --------------------------------------------------------------------------- big batches, Ctrl-C

@pytest.fixture(scope="module")
def mc_scenario(tmp_path_factory) -> Path:
    return shortened(PAPER, tmp_path_factory.mktemp("scenario"), 100.0, "mc_unhappy")


def test_ctrl_c_on_a_huge_batch_stops_at_once_and_says_how_to_resume(mc_scenario, tmp_path):
    """100 000 runs: the first runs finish at once (bounded submission); Ctrl-C to the whole terminal
    process group ends it within 2 s, exit 130, no traceback, one line with the count and the command."""
    out = tmp_path / "batch"
    started = time.monotonic()
    child = subprocess.Popen([sys.executable, "-m", "ginscal", "mc", str(mc_scenario), "--runs", "100000",
                              "--workers", "2", "--backend", "direct", "-o", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        while len(scan_runs(out / RUNS_DIR).finished) < 3:
            assert child.poll() is None, child.communicate()[1]
            assert time.monotonic() - started < 60, "no run finished within 60 s"
            time.sleep(0.02)
        first_runs = time.monotonic() - started
        os.killpg(child.pid, signal.SIGINT)  # as a terminal's Ctrl-C: parent and workers alike
        interrupted = time.monotonic()
        stdout, stderr = child.communicate(timeout=60)
        stopped = time.monotonic() - interrupted
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    saved = len(scan_runs(out / RUNS_DIR).finished)
    assert child.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    other = [line for line in stderr.replace("\r", "\n").splitlines() if line and not line.startswith(("runs ", "ginscal: "))]
    assert other == [], "lines that are neither the progress line nor ginscal's"
    assert error_lines(stderr) == [
        f"ginscal: error: batch stopped by Ctrl-C: {saved} of 100000 runs saved; "
        f"`ginscal mc {mc_scenario} -o {out} --resume --backend direct` continues the batch"]
    assert stopped < CTRL_C_PROMISE, f"Ctrl-C took {stopped:.2f} s"
    assert first_runs < 30, f"the first runs took {first_runs:.1f} s to finish"
    assert not [p for p in (out / RUNS_DIR).iterdir() if p.name.startswith(".")], "temporary files left"
    deadline = time.monotonic() + 10
    while group_alive(child.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not group_alive(child.pid), "worker processes outlived the stopped batch"


def interrupt_when(argv: list[str], ready, timeout: float = 120) -> tuple[subprocess.Popen, str, str, float]:
    """`ginscal ARGV` in a session of its own, Ctrl-C to its whole process group (as a terminal's) once
    ``ready()``; (the ended child, stdout, stderr, seconds from the Ctrl-C to its end)."""
    started = time.monotonic()
    child = subprocess.Popen([sys.executable, "-m", "ginscal", *map(str, argv)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        while not ready():
            assert child.poll() is None, child.communicate()[1]
            assert time.monotonic() - started < timeout, f"not ready within {timeout} s"
            time.sleep(0.02)
        os.killpg(child.pid, signal.SIGINT)
        interrupted = time.monotonic()
        stdout, stderr = child.communicate(timeout=60)
        stopped = time.monotonic() - interrupted
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    deadline = time.monotonic() + 10
    while group_alive(child.pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not group_alive(child.pid), "worker or drawing processes outlived the stopped batches"
    return child, stdout, stderr, stopped


def saved_in(*folders: Path) -> int:
    return sum(len(scan_runs(folder / RUNS_DIR).finished) for folder in folders)


def assert_stopped_cleanly(child, stderr: str, stopped: float, line: str) -> None:
    assert child.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert "Exception ignored" not in stderr and "Dask Worker process" not in stderr, stderr
    other = [x for x in stderr.replace("\r", "\n").splitlines()
             if x and not x.startswith(("runs ", "ginscal: ", "[", "2 batches"))]
    assert other == [], f"lines that are neither progress nor ginscal's: {other}"
    assert error_lines(stderr) == [line], stderr
    assert stopped < CTRL_C_PROMISE, f"Ctrl-C took {stopped:.2f} s"


SWEEP = "sweep.product.parameters.v0_east=[-250 ft/s, -1000 ft/s]"


def test_ctrl_c_on_a_sweep_stops_at_once_and_says_how_to_resume(mc_scenario, tmp_path):
    """A 2-point sweep on one local cluster, Ctrl-C while the second point runs (the first's batch, summary
    and figures done): exit 130 within 2 s, no worker traceback, one line with the runs saved over both
    points and the command that continues them (with its --set)."""
    out = tmp_path / "sweep"
    child, _, stderr, stopped = interrupt_when(
        ["mc", mc_scenario, "--set", SWEEP, "--runs", "60", "--workers", "2", "--backend", "direct", "-o", out],
        lambda: len(scan_runs(out / "point-001" / RUNS_DIR).finished) >= 3)
    saved = saved_in(out / "point-000", out / "point-001")
    assert len(scan_runs(out / "point-000" / RUNS_DIR).finished) == 60
    command = shlex.join(["ginscal", "mc", str(mc_scenario), "-o", str(out), "--resume", "--runs", "60",
                          "--set", SWEEP, "--backend", "direct"])
    assert_stopped_cleanly(child, stderr, stopped, f"ginscal: error: batch stopped by Ctrl-C: {saved} of 120 "
                                                   f"runs saved over 2 batches; `{command}` continues the batch")
    assert "[2/2] point-001 (v0_east=-1000 ft/s): 60 runs" in stderr, stderr


def test_ctrl_c_on_several_files_stops_at_once_and_says_how_to_resume(mc_scenario, tmp_path):
    """Two scenario files, Ctrl-C while the first runs: the same line, naming the runs of both files."""
    a, b = (shortened(mc_scenario, tmp_path, 100.0, name) for name in ("a", "b"))
    out = tmp_path / "files"
    child, _, stderr, stopped = interrupt_when(
        ["mc", a, b, "--runs", "1000", "--workers", "2", "--backend", "direct", "-o", out],
        lambda: len(scan_runs(out / "a" / RUNS_DIR).finished) >= 3)
    saved = saved_in(out / "a", out / "b")
    command = shlex.join(["ginscal", "mc", str(a), str(b), "-o", str(out), "--resume", "--runs", "1000",
                          "--backend", "direct"])
    assert_stopped_cleanly(child, stderr, stopped, f"ginscal: error: batch stopped by Ctrl-C: {saved} of 2000 "
                                                   f"runs saved over 2 batches; `{command}` continues the batch")


DROPPED_STOP = r"""
import gc, signal, threading, time
from ginscal.orchestrator.montecarlo.execution import _stops_remembered

signal.signal(signal.SIGINT, signal.default_int_handler)  # a Python handler, as `ginscal mc` installs one
# (a shell starts a background job with SIGINT ignored, and this process would inherit that)

def callback(phase, info):
    if phase == "start":  # to this thread itself: its sleep is interrupted and the handler runs here, at once
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
        time.sleep(0.05)  # its KeyboardInterrupt is raised here, and dropped

with _stops_remembered() as stopped:
    before = stopped()
    gc.callbacks.append(callback)
    try:
        gc.collect()
        escaped = False
    except KeyboardInterrupt:
        escaped = True
    finally:
        gc.callbacks.remove(callback)
    print(before, escaped, stopped())
"""


def test_a_stop_whose_keyboard_interrupt_python_drops_is_still_seen_by_the_batch_loop():
    """A Ctrl-C handled inside a garbage-collection callback (the Dask scheduler in the client process has
    one) raises its KeyboardInterrupt there, where Python drops it: the batch loop still sees it, and
    nothing is printed of it (the batch prints its one line). In a fresh process, as `ginscal mc` is."""
    done = subprocess.run([sys.executable, "-c", DROPPED_STOP], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "False", "True"], done.stdout  # not stopped, dropped, seen
    assert "KeyboardInterrupt" not in done.stderr, done.stderr


def test_submission_is_bounded_whatever_the_batch_size(mc_scenario):
    """100 000 runs on one worker: while the first is handed back, at most a window of tasks exists."""
    from distributed import default_client

    job = BatchJob(load_scenario(mc_scenario), "direct", "unhappy", 10.0)
    outcomes = run_on_dask(job, list(range(100000)), workers=1, scheduler=None, retries=0)
    try:
        first = next(outcomes)
        in_flight = len(default_client().futures)
    finally:
        outcomes.close()
    assert first.run_index == 0 and first.record.ok
    assert in_flight <= IN_FLIGHT_PER_WORKER + 1, in_flight  # the window and the one being handed back


def test_sigterm_on_a_batch_is_143_with_the_same_line(mc_scenario, tmp_path):
    out = tmp_path / "batch"
    child = subprocess.Popen([sys.executable, "-m", "ginscal", "mc", str(mc_scenario), "--runs", "1000",
                              "--workers", "0", "--backend", "direct", "-o", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not scan_runs(out / RUNS_DIR).finished and time.monotonic() < deadline and child.poll() is None:
        time.sleep(0.02)
    child.send_signal(signal.SIGTERM)
    _, stderr = child.communicate(timeout=60)
    saved = len(scan_runs(out / RUNS_DIR).finished)
    assert child.returncode == 143 and saved >= 1, stderr
    assert error_lines(stderr) == [f"ginscal: error: batch stopped by SIGTERM: {saved} of 1000 runs saved; "
                                   f"`ginscal mc {mc_scenario} -o {out} --resume --backend direct` "
                                   f"continues the batch"]


def test_dry_run_estimates_time_and_disk_and_runs_nothing(mc_scenario, tmp_path, capsys):
    out = tmp_path / "batch"
    assert cli.main(["mc", str(mc_scenario), "--runs", "100000", "--workers", "4", "--backend", "direct",
                     "-o", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert not out.exists()
    assert text.startswith("dry run: 100000 of 100000 runs to run (0 already in")
    assert "on 4 worker processes" in text and "timed probe runs of 100 steps" in text and "None" not in text
    per_run = float(text.split("MB of run files")[1].split("(")[1].split(" kB per run")[0]) * 1e3
    disk = float(text.split("disk: about ")[1].split(" MB")[0]) * 1e6
    assert disk == pytest.approx(100000 * per_run, rel=1e-2)  # both printed to 3 digits


def test_dry_run_of_several_files_or_a_sweep_prints_each_batch_and_the_sum(mc_scenario, tmp_path, capsys):
    out = tmp_path / "batches"
    a, b = (shortened(mc_scenario, tmp_path, 100.0, name) for name in ("a", "b"))
    sweep = ["--set", "sweep.product.parameters.v0_east=[-250 ft/s, -500 ft/s]"]
    for argv, labels in (([str(a), str(b)], ["a", "b"]),
                         ([str(mc_scenario), *sweep], ["point-000 (v0_east=-250 ft/s)", "point-001 (v0_east=-500 ft/s)"])):
        assert cli.main(["mc", *argv, "--runs", "3", "--backend", "direct", "-o", str(out), "--dry-run"]) == 0
        captured = capsys.readouterr()
        lines = captured.out.splitlines()
        assert not out.exists() and "None" not in captured.out + captured.err
        assert lines[0].startswith("dry run: 2 batches (2 runnable)")
        assert [line.split(":")[0].strip() for line in lines[1:3]] == labels
        assert all(": 3 of 3 runs to run, 100 steps; about " in line for line in lines[1:3]), lines
        walls = [float(line.split("about ")[1].split(" s wall")[0]) for line in lines[1:3]]
        disks = [float(line.split("wall")[1].split("), ")[1].split(" MB")[0]) for line in lines[1:3]]
        assert lines[3].startswith("total: 6 of 6 runs to run, about ") and len(lines) == 4, lines
        assert " wall on " in lines[3] and "worker process" in lines[3]
        total_wall = float(lines[3].split("about ")[1].split(" s wall")[0])
        total_disk = float(lines[3].split("wall")[1].split("about ")[1].split(" MB")[0])
        assert total_wall == pytest.approx(sum(walls), abs=0.15)  # printed to 0.1 s
        assert total_disk == pytest.approx(sum(disks), rel=0.01)


def test_dry_run_without_workers_or_scheduler_names_the_local_workers_not_none(mc_scenario, tmp_path, capsys):
    assert cli.main(["mc", str(mc_scenario), "--runs", "10", "--backend", "direct", "-o", str(tmp_path / "b"),
                     "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "None" not in text
    cores = os.cpu_count() or 1
    assert f"on {cores} worker process{'es' if cores > 1 else ''} (" in text


def test_dry_run_estimate_is_within_a_factor_2_of_the_real_batch(tmp_path, capsys):
    """The probes' estimate of a small in-process batch against the wall time of its runs (both measured
    here: a ratio). 2000 steps: the probes (1000 steps) are scaled, and the batch holds a first, a second
    (gain sequences built) and steady runs, as a worker's."""
    scenario = shortened(PAPER, tmp_path, 2000.0, "dry_2000")
    out = tmp_path / "batch"
    argv = ["mc", str(scenario), "--runs", "5", "--workers", "0", "--backend", "direct", "-o", str(out)]
    assert cli.main([*argv, "--dry-run"]) == 0
    estimate = capsys.readouterr().out
    assert "None" not in estimate and "in this process" in estimate
    assert cli.main([*argv, "--no-figures"]) == 0
    measured = float(capsys.readouterr().out.split(" s wall time")[0].rsplit(" in ", 1)[1])  # the runs, no summary
    seconds = float(estimate.split("time: about ")[1].split(" s wall")[0])
    assert measured / 2 < seconds < measured * 2, (seconds, measured)
    size = sum(p.stat().st_size for p in (out / RUNS_DIR).iterdir())
    disk = float(estimate.split("disk: about ")[1].split(" MB")[0]) * 1e6
    assert abs(size - disk) < 0.1 * size, (size, disk)  # the probe's file sizes scaled to the rows kept


def test_resume_with_fewer_runs_is_refused_and_more_extends_the_batch(mc_scenario, tmp_path, capsys):
    out = tmp_path / "batch"
    base = ["mc", str(mc_scenario), "--workers", "0", "--backend", "direct", "-o", str(out)]
    assert cli.main([*base, "--runs", "3"]) == 0
    summary = (out / SUMMARY_CSV).read_bytes()
    capsys.readouterr()
    assert cli.main([*base, "--resume", "--runs", "2"]) == 2
    err = capsys.readouterr().err
    assert err == (f"ginscal: error: {out} holds a batch of 3 runs: --runs 2 would replace its summary by one of "
                   f"runs 0-1 only; resume with --runs 3 (or more, to extend it), or without --runs\n")
    assert (out / SUMMARY_CSV).read_bytes() == summary
    assert cli.main([*base, "--resume", "--runs", "4"]) == 0
    assert sorted(scan_runs(out / RUNS_DIR).finished) == [0, 1, 2, 3]
    assert json.loads((out / "batch.json").read_text())["runs"] == 4


def test_an_unreachable_scheduler_is_exit_2_within_the_timeout(mc_scenario, tmp_path):
    out = tmp_path / "batch"
    address = f"tcp://127.0.0.1:{free_port()}"
    started = time.monotonic()
    child = ginscal("mc", mc_scenario, "--runs", "2", "--scheduler", address, "--scheduler-timeout", "1",
                    "--backend", "direct", "-o", out)
    elapsed = time.monotonic() - started
    assert child.returncode == 2, child.stderr
    lines = error_lines(child.stderr)
    assert len(lines) == 1 and lines[0].startswith(
        f"ginscal: error: cannot reach the Dask scheduler {address} within 1 s (--scheduler-timeout)"), child.stderr
    assert "Traceback" not in child.stderr
    assert elapsed < 15, f"{elapsed:.1f} s (1 s timeout, the rest is start-up)"
    assert not (out / "batch.json").exists(), "a batch that never started must not need --resume"


class Lines:
    """The lines a child writes to a pipe, gathered by a thread, waited for by content."""

    def __init__(self, stream):
        import threading

        self.lines: list[str] = []
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text: str, child, timeout: float = 120, count: int = 1) -> float:
        """Seconds until ``count`` lines holding ``text`` came (AssertionError if the child ends first)."""
        started = time.monotonic()
        while sum(text in line for line in self.lines) < count:
            assert child.poll() is None or self.thread.is_alive(), "\n".join(self.lines)
            assert time.monotonic() - started < timeout, f"no {text!r} within {timeout} s: " + "\n".join(self.lines)
            time.sleep(0.02)
        return time.monotonic() - started


def dask_process(*args: str) -> subprocess.Popen:
    """`dask ARGS` (the scheduler or a worker of this environment), loopback only."""
    return subprocess.Popen([str(Path(sys.executable).with_name("dask")), *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def test_a_scheduler_without_workers_is_said_at_once_and_a_dying_worker_too(mc_scenario, tmp_path):
    """A real `dask scheduler` with no worker: the batch says so within seconds and waits; a worker started
    then runs it; that worker killed mid-batch is one line naming its runs re-queued; the batch waits again,
    a second worker joins (one line) and finishes it, exit 0, every run saved."""
    address = f"tcp://127.0.0.1:{free_port()}"
    port = address.rsplit(":", 1)[1]
    out = tmp_path / "batch"
    processes = [dask_process("scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard")]
    worker = ["worker", address, "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny", "--no-dashboard"]
    try:
        started = time.monotonic()
        child = subprocess.Popen([sys.executable, "-m", "ginscal", "mc", str(mc_scenario), "--runs", "12",
                                  "--scheduler", address, "--scheduler-timeout", "30", "--backend", "direct",
                                  "-o", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 start_new_session=True)
        processes.append(child)
        err = Lines(child.stderr)
        waiting = f"ginscal: waiting for workers: the scheduler at {address} has none (start one with: dask worker {address})"
        err.wait_for(waiting, child)
        said = time.monotonic() - started
        processes.append(dask_process(*worker))
        first = processes[-1]
        while len(scan_runs(out / RUNS_DIR).finished) < 2:
            assert child.poll() is None, "\n".join(err.lines)
            time.sleep(0.02)
        first.kill()  # SIGKILL mid-batch: its runs in flight are Dask's to reschedule
        err.wait_for("ginscal: warning: worker ", child)
        died = next(line for line in err.lines if line.startswith("ginscal: warning: worker "))
        assert " died mid-batch with run" in died and "re-queued (attempt 2 of 3), once a worker joins" in died, died
        err.wait_for(waiting, child, count=2)  # no worker left: said again
        processes.append(dask_process(*worker))
        err.wait_for(f"joined the scheduler at {address}: running", child, count=2)
        stdout = child.stdout.read()
        assert child.wait(timeout=120) == 0, "\n".join(err.lines)
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
    assert sorted(scan_runs(out / RUNS_DIR).finished) == list(range(12))
    assert "12 of 12 runs finished" in stdout
    assert said < 15, f"the missing workers were said {said:.1f} s after the start (import, connect, 1 s grace)"
    ours = [line for line in err.lines if line.startswith("ginscal: ")]
    assert [line.split(" ")[1] for line in ours] == ["waiting", "worker", "warning:", "waiting", "worker"], ours
    assert "Traceback" not in "\n".join(err.lines)


# --------------------------------------------------------------------------- export-ssp

def test_export_ssp_defaults_to_run_index_0_like_ginscal_run(tmp_path, built_fmus, capsys):
    scenario_file = shortened(PAPER, tmp_path, 12.0)
    scenario = load_scenario(scenario_file)
    assert cli.main(["export-ssp", str(scenario_file), "-o", str(tmp_path / "default.ssp")]) == 0
    assert cli.main(["export-ssp", str(scenario_file), "-o", str(tmp_path / "k2.ssp"), "--run-index", "2"]) == 0
    assert cli.main(["export-ssp", str(scenario_file), "-o", str(tmp_path / "old.ssp"), "--run", "2"]) == 0
    default = ssp_check.read_parameter_sets(tmp_path / "default.ssp")[ssp.parameter_set_name(scenario, 0)]
    flat = {(i, n): v for i, values in scenario.cosim_only().resolved_parameters(0).items() for n, v in values.items()}
    assert default == flat  # what `ginscal run` (--run-index 0 by default) uses
    drawn = scenario.drawn(0)
    assert drawn and all(default[key] == value != 0.0 for key, value in drawn.items())
    k2 = ssp_check.read_parameter_sets(tmp_path / "k2.ssp")
    assert k2 == ssp_check.read_parameter_sets(tmp_path / "old.ssp")
    assert k2[ssp.parameter_set_name(scenario, 2)] != default
    assert cli.main(["export-ssp", str(scenario_file), "-o", str(tmp_path / "x.ssp"), "--run-index", "-1"]) == 2


# --------------------------------------------------------------------------- FMUs in other hosts

REQUIRED = [v.name for v in MODELS["CalibrationFilter"].of_causality("input") if v.required]


def filter_log(fmu: Path, start_values: dict) -> list[tuple[int, str]]:
    messages = []

    def logger(component, instance, status, category, message):
        messages.append((status, message.decode()))

    fmpy.simulate_fmu(str(fmu), stop_time=3.0, step_size=1.0, start_values=start_values, logger=logger,
                      debug_logging=True)
    return [(status, text) for status, text in messages if "required inputs" in text]


def test_a_filter_whose_inputs_are_never_set_warns_through_the_fmi_logger(built_fmus):
    fmu = built_fmus["CalibrationFilter"]
    assert set(REQUIRED) == set(MODELS["CalibrationFilter"].input_names()) - {"ref_f_z"}
    assert filter_log(fmu, {}) == [(1, "CalibrationFilter at t = 0 s: required inputs never set since "
                                       "instantiation, running on their start values (placeholders): "
                                       + ", ".join(REQUIRED))]  # one message, fmi2Warning
    starts = {v.name: v.start for v in MODELS["CalibrationFilter"].of_causality("input")}
    some = {name: starts[name] for name in REQUIRED[:8]}
    assert filter_log(fmu, some) == [(1, "CalibrationFilter at t = 0 s: required inputs never set since "
                                         "instantiation, running on their start values (placeholders): "
                                         + ", ".join(REQUIRED[8:]))]
    assert filter_log(fmu, {name: starts[name] for name in REQUIRED}) == []


def test_ginscal_run_connects_every_filter_input_so_no_fmu_warns(tmp_path, built_fmus):
    child = ginscal("run", shortened(PAPER, tmp_path, 5.0), "-o", tmp_path / "out")
    assert child.returncode == 0, child.stderr
    assert error_lines(child.stderr) == [], child.stderr


def test_the_fmus_ship_only_the_platform_the_loader_covers(built_fmus):
    for name, fmu in built_fmus.items():
        with zipfile.ZipFile(fmu) as z:
            binaries = sorted(n for n in z.namelist() if n.startswith("binaries/") and not n.endswith("/"))
        assert binaries == [f"binaries/linux64/{name}.pythonfmu.so", f"binaries/linux64/{name}.so"], binaries


def test_the_fmpy_command_line_of_docs_hosts_reproduces_ginscal_run(tmp_path, built_fmus):
    """docs/hosts.md: `fmpy simulate GinsPlatform.fmu --step-size 1 --start-values ...` gives ginscal run's GINS."""
    scenario_file = shortened(TRUE_MODEL, tmp_path, 20.0)
    parameters = load_scenario(scenario_file).instances["gins"].parameters
    start_values = [str(w) for name, value in parameters.items() for w in (name, repr(value))]
    fmpy_cli = Path(sys.executable).with_name("fmpy")
    done = subprocess.run([str(fmpy_cli), "simulate", str(built_fmus["GinsPlatform"]), "--stop-time", "20",
                           "--step-size", "1", "--start-values", *start_values,
                           "--output-file", str(tmp_path / "gins.csv")], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert ginscal("run", scenario_file, "-o", tmp_path / "out").returncode == 0
    with open(tmp_path / "gins.csv", newline="") as f:
        rows = list(csv.reader(f))
    header, table = rows[0], np.array(rows[1:], dtype=float)
    ours = read_signals(tmp_path / "out" / SIGNALS)
    np.testing.assert_array_equal(table[:, 0], ours.time)  # 1 s steps, not fmpy's default
    for j, name in enumerate(header[1:], start=1):
        np.testing.assert_array_equal(table[:, j], ours.values[:, ours.columns.index(f"gins.{name}")], err_msg=name)


def _interrupted_in_a_compiled_call():
    """What Python raises when a signal handler's KeyboardInterrupt lands while a compiled call returns."""
    try:
        raise KeyboardInterrupt
    except KeyboardInterrupt as stop:
        raise SystemError("CPUDispatcher(<function ins_rk4>) returned a result with an exception set") from stop


class _InterruptedTruth(MODELS["TrueModel"]):
    def do_step(self, t, h):
        if t >= 3.0:
            _interrupted_in_a_compiled_call()
        super().do_step(t, h)


@pytest.mark.parametrize("path", ["simulate", "direct"])
def test_a_stop_inside_a_compiled_call_is_a_stop_not_a_failed_run(path):
    """A SIGTERM or Ctrl-C whose KeyboardInterrupt Python reports as a SystemError caused by it (seen in a
    batch with --workers 0) stops the run: KeyboardInterrupt, not a model failure that the batch would
    record and go on from."""
    from ginscal.components.variables import Model
    from ginscal.orchestrator.cosim.direct import DirectInstance

    model = _InterruptedTruth()
    with pytest.raises(KeyboardInterrupt):
        if path == "simulate":
            Model.simulate(model, 0.0, 1.0, 10, np.empty((10, 0)))
        else:
            instance = object.__new__(DirectInstance)
            instance.name, instance.model = "truth", model
            for k in range(10):
                instance.do_step(float(k), 1.0)


# --------------------------------------------------------------------------- issue 24: resume, -o, estimators, small ones

V0 = "parameters.v0_east=-1000 ft/s"


def test_the_resume_hint_repeats_set_and_backend_and_following_it_completes_the_batch(mc_scenario, tmp_path):
    """SIGTERM on `mc … --set 'parameters.v0_east=-1000 ft/s'`: the hint repeats --set (shell-quoted) and
    --backend, and the command it gives, run as printed, resumes the batch (exit 0)."""
    import shlex

    out = tmp_path / "batch"
    child = subprocess.Popen([sys.executable, "-m", "ginscal", "mc", str(mc_scenario), "--runs", "3", "--set", V0,
                              "--workers", "0", "--backend", "direct", "-o", str(out)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not scan_runs(out / RUNS_DIR).finished and time.monotonic() < deadline and child.poll() is None:
        time.sleep(0.02)
    child.send_signal(signal.SIGTERM)
    _, stderr = child.communicate(timeout=60)
    assert child.returncode == 143, stderr
    hint = f"ginscal mc {mc_scenario} -o {out} --resume --set 'parameters.v0_east=-1000 ft/s' --backend direct"
    line, = error_lines(stderr)
    assert line.endswith(f"`{hint}` continues the batch"), line
    resumed = ginscal(*shlex.split(hint)[1:], "--workers", "0")
    assert resumed.returncode == 0, resumed.stderr
    assert sorted(scan_runs(out / RUNS_DIR).finished) == [0, 1, 2]


def test_the_resume_hint_repeats_the_scheduler():
    import argparse

    from ginscal.orchestrator.cli.mc import _resume_command

    args = argparse.Namespace(scenario="s.yaml", set=[V0, "time.stop=600 s"], scheduler="tcp://10.0.0.1:8786",
                              backend="record")
    assert _resume_command(args, Path("out dir")) == (
        "ginscal mc s.yaml -o 'out dir' --resume --set 'parameters.v0_east=-1000 ft/s' --set 'time.stop=600 s' "
        "--scheduler tcp://10.0.0.1:8786 --backend record")


def test_a_resume_that_differs_by_an_override_is_refused_naming_it(mc_scenario, tmp_path, capsys):
    out = tmp_path / "batch"
    base = ["mc", str(mc_scenario), "--runs", "1", "--workers", "0", "--backend", "direct", "-o", str(out)]
    assert cli.main([*base, "--set", V0]) == 0
    capsys.readouterr()
    assert cli.main([*base, "--resume"]) == 2
    assert capsys.readouterr().err == (
        f"ginscal: error: {out / 'batch.json'}: this batch was run with --set 'parameters.v0_east=-1000 ft/s'; "
        f"add it to resume, or use another -o OUTDIR\n")
    assert cli.main([*base, "--resume", "--set", V0, "--set", "time.stop=50 s"]) == 2
    assert capsys.readouterr().err == (
        f"ginscal: error: {out / 'batch.json'}: it was run without --set 'time.stop=50 s'; drop it to resume, "
        f"or use another -o OUTDIR\n")
    assert cli.main([*base, "--resume", "--set", V0]) == 0


OUTPUT_COMMANDS = {
    "run": ["run", str(TRUE_MODEL), "--backend", "direct"],
    "mc": ["mc", str(PAPER), "--runs", "2", "--workers", "0", "--backend", "direct"],
    "calibrate": ["calibrate", str(PAPER), "--gins", "record.csv", "--backend", "direct"],
    "observability": ["observability", str(PAPER)],
    "export-ssp": ["export-ssp", str(PAPER)],
    "build-fmus": ["build-fmus"],
}


@pytest.mark.parametrize("command", list(OUTPUT_COMMANDS))
def test_an_unwritable_output_is_refused_before_anything_runs(command, tmp_path):
    """-o in /proc (which even root cannot write): exit 2 at once, one line, nothing run or printed."""
    target = "/proc/ginscal-out.ssp" if command == "export-ssp" else "/proc/ginscal-out"
    started = time.monotonic()
    child = ginscal(*OUTPUT_COMMANDS[command], "-o", target, cwd=tmp_path)
    assert child.returncode == 2, child.stderr
    assert child.stderr == f"ginscal: error: cannot write {target}: No such file or directory\n"
    assert child.stdout == ""
    assert time.monotonic() - started < 15
    assert list(tmp_path.iterdir()) == []


def test_the_output_check_leaves_nothing_behind(tmp_path):
    from ginscal.orchestrator.cli.common import output_problem

    assert output_problem(tmp_path / "a" / "b") is None and list(tmp_path.iterdir()) == []
    assert output_problem(tmp_path / "x.ssp", "file") is None and list(tmp_path.iterdir()) == []
    assert output_problem(tmp_path, "file") == f"cannot write {tmp_path}: it is a folder"


def test_a_missing_required_option_is_one_line(tmp_path):
    child = ginscal("export-ssp", PAPER)
    assert child.returncode == 2
    assert child.stderr == ("ginscal: error: export-ssp: the following arguments are required: -o/--output "
                            "(see ginscal export-ssp --help)\n")
    child = ginscal()
    assert child.returncode == 2
    assert child.stderr == "ginscal: error: the following arguments are required: COMMAND (see ginscal --help)\n"
    child = ginscal("run", PAPER, "--backend", "fpga")
    assert child.returncode == 2 and len(child.stderr.splitlines()) == 1, child.stderr


def test_validate_echoes_each_override_in_si(capsys):
    assert cli.main(["validate", str(PAPER), "--set", V0, "--set", "time.stop=600s",
                     "--set", "gins.gyro_bias_x=0.01 deg/h", "--set", "monte_carlo.runs=3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[:4] == [
        "--set parameters.v0_east=-1000 ft/s: gins.v0_east = -304.8 m/s; truth.v0_east = -304.8 m/s; "
        "batch.v0_east = -304.8 m/s",
        "--set time.stop=600s: time.stop = 600.0 s (600 steps)",
        f"--set gins.gyro_bias_x=0.01 deg/h: gins.gyro_bias_x = {0.01 * np.pi / 180 / 3600!r} rad/s",
        "--set monte_carlo.runs=3: monte_carlo.runs = 3"]
    assert lines[4].startswith(f"{PAPER}: valid: paper_east_1500, 6 instances")


def test_readme_lists_every_command_that_takes_set():
    from ginscal.orchestrator.cli.main import build_parser

    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    takes = sorted(name for name, sub in commands.items()
                   if any("--set" in a.option_strings for a in sub._actions))
    assert takes == ["calibrate", "export-ssp", "mc", "observability", "run", "validate"]
    readme = (ROOT / "README.md").read_text()
    sentence = readme.split("`--set PATH=VALUE` (repeatable, on ")[1].split(")")[0]
    assert sorted(w.strip("` ,") for w in sentence.split(", ")) == takes


def test_no_help_cites_a_python_module_and_host_env_help_agrees_with_its_output():
    from ginscal.orchestrator.cli.main import build_parser

    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices
    for name, sub in commands.items():
        assert "ginscal.orchestrator" not in sub.format_help(), name
    listing = parser.format_help()
    assert "ginscal's own FMUs need none" in " ".join(listing.split())
    assert "ginscal's own FMUs need none of them" in " ".join(commands["host-env"].format_help().split())
    out = ginscal("host-env").stdout
    assert "ginscal's FMUs do not need these" in " ".join(out.split())


def test_a_second_setup_only_checks_the_fmus(built_fmus):
    """setup.sh runs `ginscal build-fmus --if-stale`: with the FMUs up to date it builds nothing."""
    assert ".venv/bin/ginscal build-fmus --if-stale" in (ROOT / "setup.sh").read_text()
    before = {name: path.stat().st_mtime_ns for name, path in built_fmus.items()}
    child = ginscal("build-fmus", "--if-stale")
    assert child.returncode == 0, child.stderr
    assert child.stdout.splitlines() == [f"up to date: {built_fmus[n]}" for n in ("GinsPlatform", "TrueModel",
                                                                                   "CalibrationFilter")]
    assert {name: path.stat().st_mtime_ns for name, path in built_fmus.items()} == before


def test_readme_and_hosts_say_first_that_the_fmus_run_on_linux_x86_64_only():
    readme = (ROOT / "README.md").read_text()
    hosts = (ROOT / "docs" / "hosts.md").read_text()
    first = " ".join(readme.split("## Using the FMUs in other tools")[1].split("\n\n")[1].split())
    for text in (first, " ".join(hosts.split("\n\n", 2)[1].split())):
        assert "Linux x86-64 only" in text and "win64" in text and "WSL2" in text, text
        assert "GINSCAL_PYTHON" in text and "Simulink" in text, text
    intro = " ".join(readme.split("## Set-up")[0].split())
    assert "drop into any FMI master" not in intro and "Linux x86-64" in intro


# estimators: a filter that fails while the others run on

def _without(source: Path, folder: Path, instance: str, stop: float) -> Path:
    """The scenario ``source`` shortened, without ``instance`` and its connections."""
    data = yaml.safe_load(source.read_text())
    data["time"]["stop"] = f"{stop:g} s"
    del data["instances"][instance]
    for connection in data["connections"]:
        connection["to"] = [t for t in connection["to"] if t != instance]
    path = folder / f"without_{instance}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


ABSURD_PRIOR = "case1.prior_gyro_bias_x=1e30 deg/h"
"""A real way to make case 1 fail early: S = H P H' + R loses positive definiteness at t = 1 s."""


@pytest.mark.parametrize("backend", ["direct", "record", "fmu"])
def test_a_failed_estimator_is_marked_and_the_others_run_on_bit_for_bit(backend, tmp_path, built_fmus):
    scenario = shortened(PAPER, tmp_path, 60.0)
    child = ginscal("run", scenario, "--set", ABSURD_PRIOR, "--backend", backend, "-o", tmp_path / "failing")
    assert child.returncode == 1, child.stderr
    line, = error_lines(child.stderr)
    assert line.startswith("ginscal: error: instance case1 failed at t = 1 s: ") and \
        "innovation covariance S is not positive definite" in line and \
        line.endswith("; the other instances ran to the end (estimates.md, summary.json)"), line
    reference = ginscal("run", _without(PAPER, tmp_path, "case1", 60.0), "--backend", backend,
                        "-o", tmp_path / "reference")
    assert reference.returncode == 0, reference.stderr
    failing, ref = read_signals(tmp_path / "failing" / SIGNALS), read_signals(tmp_path / "reference" / SIGNALS)
    np.testing.assert_array_equal(failing.time, ref.time)
    for column in ref.columns:
        np.testing.assert_array_equal(failing.column(column), ref.column(column), err_msg=column)
    own = [c for c in failing.columns if c.startswith("case1.")]
    assert own and set(failing.columns) == set(ref.columns) | set(own)
    case1 = np.column_stack([failing.column(c) for c in own])
    assert np.isfinite(case1[:2]).all() and np.isnan(case1[2:]).all()  # NaN from the row after t = 1 s
    summary = json.loads((tmp_path / "failing" / "summary.json").read_text())
    assert summary["status"].startswith("partial: instance case1 failed at t = 1 s: ")
    assert summary["failure"] is None and summary["final_time_s"] == 60.0
    record, = summary["failed_instances"]
    assert record["instance"] == "case1" and record["time_s"] == 1.0
    assert "S is not positive definite" in record["message"]
    estimates_md = (tmp_path / "failing" / "estimates.md").read_text()
    assert estimates_md.startswith("### case1: FAILED at t = 1 s: ")
    assert "### case2 (CalibrationFilter): estimates at t = 60 s" in estimates_md
    assert "### batch (BatchCalibration)" in estimates_md and "### case1 (" not in estimates_md


def test_a_failed_estimator_in_a_batch_keeps_the_run_for_the_others(mc_scenario, tmp_path):
    from ginscal.orchestrator.montecarlo.runs import read_run

    out, ref = tmp_path / "failing", tmp_path / "reference"
    child = ginscal("mc", mc_scenario, "--set", ABSURD_PRIOR, "--runs", "2", "--workers", "0", "--backend",
                    "direct", "--no-figures", "-o", out)
    assert child.returncode == 0, child.stderr
    for k in (0, 1):
        assert f"run {k} finished with a failed estimator (the others ran on): instance case1 failed at t = 1 s" \
               in child.stderr
    assert sorted(scan_runs(out / RUNS_DIR).finished) == [0, 1] and not scan_runs(out / RUNS_DIR).failed
    assert read_run(out / RUNS_DIR / "run-00000.parquet").status.startswith("partial: instance case1 failed")
    assert ginscal("mc", _without(mc_scenario, tmp_path, "case1", 100.0), "--runs", "2", "--workers", "0",
                   "--backend", "direct", "--no-figures", "-o", ref).returncode == 0
    with open(out / SUMMARY_CSV) as f, open(ref / SUMMARY_CSV) as g:
        ours = [r for r in csv.DictReader(f) if r["instance"] != "case1"]
        theirs = list(csv.DictReader(g))
    assert ours == theirs  # the others' statistics are those of the batch without the failing filter
