"""The native loader that lets ginscal's FMUs run in hosts without Python.

pythonfmu 0.7.0's Linux binary leaves the Python C API unresolved and does
not link libpython (docs/hosts.md): it loads only in a process that already has
an interpreter. :func:`install_loader` replaces ``binaries/linux64/<id>.so``
of a built FMU by a small C library (``fmus/loader/``, compiled here with
gcc against fmpy's FMI 2.0 headers), keeps the original next to it as
``<id>.pythonfmu.so`` and records this Python installation in
``resources/ginscal_python.json``. In a host that has no Python the loader
loads and starts that Python itself (no ``LD_PRELOAD``, ``PYTHONHOME`` or
``PYTHONPATH`` needed); in a Python host it only forwards. The environment
variables ``GINSCAL_LIBPYTHON`` (a libpython3.X.so.1.0) and
``GINSCAL_PYTHON`` (a python executable, venv or not) override the recording.

In every host the loader also checks at each instantiation that the
interpreter can import numpy and the FMU's bundled package (``bundled_modules``
of the record): a Python host without numpy gets NULL and one message. It
guards against pythonfmu 0.7.0 crashes: it never calls an instance again
after it returned fmi2Fatal, it gives pythonfmu a logger of its own that never
passes the host a NULL category or message, and it releases pythonfmu's
interpreter guard before that library's own exit-time clean-up writes into
the freed guard (heap corruption at process exit, seen under valgrind in
fmpy too). See docs/hosts.md.
"""
from __future__ import annotations

import atexit
import functools
import hashlib
import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path
from typing import Iterable

LOADER_DIR = Path(__file__).parent / "loader"
"""C sources of the loader."""
LOADER_SOURCES = ("ginscal_loader.c", "python_runtime.c", "loader_config.c")
CONFIG_NAME = "ginscal_python.json"
"""The loader's record of the build-time Python, under ``resources/``."""
ORIGINAL_SUFFIX = ".pythonfmu.so"
"""``<id>`` + this: where the original pythonfmu binary is kept."""
PLATFORM_DIR = "binaries/linux64"
DEFAULT_REQUIRED_MODULES = ("numpy",)
"""Modules the loader imports once as a check before the first instantiation."""


class NativeLoaderError(RuntimeError):
    """The loader cannot be built or installed; the message says why."""


def find_libpython() -> Path:
    """The shared libpython of the running interpreter.

    Returns
    -------
    Path of ``libpython3.X.so.1.0`` (``INSTSONAME``), looked up in
    ``LIBDIR``, ``LIBDIR/MULTIARCH`` (Debian) and ``LIBPL``.

    Raises
    ------
    NativeLoaderError
        When this Python has no shared library (a static build).
    """
    name = sysconfig.get_config_var("INSTSONAME") or f"libpython{sys.version_info.major}.{sys.version_info.minor}.so.1.0"
    dirs = [sysconfig.get_config_var(k) for k in ("LIBDIR", "LIBPL")]
    if sysconfig.get_config_var("MULTIARCH") and dirs[0]:
        dirs.insert(1, str(Path(dirs[0]) / sysconfig.get_config_var("MULTIARCH")))
    for folder in filter(None, dirs):
        candidate = Path(folder) / name
        if candidate.is_file():
            return candidate
    raise NativeLoaderError(
        f"{name} not found in {', '.join(filter(None, dirs))}: this Python ({sys.executable}) "
        f"has no shared library; install one (Debian: apt-get install lib{name.split('.so')[0]})")


def python_environment(required_modules: Iterable[str] = DEFAULT_REQUIRED_MODULES) -> dict:
    """What the loader needs to start this Python in a host without one.

    Returns
    -------
    dict with ``libpython``, ``python`` (``sys.executable``), ``home``
    (PYTHONHOME: ``sys.base_prefix``, ``:sys.base_exec_prefix`` appended when
    different), ``stdlib``, ``site_packages`` (PYTHONPATH: the existing site
    directories of this environment), ``required_modules`` and ``version``.
    """
    home = sys.base_prefix
    if sys.base_exec_prefix != sys.base_prefix:
        home += ":" + sys.base_exec_prefix
    sites = list(site.getsitepackages())
    if site.ENABLE_USER_SITE:
        sites.append(site.getusersitepackages())
    return {
        "version": f"{sys.version_info.major}.{sys.version_info.minor}",
        "libpython": str(find_libpython()),
        "python": sys.executable,
        "home": home,
        "stdlib": sysconfig.get_paths()["stdlib"],
        "site_packages": [s for s in dict.fromkeys(sites) if Path(s).is_dir()],
        "required_modules": list(required_modules),
    }


def fmi2_headers() -> Path:
    """fmpy's folder of FMI 2.0 C headers (``fmi2Functions.h`` and the rest)."""
    import fmpy

    folder = Path(fmpy.__file__).parent / "c-code"
    if not (folder / "fmi2Functions.h").is_file():
        raise NativeLoaderError(f"fmpy's FMI headers are missing: no {folder / 'fmi2Functions.h'}")
    return folder


def compile_loader(out_path: str | Path, cc: str | None = None) -> Path:
    """Compile the loader into the shared library ``out_path``.

    Parameters
    ----------
    out_path : file to write (e.g. ``<id>.so``).
    cc : C compiler; default ``$CC`` or ``gcc``.

    Raises
    ------
    NativeLoaderError
        When the compiler is missing or fails (its diagnostics in the message).
    """
    cc = cc or os.environ.get("CC") or "gcc"
    if shutil.which(cc) is None:
        raise NativeLoaderError(
            f"C compiler {cc!r} not found: the FMU loader is compiled at build time "
            "(Debian: apt-get install gcc)")
    out_path = Path(out_path)
    command = [cc, "-std=c11", "-O2", "-fPIC", "-shared", "-fvisibility=hidden",
               "-Wall", "-Wno-format-truncation", f"-I{fmi2_headers()}",
               *[str(LOADER_DIR / s) for s in LOADER_SOURCES],
               "-o", str(out_path), "-ldl", "-lpthread", "-Wl,-z,nodelete"]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise NativeLoaderError(f"compiling the FMU loader failed: {' '.join(command)}\n{done.stderr}")
    return out_path


