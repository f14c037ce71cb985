"""Drop-in use by other FMI hosts: a scenario as an SSP archive, the environment a host needs.

Owns :mod:`.ssp` (``ginscal export-ssp``: SystemStructure.ssd, one parameter
set in SI, the FMUs with their native loader), :mod:`.ssp_check` (reading an
archive back, validation against the SSP 1.0 schemas) and :mod:`.hostenv`
(``ginscal host-env``).

May import: :mod:`ginscal.orchestrator.scenario` (the scenario, the built
FMUs), ``ginscal.components.units`` and ``ginscal.fmus`` (the native loader).
"""
