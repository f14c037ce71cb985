"""The ``--rerun-*`` options of ``ginscal run`` and ``ginscal mc`` and the Rerun outputs they ask for.

The options are checked at parse time (:mod:`ginscal.orchestrator.viz.options`,
which does not import Rerun); Rerun itself is imported only when one is given.
"""
from __future__ import annotations

import argparse
import dataclasses
from typing import Callable

from ..viz.options import (DEFAULT_TILT_EXAGGERATION, PROBE_TIMEOUT, RerunOptionError, RerunOptions, check_grpc_url,
                           check_rrd_path, viewer_listening)
from .common import warn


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
                   default=DEFAULT_TILT_EXAGGERATION,
                   help="multiply the platform tilt in the 3-D view by K (default %(default)g; 1 = true)")
    g.add_argument("--rerun-runs", metavar="K", type=int, default=20,
                   help="Monte Carlo: record the estimation errors of the first K runs (default 20)")


def options_from_args(args: argparse.Namespace) -> RerunOptions:
    """RerunOptions from the parsed ``--rerun-*`` options."""
    port = args.rerun_grpc_port
    return RerunOptions(save=args.rerun_save, spawn=args.rerun_spawn, connect=args.rerun_connect,
                        serve=args.rerun_serve, spawn_port=port + 1 if args.rerun_serve else port,
                        grpc_port=port, web_port=args.rerun_web_port,
                        tilt_exaggeration=args.rerun_tilt_exaggeration)


def sinks_from_args(args: argparse.Namespace, info_kind: str = "run") -> list:
    """The Rerun outputs the ``--rerun-*`` options ask for ([] when none).

    ``info_kind="run"`` gives ``[RerunSink]`` (a master Sink); ``"mc"`` gives
    ``[McRecorder]`` (one recording for the whole batch, see
    :mod:`ginscal.orchestrator.viz.mc`). Raises RerunOptionError at once
    for an option that cannot work (e.g. ``--rerun-spawn`` without a display).
    A ``--rerun-connect`` viewer that does not answer within PROBE_TIMEOUT is
    one warning, and the run goes on without streaming to it (docs/rerun.md):
    a viewer never costs a run.
    """
    options = options_from_args(args)
    if options.connect is not None and not viewer_listening(options.connect):
        warn(f"no Rerun viewer answers at {options.connect} (within {PROBE_TIMEOUT:g} s): running without "
             f"streaming to it; start one with `rerun` first")
        options = dataclasses.replace(options, connect=None)
    if not options.enabled:
        return []
    if info_kind == "run":
        from ..viz.sink import RerunSink

        return [RerunSink(options)]
    if info_kind == "mc":
        from ..viz.mc import McRecorder

        runs = args.rerun_runs
        if runs < 0:
            raise RerunOptionError(f"--rerun-runs must be >= 0, got {runs}")
        return [McRecorder(options, max_runs=runs)]
    raise ValueError(f"info_kind must be 'run' or 'mc', got {info_kind!r}")
