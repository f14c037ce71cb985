"""Co-simulation: model instances on three backends, the fixed-step Jacobi master, its sinks.

Owns :mod:`.instance` (the life cycle every backend implements), :mod:`.fmu`
and :mod:`.fmu_files` (FMI 2.0 FMUs through fmpy), :mod:`.direct` (the
built-in model classes in-process), :mod:`.master` (:class:`Master`),
:mod:`.records` (the record backend: :class:`RecordMaster`, feed-forward
scenarios instance by instance over whole records; :func:`make_master`,
:func:`run_scenario`), :mod:`.sinks` (what observers are told while a run
goes) and :mod:`.progress` (the progress line on stderr).

May import: :mod:`ginscal.orchestrator.scenario` (what to run),
:mod:`ginscal.orchestrator.results` (the recording it returns, the files
:func:`run_scenario` writes) and ``ginscal.components.MODELS`` (the direct
backend); nothing above it.
"""
from .master import BACKENDS, Master
from .records import MASTER_BACKENDS, RecordMaster, make_master, run_scenario

__all__ = ["BACKENDS", "MASTER_BACKENDS", "Master", "RecordMaster", "make_master", "run_scenario"]
