"""The ``ginscal`` command.

::

    ginscal run SCENARIO.yaml [-o OUTDIR] [--backend fmu|direct] [--run-index K] [--no-build]
    ginscal validate SCENARIO.yaml
    ginscal build-fmus [-o DIR] [--force] [NAMES...]

Exit status (docs/guarantees.md): 0 success; 1 a run that failed (one
line on stderr: which instance failed at which time and why; the result
files are written and say so) or result files that could not be written;
2 an invalid scenario, command line, output folder, or FMUs that are not
built (one line on stderr); 3 an internal error, i.e. a bug (one line; set
``GINSCAL_TRACEBACK=1`` to see the traceback); 128 + N a run stopped by
signal N (130: Ctrl-C, 143: SIGTERM) — the run stops at the next
communication point and its files are written, marked failed; a second
signal ends the command at once. Never a traceback otherwise. Warnings
(an unconnected FMU input, an FMU's warning, a Python ``RuntimeWarning``)
are one line each, ``ginscal: warning: ...``.

Result files are written into a hidden staging folder inside OUTDIR and
moved into place one by one, ``summary.json`` last (and removed first):
every file in OUTDIR is whole, and when ``summary.json`` is there every
result file next to it belongs to the run it describes (files of an earlier
run that this run does not write are removed).

Built-in FMUs: on the FMU backend ``ginscal run`` first (re)builds the FMUs
of the scenario's built-in models that are missing or were built from other
sources (:func:`ginscal.fmus.build.ensure_built`, a few seconds, into
``fmus/build/``), saying so on stderr; with ``--no-build`` it refuses
instead (exit 2, telling to run ``ginscal build-fmus``). The library API
(:class:`~ginscal.orchestrator.cosim.master.Master`) never builds: it raises
:class:`~ginscal.orchestrator.cosim.backends.FmuNotAvailable`.

Rerun: ``ginscal run`` takes the ``--rerun-*`` options of
:mod:`ginscal.orchestrator.viz.sink` (save, spawn, connect, serve). Rerun
takes about a second to import, so those options are added to the parser
only when the command line names one of them or asks for help.

Other commands plug in through :data:`COMMANDS`: ``name -> "module:function"``;
the function receives the command's ``argparse`` subparser and must set
``handler`` (``args -> int``) with ``set_defaults``. An entry whose module
does not exist (yet) is left out. Commands that parse their own arguments
are in :data:`PASSTHROUGH`: ``name -> "module:main"``, called as ``main(argv)``.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import time
import warnings
from pathlib import Path

PASSTHROUGH = {
    "build-fmus": ("ginscal.fmus.build:main", "build the co-simulation FMUs"),
    "host-env": ("ginscal.orchestrator.export.hostenv:main",
                 "print the environment a non-Python FMI host needs"),
}
"""Commands with their own argument parser: name → ("module:main", help)."""

COMMANDS = {
    "mc": "ginscal.orchestrator.montecarlo.batch:configure_cli",
    "export-ssp": "ginscal.orchestrator.export.ssp:configure_cli",
}
"""Commands added by other modules: name → "module:function(subparser)"."""


def _resolve(target: str):
    """The function ``"module:function"`` names, or None while that module (or function) does not exist."""
    module, _, function = target.partition(":")
    try:
        return getattr(importlib.import_module(module), function, None)
    except ModuleNotFoundError as error:
        if error.name and module.startswith(error.name):
            return None
        raise


def _fail(message: str, status: int = 2) -> int:
    print(f"ginscal: error: {' '.join(message.split())}", file=sys.stderr)
    return status


def _warn(message: str) -> None:
    print(f"ginscal: warning: {' '.join(str(message).split())}", file=sys.stderr)


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` for the command: one line, no source line."""
    _warn(f"{category.__name__}: {message} ({Path(filename).name}:{lineno})")


def cmd_validate(args) -> int:
    from ..scenario.resolve import ScenarioError, load_scenario

    try:
        s = load_scenario(args.scenario)
    except ScenarioError as error:
        return _fail(str(error))
    for warning in s.warnings:
        _warn(warning)
    random = f", {len(s.random.normal) + len(s.random.seeds)} drawn parameters" if s.random else ""
    print(f"{args.scenario}: valid: {s.name}, {len(s.instances)} instances, "
          f"{len(s.connections)} connections, {s.n_steps} steps of {s.step:g} s{random}")
    return 0


def _ensure_fmus(scenario, build: bool) -> None:
    """Build the stale built-in FMUs of ``scenario`` (``build``) or refuse them."""
    from ...fmus.build import build_fmu, is_stale
    from ..cosim.backends import builtin_fmu

    for model in dict.fromkeys(spec.model for spec in scenario.instances.values()
                               if spec.interface.fmu is None):
        if build and is_stale(model):
            print(f"ginscal: building the {model} FMU (missing or out of date) ...", file=sys.stderr)
            build_fmu(model)
        builtin_fmu(model)  # raises FmuNotAvailable when still unusable


def _rerun_sinks(args) -> list:
    """The Rerun sinks the ``--rerun-*`` options ask for (RerunOptionError if one cannot work)."""
    if not any(k.startswith("rerun_") for k in vars(args)):
        return []
    from ..viz.sink import sinks_from_args

    return sinks_from_args(args, "run")


def _output_problem(out_dir: Path) -> str | None:
    """Why results cannot be written to ``out_dir`` (checked before a run), or None."""
    existing = out_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"cannot write results to {out_dir}: {existing} is not a folder"
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"cannot write results to {out_dir}: {existing} is not writable"
    return None