@functools.cache
def _compiled_loader(cc: str | None, sources_digest: str) -> Path:
    """The loader compiled once per process (per compiler and source content)."""
    folder = tempfile.mkdtemp(prefix="ginscal-loader-")
    atexit.register(shutil.rmtree, folder, True)
    return compile_loader(Path(folder) / "loader.so", cc)


def loader_digest() -> str:
    """Content hash of the loader's C sources and headers (for build staleness checks)."""
    h = hashlib.sha256()
    for path in sorted(LOADER_DIR.glob("*.[ch]")):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def loader_library(cc: str | None = None) -> Path:
    """The compiled loader (shared library), compiled on first use in this process."""
    return _compiled_loader(cc, loader_digest())


def model_identifier(fmu: zipfile.ZipFile) -> str:
    """The co-simulation model identifier in an FMU's modelDescription.xml."""
    root = ET.fromstring(fmu.read("modelDescription.xml"))
    cs = root.find("CoSimulation")
    if cs is None:
        raise NativeLoaderError("the FMU has no CoSimulation element: not a co-simulation FMU")
    return cs.get("modelIdentifier")


def _renamed(info: zipfile.ZipInfo, name: str) -> zipfile.ZipInfo:
    """A copy of an archive entry's metadata under another name."""
    copy = zipfile.ZipInfo(name, info.date_time)
    copy.external_attr, copy.compress_type = info.external_attr, zipfile.ZIP_DEFLATED
    return copy


def is_pythonfmu(fmu_path: str | Path) -> bool:
    """Whether ``fmu_path`` was built by pythonfmu (it has ``resources/slavemodule.txt``)."""
    with zipfile.ZipFile(fmu_path) as fmu:
        return "resources/slavemodule.txt" in fmu.namelist()


def has_loader(fmu_path: str | Path) -> bool:
    """Whether ``fmu_path`` carries the loader (and its kept original)."""
    with zipfile.ZipFile(fmu_path) as fmu:
        ident = model_identifier(fmu)
        return f"{PLATFORM_DIR}/{ident}{ORIGINAL_SUFFIX}" in fmu.namelist()


def is_foreign_binary(name: str) -> bool:
    """Whether archive entry ``name`` is under ``binaries/`` but not :data:`PLATFORM_DIR`.

    pythonfmu ships its stock ``win64`` DLL (and other platforms' binaries),
    which lack the loader; an FMU advertising them would fail there, so the
    built FMU leaves them out (docs/hosts.md).
    """
    return name.startswith("binaries/") and not name.startswith(PLATFORM_DIR + "/")


def install_loader(fmu_path: str | Path, required_modules: Iterable[str] = DEFAULT_REQUIRED_MODULES,
                   cc: str | None = None, bundled_modules: Iterable[str] = ()) -> Path:
    """Put the loader into a built pythonfmu FMU, in place.

    ``binaries/linux64/<id>.so`` becomes the loader, the pythonfmu binary is
    kept as ``<id>.pythonfmu.so`` and ``resources/ginscal_python.json``
    records this Python (:func:`python_environment`); binaries of other
    platforms are left out (:func:`is_foreign_binary`). Installing again
    replaces the loader and the record and keeps the original.

    Parameters
    ----------
    fmu_path : the .fmu file.
    required_modules : modules the loader checks once before instantiating.
    cc : C compiler (see :func:`compile_loader`).
    bundled_modules : modules of the FMU's own package under ``resources/``,
        which the loader imports as a check at every ``fmi2Instantiate``
        (after ``required_modules``), so that an interpreter that cannot run
        the FMU (a Python host without numpy) gets one clear message and a
        NULL instance, never pythonfmu's own failure.

    Returns
    -------
    ``fmu_path``.
    """
    fmu_path = Path(fmu_path)
    config = json.dumps({**python_environment(required_modules), "bundled_modules": list(bundled_modules)},
                        indent=1, ensure_ascii=False)
    loader = loader_library(cc)
    with tempfile.TemporaryDirectory(prefix="ginscal-loader-") as tmp:
        rebuilt = Path(tmp) / fmu_path.name
        with zipfile.ZipFile(fmu_path) as src, zipfile.ZipFile(rebuilt, "w", zipfile.ZIP_DEFLATED) as dst:
            ident = model_identifier(src)
            binary, original = f"{PLATFORM_DIR}/{ident}.so", f"{PLATFORM_DIR}/{ident}{ORIGINAL_SUFFIX}"
            names = src.namelist()
            if binary not in names or "resources/slavemodule.txt" not in names:
                raise NativeLoaderError(f"{fmu_path} is not a Linux pythonfmu FMU (no {binary} "
                                        f"or no resources/slavemodule.txt)")
            replaced = {binary, original, f"resources/{CONFIG_NAME}"}
            for info in src.infolist():
                if info.filename not in replaced and not is_foreign_binary(info.filename):
                    dst.writestr(info, src.read(info.filename))
            kept = src.getinfo(original if original in names else binary)
            dst.writestr(_renamed(kept, original), src.read(kept.filename))
            dst.write(loader, binary)
            dst.writestr(f"resources/{CONFIG_NAME}", config)
        shutil.move(rebuilt, fmu_path)
    return fmu_path
