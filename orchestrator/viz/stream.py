"""A Rerun recording stream to every output of :class:`~.options.RerunOptions` at once.

Rerun's ``set_sinks`` with ``FileSink``/``GrpcSink``/``GrpcServerSink``;
nothing here needs a display except ``spawn``, which fails at once without one.
"""
from __future__ import annotations

import shutil
import sys
import time as _time
import uuid
from pathlib import Path
from typing import Callable
from urllib.parse import quote

import rerun as rr

from .options import RerunOptions

APPLICATION_ID = "ginscal"


def announce_on_stderr(message: str) -> None:
    """Print one line on stderr (how the servers' URLs are announced)."""
    print(message, file=sys.stderr, flush=True)


def _rerun_executable() -> str | None:
    """The ``rerun`` CLI of this environment (the venv's bin need not be on PATH)."""
    local = Path(sys.executable).with_name("rerun")
    return str(local) if local.exists() else shutil.which("rerun")


_WEB_VIEWERS: set[int] = set()  # web viewer ports already served by this process


def open_recording(options: RerunOptions, name: str, blueprint,
                   announce: Callable[[str], None] = announce_on_stderr) -> rr.RecordingStream:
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


def serve_forever(rec: rr.RecordingStream, announce: Callable[[str], None] = announce_on_stderr) -> None:
    """Block until Ctrl-C so that late viewers can still connect, then close ``rec``."""
    announce("Rerun: serving the recording; press Ctrl-C to stop")
    try:
        while True:
            _time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        rec.disconnect()
