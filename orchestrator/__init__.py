"""Scenarios, the co-simulation master, result files and the ``ginscal`` command.

- :mod:`.scenario` — scenario files: loading, validation, :class:`~.scenario.Scenario`;
  :mod:`.yaml_data` — scenario YAML read as plain data only;
  :mod:`.quantities` — unit-bearing values; :mod:`.draws` — seeded random parameters.
- :mod:`.backends` — model interfaces, the FMU (fmpy) and direct backends;
  :mod:`.master` — the Jacobi master, :func:`~.master.run_scenario`;
  :mod:`.sinks` — what the master tells observers while it runs.
- :mod:`.results` — ``signals.parquet``, ``scenario.resolved.yaml``,
  ``summary.json``, the estimates table; :mod:`.cli` — the ``ginscal`` command.
- Monte Carlo: :mod:`.montecarlo` (``ginscal mc``, Dask), :mod:`.mc_worker`,
  :mod:`.mc_runs` (run files), :mod:`.mc_summary`, :mod:`.mc_metrics`, :mod:`.mc_figures`.
- Visualisation: :mod:`.rerun_sink`, :mod:`.rerun_views`, :mod:`.rerun_mc`.
- Drop-in use: :mod:`.ssp` (``ginscal export-ssp``), :mod:`.hostenv` (``ginscal host-env``).

Typical use::

    from ginscal.orchestrator.scenario.resolve import load_scenario
    from ginscal.orchestrator.cosim.master import run_scenario

    result = run_scenario(load_scenario("scenarios/paper_true_model.yaml"), backend="fmu",
                          out_dir="out/paper_true_model")
"""
