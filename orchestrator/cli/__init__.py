"""The ``ginscal`` command: one module per subcommand, every exit status and message.

::

    ginscal run SCENARIO.yaml [-o OUTDIR] [--backend fmu|direct|record] [--run-index K] [--no-build] [--rerun-*]
    ginscal validate SCENARIO.yaml
    ginscal calibrate SCENARIO.yaml --gins RECORD.{csv,parquet} [-o OUTDIR] [--instance NAME] [--backend ...]
    ginscal mc SCENARIO.yaml --runs N [--workers W | --scheduler ADDRESS] [-o OUTDIR] [--resume] [--dry-run] ...
    ginscal mc A.yaml B.yaml ... | SWEEP.yaml [...]   (several batches: :mod:`.batches`)
    ginscal observability SCENARIO.yaml [-o OUTDIR] [--no-figures]
    (run, mc, validate, calibrate, observability, export-ssp: --set PATH=VALUE, repeatable)
    ginscal export-ssp SCENARIO.yaml -o SYSTEM.ssp [--run-index K]
    ginscal build-fmus [-o DIR] [NAMES...]
    ginscal host-env [--format sh|env]
    ginscal info [MODEL | FILE.fmu]
    ginscal --version

One module per command (:mod:`.run`, :mod:`.calibrate`, :mod:`.validate`, :mod:`.mc`,
:mod:`.observability`, :mod:`.export_ssp`, :mod:`.host_env`, :mod:`.info`; :mod:`.batches` is ``run`` and ``mc``
with several files or a sweep; ``build-fmus`` is
:func:`ginscal.fmus.build.run`), each with ``add_arguments(parser)`` and
``run(args) -> int``; :mod:`.main` names them all. :mod:`.common` holds what
they share, :mod:`.rerun_options` the ``--rerun-*`` options.

Exit status (docs/guarantees.md): 0 success; 1 a run that failed (one
line on stderr: which instance failed at which time and why; the result
files are written and say so), a run in which an estimator failed while the
others ran to the end (:func:`ginscal.orchestrator.cosim.master.estimators`;
one line per failed estimator), or result files that could not be written;
2 an invalid scenario, command line (argparse's errors too, in one line),
an output (every ``-o`` is tried before anything runs), or FMUs that are not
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
:class:`~ginscal.orchestrator.scenario.builtin_fmus.FmuNotAvailable`.

Rerun: ``ginscal run`` and ``ginscal mc`` take the ``--rerun-*`` options
(save, spawn, connect, serve; :mod:`.rerun_options`). Rerun is slow to
import: it is imported only when one of them is given.

May import every other orchestrator subpackage; nothing imports it.
"""
import os as _os

from .. import SINGLE_THREAD_BLAS as _SINGLE_THREAD_BLAS

for _name, _value in _SINGLE_THREAD_BLAS.items():   # before anything loads numpy; a user's own value wins
    _os.environ.setdefault(_name, _value)

from .main import main  # noqa: E402  (after the environment above)

__all__ = ["main"]
