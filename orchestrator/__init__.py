"""Scenarios, the co-simulation master, result files and the ``ginscal`` command.

- :mod:`.scenario` — scenario files: loading, validation, :class:`~.scenario.Scenario`;
  :mod:`.quantities` — unit-bearing values; :mod:`.draws` — seeded random parameters.
- :mod:`.backends` — model interfaces, the FMU (fmpy) and direct backends;
  :mod:`.master` — the Jacobi master, :func:`~.master.run_scenario`;
  :mod:`.sinks` — what the master tells observers while it runs.
- :mod:`.results` — ``signals.parquet``, ``scenario.resolved.yaml``,
  ``summary.json``, the estimates table; :mod:`.cli` — the ``ginscal`` command.

Typical use::

    from ginscal.orchestrator.scenario import load_scenario
    from ginscal.orchestrator.master import run_scenario

    result = run_scenario(load_scenario("scenarios/paper_true_model.yaml"), backend="fmu",
                          out_dir="out/paper_true_model")
"""
