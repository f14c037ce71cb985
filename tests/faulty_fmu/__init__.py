"""The faulty test FMU: its pythonfmu source (``Faulty.py``) and how the tests build it.

:func:`build` builds a copy of the source in a folder of its own (pythonfmu
instantiates the slave while building, and the slave writes a call log next
to its resources), so nothing is ever written into ``tests/``.
"""
from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
from pathlib import Path

from .Faulty import MODES  # noqa: F401  (the failure modes, by value of the ``mode`` parameter)

SOURCE = Path(__file__).parent / "Faulty.py"


def build(folder: Path) -> Path:
    """``folder/Faulty.fmu`` built from :data:`SOURCE` (reused while the source is unchanged)."""
    folder.mkdir(parents=True, exist_ok=True)
    fmu, stamp = folder / "Faulty.fmu", folder / "Faulty.sha256"
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()
    if fmu.is_file() and stamp.is_file() and stamp.read_text() == digest:
        return fmu
    shutil.copyfile(SOURCE, folder / "Faulty.py")
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", "Faulty.py", "-d", "."],
                   cwd=folder, check=True, capture_output=True, timeout=120)
    stamp.write_text(digest)
    return fmu