@contextlib.contextmanager
def _stop_on_signals(master):
    """SIGINT/SIGTERM ask ``master`` to stop at its next communication point; a second one ends at once.

    Yields a list that holds the first signal's number once one arrived.
    """
    received: list[int] = []

    def handler(signum, frame):
        if received:
            raise KeyboardInterrupt
        received.append(signum)
        master.request_stop()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def cmd_run(args) -> int:
    from ..cosim.backends import FmuNotAvailable, InstanceFailure
    from ..cosim.master import Master
    from ..results.files import estimates, estimates_markdown, write_results
    from ..scenario.resolve import ScenarioError, load_scenario
    from ..cosim.sinks import ProgressSink

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        return _fail(str(error))
    for warning in scenario.warnings:
        _warn(warning)
    if args.run_index < 0:
        return _fail(f"--run-index must be >= 0, got {args.run_index}")
    fmu_instances = [n for n, spec in scenario.instances.items() if spec.interface.fmu is not None]
    if args.backend == "direct" and fmu_instances:
        return _fail(f"{scenario.source}: instances.{fmu_instances[0]}.fmu: "
                     f"the direct backend runs built-in models only")
    out_dir = Path(args.output) if args.output else Path("out") / scenario.name
    problem = _output_problem(out_dir)
    if problem:
        return _fail(problem)
    started = time.perf_counter()
    try:
        sinks = [ProgressSink(sys.stderr), *_rerun_sinks(args)]
    except ValueError as error:  # RerunOptionError: an output that cannot work here
        return _fail(str(error))
    try:
        if args.backend == "fmu":
            _ensure_fmus(scenario, build=not args.no_build)
        with Master(scenario, args.backend) as master, _stop_on_signals(master) as signals:
            result = master.run(args.run_index, sinks)
    except FmuNotAvailable as error:
        return _fail(str(error))
    except InstanceFailure as error:
        return _fail(f"instance {error.instance} failed at instantiation: {error.message}", 1)
    try:
        paths = write_results(result, out_dir)
    except OSError as error:
        return _fail(f"cannot write results to {out_dir}: {error.strerror or error}", 1)
    table = estimates(result)
    if table:
        print(estimates_markdown(table))
    print(f"wrote {', '.join(sorted(p.name for p in paths.values()))} to {out_dir}/")
    simulated = result.time[-1] - result.time[0] if len(result.time) else 0.0
    print(f"simulated {simulated:g} s in {result.wall_time:.2f} s wall time "
          f"({args.backend} backend; {time.perf_counter() - started:.2f} s with setup and files)")
    if not result.ok:
        return _fail(str(result.failure), 128 + signals[0] if signals else 1)
    for sink in sinks:  # --rerun-serve: keep the servers up for late viewers until Ctrl-C
        getattr(sink, "serve_forever", lambda: None)()
    return 0


def build_parser(rerun: bool = True) -> argparse.ArgumentParser:
    """The ``ginscal`` argument parser with every available command (``rerun``: the --rerun-* options)."""
    parser = argparse.ArgumentParser(
        prog="ginscal", description="System-level calibration of a gimballed INS by co-simulation.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    run = sub.add_parser("run", help="run a scenario once and write its result files",
                         description="Run a scenario once; write signals.parquet, "
                                     "scenario.resolved.yaml, summary.json (and estimates.*).")
    run.add_argument("scenario", metavar="SCENARIO.yaml")
    run.add_argument("-o", "--output", metavar="OUTDIR", help="output folder (default: out/<scenario name>)")
    run.add_argument("--backend", choices=("fmu", "direct"), default="fmu",
                     help="fmu: the built FMUs through fmpy (default); direct: the model classes in-process")
    run.add_argument("--run-index", type=int, default=0, metavar="K",
                     help="which draw of the scenario's random parameters (default 0)")
    run.add_argument("--no-build", action="store_true",
                     help="refuse missing or out-of-date built-in FMUs instead of building them")
    run.set_defaults(handler=cmd_run)
    if rerun and _resolve("ginscal.orchestrator.viz.sink:add_rerun_arguments") is not None:
        _resolve("ginscal.orchestrator.viz.sink:add_rerun_arguments")(run)

    validate = sub.add_parser("validate", help="check a scenario file", description="Validate a scenario file.")
    validate.add_argument("scenario", metavar="SCENARIO.yaml")
    validate.set_defaults(handler=cmd_validate)

    for name, (target, help_) in PASSTHROUGH.items():
        sub.add_parser(name, help=help_, add_help=False)
    for name, target in COMMANDS.items():
        configure = _resolve(target)
        if configure is not None:
            summary = (sys.modules[configure.__module__].__doc__ or "").strip().split("\n")[0]
            configure(sub.add_parser(name, help=summary))
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ginscal``; returns the exit status (module docstring)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            return _main(argv)
        except KeyboardInterrupt:
            return _fail("interrupted", 130)
        except Exception as error:  # a bug: one line, the traceback on request
            if os.environ.get("GINSCAL_TRACEBACK"):
                raise
            return _fail(f"internal error: {type(error).__name__}: {error} "
                         f"(set GINSCAL_TRACEBACK=1 to see the traceback)", 3)


def _main(argv: list[str]) -> int:
    if argv and argv[0] in PASSTHROUGH:
        main_ = _resolve(PASSTHROUGH[argv[0]][0])
        if main_ is None:
            return _fail(f"the {argv[0]} command is not available")
        return main_(argv[1:])
    parser = build_parser(rerun=any(a.startswith("--rerun") or a in ("-h", "--help") for a in argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse: --help (0) or a usage error (2), already printed
        return int(exit_.code or 0)
    return args.handler(args)
