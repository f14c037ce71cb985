"""Scenarios, the co-simulation master, result files, Monte Carlo, Rerun and the ``ginscal`` command.

Subpackages, by layer (each may import only those above it in this list;
``tests/test_layout.py`` checks it, ``python -m ginscal.orchestrator._layout``
prints the graph):

- :mod:`.scenario` — what is to be simulated: scenario files, model
  interfaces, unit-bearing values, seeded draws.
- :mod:`.results` — the one recording type (:class:`~.results.Recording`) and
  the files of a run.
- :mod:`.cosim` — instances on the FMU and direct backends, the Jacobi
  master, the record backend (each instance over its whole record), its
  sinks and the progress line.
- :mod:`.montecarlo` — batches on Dask workers, run files, the summary.
- :mod:`.viz` — Rerun recordings of a run and of a batch.
- :mod:`.export` — drop-in use by other hosts: SSP archive, host environment.
- :mod:`.cli` — the ``ginscal`` command.

The orchestrator knows nothing of the physics: it reads the models'
declarations (``ginscal.components.MODELS``, ``variables``, ``units``).

Typical use::

    from ginscal.orchestrator.scenario import load_scenario
    from ginscal.orchestrator.cosim import run_scenario

    recording = run_scenario(load_scenario("scenarios/paper_true_model.yaml"), backend="fmu",
                             out_dir="out/paper_true_model")
"""

SINGLE_THREAD_BLAS = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""The environment of one BLAS thread per process, set before numpy loads: in the ``ginscal``
command (as defaults a user's own setting overrides) and in every local Dask worker. The dense
algebra here is small — 11–19 states, the batch estimator's 20000 × 12 QR — where BLAS threads
cost more than they give (that QR: 72 ms with the default threads on 2 cores, 4 ms with one;
docs/performance.md)."""
