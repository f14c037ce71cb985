"""Where a Rerun recording goes, checked before anything starts (no Rerun import here).

:class:`RerunOptions`: save to ``.rrd``, spawn a viewer, connect to one,
serve; any combination. :meth:`RerunOptions.validate` refuses, with one line,
an option that cannot work (a path that is not ``.rrd``, a URL that is not a
Rerun gRPC URL, ``spawn`` without a display).
"""
from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

PROBE_TIMEOUT = 1.0
"""Seconds :func:`viewer_listening` waits for a TCP connection to a ``--rerun-connect`` viewer."""
DEFAULT_TILT_EXAGGERATION = 10.0
"""The 3-D view multiplies the platform tilt (~3.3 deg in the paper's test) by this."""


class RerunOptionError(ValueError):
    """A Rerun option that cannot work (one line naming what is wrong)."""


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
    tilt_exaggeration: float = DEFAULT_TILT_EXAGGERATION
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


def viewer_listening(url: str, timeout: float = PROBE_TIMEOUT) -> bool:
    """Whether something accepts a TCP connection at the host and port of the Rerun URL ``url``.

    Checked before a run: Rerun's own gRPC client retries an absent viewer
    for seconds and logs from Rust on stderr. Port 9876 when the URL gives none.
    """
    parts = urlsplit(url.replace("rerun+", "", 1).replace("rerun://", "http://", 1))
    try:
        with socket.create_connection((parts.hostname or "127.0.0.1", parts.port or 9876), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False
