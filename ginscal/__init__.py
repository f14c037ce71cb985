"""ginscal — system-level calibration of gimballed INS by co-simulation.

The distribution maps three source folders into this package:
``ginscal.components`` (FMI-free model code), ``ginscal.fmus`` (pythonfmu
slaves and their build step) and ``ginscal.orchestrator`` (scenarios, FMU
master, Monte Carlo, visualisation, CLI).
"""

__version__ = "0.1.0"
