"""A screenshot of a saved recording in its default blueprint, by a headless Rerun viewer.

``rerun REC.rrd --headless --screenshot-to OUT.png --window-size 1280x720``
is the one-line recipe, but Rerun 0.41 shoots at a fixed frame, often before
a recording of some megabytes has loaded ("Data source finished without
loading a recording"). :func:`screenshot` starts the same headless viewer
(``rerun --headless``; on a machine without a GPU it renders on the CPU with
Mesa's Vulkan driver, lavapipe: Debian ``mesa-vulkan-drivers``), opens the
file through ``rerun.experimental.ViewerClient``, waits until the whole
recording is loaded, sets the time cursor and shoots. Command line::

    python -m ginscal.orchestrator.viz.screenshot REC.rrd OUT.png [--time T] [--window-size 1280x720]

The viewer's analytics stay off (``CI=1`` in its environment).
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

from .display import TIMELINE


def _start_viewer(window_size: str, timeout: float) -> tuple[subprocess.Popen, str, list[str]]:
    """A headless viewer on 127.0.0.1 (own process group) → (process, gRPC URL, its log lines)."""
    cli = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if cli is None:
        raise RuntimeError("the rerun command is not on PATH (it comes with rerun-sdk)")
    proc = subprocess.Popen([cli, "--headless", "--port", "0", "--bind", "127.0.0.1", "--window-size", window_size],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "CI": "1"}, start_new_session=True)
    log: list[str] = []
    deadline = time.monotonic() + timeout
    for line in proc.stdout:
        log.append(line)
        m = re.search(r"Listening for gRPC connections on [\d.]+:(\d+)", line)
        if m:
            threading.Thread(target=lambda: log.extend(proc.stdout), daemon=True).start()  # drain its log
            return proc, f"rerun+http://127.0.0.1:{m.group(1)}/proxy", log
        if time.monotonic() > deadline:
            break
    _stop(proc)
    raise RuntimeError("the headless Rerun viewer did not start: " + " ".join("".join(log[-5:]).split()))


def _stop(proc: subprocess.Popen) -> None:
    import signal

    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def screenshot(rrd: Path, png: Path, time_s: float | None = None, window_size: str = "1280x720",
               timeout: float = 120.0) -> Path:
    """Render ``rrd`` in its default blueprint with the time cursor at ``time_s`` [s] (None: the end) into ``png``.

    The picture is the window size in logical points times the viewer's
    pixels per point (2 in the headless viewer: 2560 × 1440 for 1280x720).

    Raises
    ------
    RuntimeError
        No viewer, the recording did not load within ``timeout`` s, or a view
        reported an error.
    """
    from rerun.experimental import ViewerClient

    proc, url, log = _start_viewer(window_size, timeout)
    try:
        client = ViewerClient.connect(url)
        client.open(str(Path(rrd).resolve()))
        deadline = time.monotonic() + timeout
        while True:  # loaded: no source loading and the timeline's end stable between two polls
            state = client.get_state()
            ends = [tl.end for r in state.recordings for tl in r.timelines if tl.name == TIMELINE]
            if not state.loading and ends:
                time.sleep(0.5)
                again = client.get_state()
                if not again.loading and [tl.end for r in again.recordings for tl in r.timelines
                                          if tl.name == TIMELINE] == ends:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError(f"{rrd} did not load within {timeout:g} s")
            time.sleep(0.2)
        end = max(e or 0 for e in ends) / 1e9
        client.set_time(TIMELINE, duration=end if time_s is None else time_s, play_state="paused")
        time.sleep(1.0)
        client.save_screenshot(str(png))
        errors = [f"{v.name}: {r.summary}" for v in client.get_state().views for r in v.reports
                  if r.severity == "error"]
        if errors:
            raise RuntimeError("views reported errors: " + "; ".join(errors))
    except Exception as error:
        time.sleep(0.5)
        if proc.poll() is not None:  # e.g. "Failed to get render context": no GPU and no mesa-vulkan-drivers
            raise RuntimeError("the headless Rerun viewer exited: " + " ".join("".join(log[-5:]).split())) from error
        raise
    finally:
        _stop(proc)
    return Path(png)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ginscal.orchestrator.viz.screenshot",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("rrd", type=Path, metavar="REC.rrd")
    parser.add_argument("png", type=Path, metavar="OUT.png")
    parser.add_argument("--time", type=float, default=None, help="time cursor [s] (default: the end)")
    parser.add_argument("--window-size", default="1280x720", help="logical points (default: 1280x720)")
    args = parser.parse_args(argv)
    try:
        print(screenshot(args.rrd, args.png, args.time, args.window_size))
    except RuntimeError as error:
        print(f"screenshot: error: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
