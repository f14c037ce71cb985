"""Results of a run: the one recording type and the files written from it.

Owns :mod:`.recording` (:class:`Recording`, :class:`Failure`), the files of a
run — :mod:`.signals` (``signals.parquet``), :mod:`.resolved`
(``scenario.resolved.yaml``), :mod:`.summary` (``summary.json``),
:mod:`.estimates` (``estimates.csv``/``.md``), :mod:`.files` (the atomic set,
:func:`write_results`) — and :mod:`.atomic` (a file written whole or not at all).

May import: :mod:`ginscal.orchestrator.scenario` (units, the scenario a
recording comes from); no other orchestrator subpackage (the master in
:mod:`ginscal.orchestrator.cosim` builds recordings, it is not imported here).
"""
from .files import RESOLVED, SIGNALS, SUMMARY, write_results
from .recording import Failure, Recording
from .signals import read_signals, write_signals

__all__ = ["Failure", "RESOLVED", "Recording", "SIGNALS", "SUMMARY", "read_signals", "write_results",
           "write_signals"]
