"""The environment a non-Python host needs for a plain pythonfmu binary (``ginscal host-env``).

A pythonfmu binary without ginscal's loader (``fmus/loader/``) loads only
where libpython is already in the process (it does not link it), and its
embedded interpreter must then find this installation's standard library
and site-packages: ``PYTHONPATH`` for numpy, ``PYTHONHOME`` when the
``python3`` on PATH belongs to another installation; without numpy
``fmi2Instantiate`` returns NULL (docs/hosts.md). For such hosts this prints
the exact lines: ``LD_PRELOAD`` (the libpython), ``PYTHONHOME`` and ``PYTHONPATH``. ginscal's own FMUs carry
the loader, which finds the same Python by itself, so they need none of
these; the loader's overrides are ``GINSCAL_PYTHON`` and ``GINSCAL_LIBPYTHON``.
"""
from __future__ import annotations

import os
import shlex

from ...fmus.native import python_environment


def host_environment() -> dict[str, str]:
    """``LD_PRELOAD``, ``PYTHONHOME`` and ``PYTHONPATH`` for this installation.

    Returns
    -------
    dict, variable name → value: the libpython path, ``sys.base_prefix``
    (``prefix:exec_prefix`` when they differ) and this environment's site
    directories joined with ``os.pathsep``.
    """
    env = python_environment()
    return {
        "LD_PRELOAD": env["libpython"],
        "PYTHONHOME": env["home"],
        "PYTHONPATH": os.pathsep.join(env["site_packages"]),
    }


def format_lines(env: dict[str, str], style: str = "sh") -> list[str]:
    """The variables as ``export NAME=value`` lines (``sh``) or ``NAME=value`` (``env``)."""
    if style == "env":
        return [f"{k}={v}" for k, v in env.items()]
    return [f"export {k}={shlex.quote(v)}" for k, v in env.items()]


NOTE = ("# For FMI hosts without Python of their own that load a plain pythonfmu binary.\n"
        "# ginscal's FMUs do not need these: their loader (binaries/linux64/<id>.so) starts\n"
        "# this Python by itself; override it with GINSCAL_PYTHON=/path/to/python or\n"
        "# GINSCAL_LIBPYTHON=/path/to/libpython3.X.so.1.0.")
