"""The environment of the tests' child processes that run a host with a bare environment.

A host started with only ``PATH`` still gets the variables that decide its
numerics (``OPENBLAS_*``, ``MKL_*``, ``OMP_*``), as the suite's own process
has them: OpenBLAS picks its kernel from ``OPENBLAS_CORETYPE`` where it is
set, and a child without it may run another kernel (docs/hosts.md, "What is
bit-identical"). The kernels of the FMUs do not use BLAS, so their outputs do
not depend on it (``tests/test_native_host.py`` runs two kernels on purpose);
the variables are passed so that nothing else in a child process does either.
"""
import os

NUMERICS_PREFIXES = ("OPENBLAS_", "MKL_", "OMP_")
"""Environment variables that choose the BLAS kernel or its threading."""
NUMERICS_ENV = {k: v for k, v in os.environ.items() if k.startswith(NUMERICS_PREFIXES)}
"""This process's numerics variables."""
BARE_ENV = {"PATH": "/usr/bin:/bin", **NUMERICS_ENV}
"""PATH and the numerics variables only: no LD_PRELOAD, PYTHONHOME or PYTHONPATH."""
