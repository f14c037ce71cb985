"""What the commands share: one-line errors and warnings, the FMU build step, the output check."""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import tempfile
from pathlib import Path
from typing import Callable


class CommandError(Exception):
    """A refusal of the command: one line on stderr and the exit status (2 unless said)."""

    def __init__(self, message: str, status: int = 2):
        super().__init__(message)
        self.status = status


def fail(message: str, status: int = 2) -> int:
    """Print ``ginscal: error: MESSAGE`` (one line) and return ``status``."""
    print(f"ginscal: error: {' '.join(message.split())}", file=sys.stderr)
    return status


def warn(message: str) -> None:
    """Print ``ginscal: warning: MESSAGE`` (one line)."""
    print(f"ginscal: warning: {' '.join(str(message).split())}", file=sys.stderr)


def ensure_fmus(scenario, build: bool) -> None:
    """Build the stale built-in FMUs of ``scenario`` (``build``) or refuse them (FmuNotAvailable)."""
    from ...fmus.build import build_fmu, is_stale
    from ..scenario.builtin_fmus import builtin_fmu

    for model in dict.fromkeys(spec.model for spec in scenario.instances.values()
                               if spec.interface.fmu is None and not spec.is_analysis):
        if build and is_stale(model):
            print(f"ginscal: building the {model} FMU (missing or out of date) ...", file=sys.stderr)
            build_fmu(model)
        builtin_fmu(model)  # raises FmuNotAvailable when still unusable


def output_problem(out_dir: Path, kind: str = "folder") -> str | None:
    """Why ``out_dir`` (a folder, or with ``kind="file"`` a file to write) cannot be written, or None.

    Checked before anything runs, by trying: the missing folders on the way are created and a probe file is
    written in the folder, then both are removed, so the check leaves nothing behind (``--dry-run`` writes
    nothing) and sees what permission bits cannot (``/proc``, a read-only mount, root's access rights).
    The message is ``cannot write OUT_DIR: reason``.
    """
    out_dir = Path(out_dir)
    folder = out_dir.parent if kind == "file" else out_dir
    if kind == "file" and out_dir.is_dir():
        return f"cannot write {out_dir}: it is a folder"
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        return f"cannot write {out_dir}: {existing} is not a folder"
    made: list[Path] = []
    try:
        for part in reversed([folder, *folder.parents][:len(folder.parts) - len(existing.parts)]):
            part.mkdir()
            made.append(part)
        descriptor, probe = tempfile.mkstemp(prefix=".ginscal-probe-", dir=folder)
        os.close(descriptor)
        os.unlink(probe)
    except OSError as error:
        return f"cannot write {out_dir}: {error.strerror or error}"
    finally:
        for part in reversed(made):
            with contextlib.suppress(OSError):
                part.rmdir()
    return None


def check_output(out_dir, kind: str = "folder") -> None:
    """:func:`output_problem` as a :class:`CommandError` (exit 2)."""
    problem = output_problem(Path(out_dir), kind)
    if problem:
        raise CommandError(problem)


BACKEND_CHOICES = ("fmu", "direct", "record")
"""The ``--backend`` names (those of ``ginscal.orchestrator.cosim.records.MASTER_BACKENDS``)."""


def backend_name(text: str) -> str:
    """An argparse ``type`` for ``--backend``: ``text``, or the name a renamed backend has now.

    A former name (``ginscal.orchestrator.cosim.records.RENAMED_BACKENDS``: ``batch``) is accepted with one
    warning line, ``ginscal: warning: --backend batch is now --backend record``; any other name is left to
    the choices.
    """
    if text in BACKEND_CHOICES:
        return text
    from ..cosim.records import RENAMED_BACKENDS

    if text in RENAMED_BACKENDS:
        warn(f"--backend {text} is now --backend {RENAMED_BACKENDS[text]}")
        return RENAMED_BACKENDS[text]
    return text


def add_backend_argument(parser) -> None:
    """The ``--backend`` option (:data:`BACKEND_CHOICES`; a former name through :func:`backend_name`)."""
    parser.add_argument("--backend", type=backend_name, choices=BACKEND_CHOICES, default="fmu",
                        help="fmu: the built FMUs through fmpy (default); direct: the model classes in-process; "
                             "record: the model classes instance by instance, each over its whole record "
                             "(feed-forward scenarios; formerly 'batch', still accepted)")


def backend_problem(scenario, backend: str) -> str | None:
    """Why ``backend`` cannot run ``scenario`` (one line), or None."""
    if backend == "direct":
        fmu = [n for n, spec in scenario.instances.items() if spec.interface.fmu is not None]
        if fmu:
            return f"{scenario.source}: instances.{fmu[0]}.fmu: the direct backend runs built-in models only"
    elif backend == "record":
        from ..cosim.records import record_problem
        return record_problem(scenario)
    return None


def seconds(text: str) -> float:
    """An argparse ``type``: a duration ``"5 s"``, ``"5s"``, ``"2 min"`` or a bare number of seconds, in s.

    The scenario files' parser (:func:`ginscal.orchestrator.scenario.quantities.parse_quantity`):
    the same units and the same one-line refusals.
    """
    from ..scenario.quantities import QuantityError, parse_quantity

    try:
        return parse_quantity(text, "s")
    except QuantityError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_set_argument(parser) -> None:
    """The ``--set PATH=VALUE`` option (repeatable; :func:`ginscal.orchestrator.scenario.overrides.apply_overrides`)."""
    parser.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", dest="set",
                        help="override a scenario value, e.g. --set gins.v0_east='-500 ft/s' --set time.stop='600 s' "
                             "(repeatable; paths as in the file, INSTANCE.PARAMETER for instance parameters)")


def load(path: str, sets=()):
    """The scenario at ``path`` with the overrides ``sets``, its warnings printed; CommandError when invalid."""
    from ..scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(path, sets=sets)
    except ScenarioError as error:
        raise CommandError(str(error)) from None
    for warning in scenario.warnings:
        warn(warning)
    return scenario


@contextlib.contextmanager
def signals_received(on_first: Callable[[], None] | None = None):
    """SIGINT and SIGTERM, recorded: the first calls ``on_first`` (KeyboardInterrupt without one), later ones raise.

    Yields the list of the signal numbers received so far.
    """
    received: list[int] = []

    def handler(signum, frame):
        received.append(signum)
        if len(received) > 1 or on_first is None:
            raise KeyboardInterrupt
        on_first()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield received
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
