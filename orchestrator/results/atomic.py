"""Files written whole or not at all: temporary name, fsync, rename, fsync of the folder.

A file is written to ``.<name>.<pid>.tmp`` in the same folder, flushed to
disk and renamed over its final name (``os.replace``, atomic on POSIX); then
the folder is fsynced. A reader sees the file whole or not at all; a killed
writer leaves only the temporary behind.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomically(path: Path, write: Callable[[Path], None]) -> Path:
    """``write(temporary)`` then fsync and rename it to ``path``: ``path`` is whole or absent."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        write(temporary)
        with open(temporary, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)
    return path


def write_json_atomically(path: Path, content: dict) -> Path:
    """A JSON file (indented, UTF-8) written with :func:`write_atomically`."""
    text = json.dumps(content, indent=2, ensure_ascii=False) + "\n"
    return write_atomically(path, lambda p: p.write_text(text, encoding="utf-8"))
