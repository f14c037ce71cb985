"""Monte Carlo batches: runs on Dask workers, one file per run, and their summary.

Owns :mod:`.batch` (:func:`run_batch`, the batch's progress line),
:mod:`.execution` (this process or Dask workers; retries and crashed
workers), :mod:`.worker` (one reusable master per worker process),
:mod:`.runs` (the run files), :mod:`.identity` (``batch.json``: what the batch
is, what ``--resume`` accepts), :mod:`.curves` (the estimation errors read
back), :mod:`.metrics` (RMS, NEES), :mod:`.summary` (``summary.csv``/``.md``),
:mod:`.figures` (the PNG figures), :mod:`.cost` (a batch's time and disk
before it runs, ``--dry-run``); :mod:`.multi` (several batches on one
cluster: files, a sweep's points) and :mod:`.comparison` (their
``comparison.*`` and ``sweep.*`` tables and figures, from the summaries);
:mod:`.bound` (the Cramér–Rao bound of a scenario's test, for the summary
and ``ginscal observability``) and :mod:`.bound_files` (that command's files);
:mod:`.verdict` (the lines ``ginscal mc`` prints: is each estimator's σ usable).

May import: :mod:`ginscal.orchestrator.scenario`, :mod:`ginscal.orchestrator.cosim`,
:mod:`ginscal.orchestrator.results`, ``ginscal.components.units``,
``ginscal.components.estimation.calibration_bound`` (the bound from model parameters) and
``ginscal.fmus.build`` (the model sources' hash); not :mod:`ginscal.orchestrator.viz`
(a Rerun recorder is handed in) nor the CLI.
"""
from .batch import BatchProgress, MonteCarloResult, run_batch

__all__ = ["BatchProgress", "MonteCarloResult", "run_batch"]
