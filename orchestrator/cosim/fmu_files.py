"""FMU files extracted once per process, into temporary folders removed at exit."""
from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

_EXTRACTED: dict[tuple[str, int, int], str] = {}
_TEMP_DIRS: list[str] = []


def _remove_temp_dirs() -> None:
    for folder in _TEMP_DIRS:
        shutil.rmtree(folder, ignore_errors=True)


atexit.register(_remove_temp_dirs)


def extracted(path: Path) -> str:
    """The folder where ``path`` is extracted, extracting it on first use in this process."""
    from fmpy import extract

    stat = path.stat()
    key = (str(path), stat.st_size, stat.st_mtime_ns)
    if key not in _EXTRACTED:
        folder = tempfile.mkdtemp(prefix=f"ginscal-{path.stem}-")
        _TEMP_DIRS.append(folder)
        _EXTRACTED[key] = extract(str(path), unzipdir=folder)
    return _EXTRACTED[key]
