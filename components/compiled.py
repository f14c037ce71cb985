"""Optional numba compilation of the per-step kernels, cached by source content.

The kernels (:mod:`.kernels`) are the readable reference functions of this
package compiled by numba; where numba cannot be imported, or
``GINSCAL_NO_NUMBA=1`` is set, every caller runs the numpy reference instead
(same equations, slower) and says so once: :func:`fallback_notice` is the
message an FMU instance writes to its FMI log, :func:`warn_fallback` the
``warnings.warn`` of the first fallback step of a process.

Compiled code is cached on disk, keyed by the content of the defining
module and of the modules it imports (:func:`source_digest`), not by the
folder they sit in: an FMU unpacked into a fresh
temporary folder per process finds the code compiled by ``ginscal
build-fmus`` (numba's own locators key the cache by the source file's path,
so every FMU worker would recompile, ≈ 5 s each). The cache folder is
``$GINSCAL_NUMBA_CACHE``, else ``$XDG_CACHE_HOME/ginscal/numba``, else
``~/.cache/ginscal/numba``, with one subfolder per (package name, numba
version) and in it one per (module, source digest).

This module is a leaf of the package: it imports none of its modules. A
function is marked where it is defined: :func:`jit` for a kernel (an entry
point called from Python), :func:`jitable` for a function that compiled
code calls, :func:`compiled_as` for a reference whose compiled version is
other code.
"""
from __future__ import annotations

import functools
import hashlib
import os
import warnings
from pathlib import Path
from typing import Any, Callable, TypeAlias, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

DISABLE_VARIABLE = "GINSCAL_NO_NUMBA"
"""Environment variable: set to anything but ``""`` or ``"0"`` to force the numpy reference."""
CACHE_VARIABLE = "GINSCAL_NUMBA_CACHE"
"""Environment variable: the folder of the compiled-code cache."""
PACKAGE_DIR = Path(__file__).resolve().parent
"""The folder of this package: the sources whose functions this module's locator caches."""


Array: TypeAlias = NDArray[np.float64]
"""The type of the kernels' float64 vectors and matrices (any shape), in annotations."""
IndexArray: TypeAlias = NDArray[np.intp]
"""The type of the kernels' index arrays, in annotations."""


class FallbackWarning(RuntimeWarning):
    """The compiled kernels are unavailable; the numpy reference runs instead."""


def _import_numba() -> tuple[Any, str | None]:
    """(numba module, None) or (None, why it is not used)."""
    flag = os.environ.get(DISABLE_VARIABLE, "")
    if flag not in ("", "0"):
        return None, f"{DISABLE_VARIABLE}={flag} is set"
    try:
        import numba
    except Exception as e:  # ImportError, or an llvmlite that does not load
        return None, f"numba cannot be imported ({type(e).__name__}: {e})"
    return numba, None


numba, UNAVAILABLE_REASON = _import_numba()
AVAILABLE = numba is not None
"""True when the kernels run compiled."""


def cache_root() -> Path:
    """The compiled-code cache folder (see the module docstring)."""
    if os.environ.get(CACHE_VARIABLE):
        return Path(os.environ[CACHE_VARIABLE])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "ginscal" / "numba"


def _module_file(directory: Path, dotted: str) -> Path | None:
    """The file of module ``dotted`` (relative to ``directory``), or None if it is not a module of this package."""
    base = directory.joinpath(*dotted.split(".")) if dotted else directory
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate.resolve()
    return None


@functools.lru_cache(maxsize=None)
def imported_files(path: Path) -> tuple[Path, ...]:
    """The files of this package that the module at ``path`` imports (relative imports, wherever they stand)."""
    import ast

    found = set()
    for node in ast.walk(ast.parse(Path(path).read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level:
            directory = Path(path).parent
            for _ in range(node.level - 1):
                directory = directory.parent
            module = node.module or ""
            for name in [module] + [f"{module}.{a.name}".lstrip(".") for a in node.names]:
                target = _module_file(directory, name) if name else None
                if target is not None and target.is_relative_to(PACKAGE_DIR):
                    found.add(target)
    found.discard(Path(path).resolve())
    return tuple(sorted(found))


@functools.lru_cache(maxsize=None)
def source_digest(path: Path) -> str:
    """SHA-256 of the module at ``path`` and of every module of this package it imports, transitively.

    A compiled function compiles the functions it calls from the modules it
    imports (and freezes their module constants), so those are its source:
    editing one module recompiles the kernels of the modules that import it,
    directly or not, and no other.
    """
    todo, seen = [Path(path).resolve()], set()
    while todo:
        f = todo.pop()
        if f not in seen:
            seen.add(f)
            todo.extend(imported_files(f))
    h = hashlib.sha256()
    for f in sorted(seen):
        h.update(f.relative_to(PACKAGE_DIR).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def cache_dir(package: str) -> Path:
    """The cache folder of the package named ``package`` (e.g. ``ginscal.components``), all its subpackages in it.

    The package name is part of the key because numba's cached data refers
    to the package's classes by module name: ``ginscal.components`` (the
    direct backend) and ``ginscal_fmu.components`` (inside an FMU) keep
    separate entries for the same sources. Below it, one folder per
    :func:`source_digest` of a module.
    """
    version = numba.__version__ if AVAILABLE else "none"
    return cache_root() / f"{package}-numba{version}"


def _content_locator() -> type[Any]:
    """numba's cache locator class for this package's functions, keyed by source content."""
    from numba.core import caching

    class ContentCacheLocator(caching._CacheLocator):
        """numba cache locator for the functions of this package, keyed by source content."""

        def __init__(self, py_func: Callable[..., Any], py_file: str) -> None:
            self._lineno = py_func.__code__.co_firstlineno
            module = py_func.__module__
            root = module[:module.index(".components") + len(".components")]  # ginscal(_fmu).components
            self._stamp = source_digest(Path(py_file).resolve())
            self._path = cache_dir(root) / f"{module.removeprefix(root + '.')}-{self._stamp[:16]}"

        def get_cache_path(self) -> str:
            return str(self._path)

        def get_source_stamp(self) -> str:
            return self._stamp

        def get_disambiguator(self) -> str:
            return str(self._lineno)

        @classmethod
        def from_function(cls, py_func: Callable[..., Any], py_file: str) -> ContentCacheLocator | None:
            """A locator for functions defined in this package's folders; None for any other."""
            if not Path(py_file).resolve().is_relative_to(PACKAGE_DIR) or ".components" not in py_func.__module__:
                return None
            self = cls(py_func, py_file)
            try:
                cast("Callable[[], None]", self.ensure_cache_path)()  # numba's method is unannotated
            except OSError:  # not writable: numba's own locators are tried next
                return None
            return self

    return ContentCacheLocator


CACHE_PROBLEM = None
"""Why compiled code is not cached by content (numba's own locators apply then), or None."""
if AVAILABLE:
    try:  # private numba API (numba.core.caching): checked against numba 0.68
        from numba.core import caching as _caching
        _impl = getattr(_caching, "CacheImpl", None) or getattr(_caching, "_CacheImpl")
        _impl._locator_classes.insert(0, _content_locator())
    except (ImportError, AttributeError) as e:
        CACHE_PROBLEM = f"numba {numba.__version__} has no cache locator API as expected ({e})"
        warnings.warn(f"compiled kernels are cached by folder, not by content: {CACHE_PROBLEM}",
                      RuntimeWarning, stacklevel=2)


F = TypeVar("F", bound=Callable[..., Any])
"""A function type kept by the decorators below (a compiled dispatcher is called as the function is)."""


def jit(func: F) -> F:
    """``numba.njit(cache=True)`` of ``func``; ``func`` itself where numba is unavailable.

    No ``fastmath``: the kernels must reproduce the reference's IEEE
    arithmetic (they are compared with it to 1e-12, and in practice agree bit
    for bit).
    """
    if not AVAILABLE:
        return func
    compiled: F = numba.njit(cache=True)(func)
    return compiled


def jitable(func: F) -> F:
    """Make ``func`` callable from compiled code (``numba.extending.register_jitable``).

    ``func`` is returned unchanged, and stays a plain Python function for
    every Python caller; compiled callers get it compiled.
    """
    if AVAILABLE:
        from numba.extending import register_jitable
        register_jitable(func)
    return func


def compiled_as(reference: F, loops_by_ndim: dict[tuple[int, ...], Callable[..., Any]]) -> F:
    """Make compiled code run hand-written loops where it calls ``reference``.

    ``reference`` stays what every Python caller runs (numpy, BLAS and
    LAPACK); a compiled caller gets ``loops_by_ndim[(a.ndim, b.ndim, ...)]``
    for its arguments' dimensions, a plain Python function compiled with the
    caller (and callable from the other loops). That is how the kernels make their small products and
    factorizations without BLAS (:mod:`.linalg`). Returns ``reference``.
    """
    if AVAILABLE:
        from numba.extending import overload, register_jitable

        for loops in loops_by_ndim.values():
            register_jitable(loops)

        def typer(*args: Any) -> Callable[..., Any] | None:
            return loops_by_ndim.get(tuple(getattr(a, "ndim", 0) for a in args))

        overload(reference, strict=False)(typer)
    return reference


_warned = False


def fallback_notice(logged: bool = False) -> str | None:
    """The message that the numpy reference runs instead of the kernels; None when they are available.

    ``logged=True``: the caller writes it to a log of its own (an FMU
    instance, to its FMI log), so :func:`warn_fallback` stays silent in
    this process.
    """
    global _warned
    if AVAILABLE:
        return None
    _warned = _warned or logged
    return (f"compiled kernels unavailable ({UNAVAILABLE_REASON}): running the numpy reference "
            f"(same equations, results within 1e-12 relative, several times slower)")


def warn_fallback() -> None:
    """``warnings.warn`` the :func:`fallback_notice`, the first time only in this process."""
    global _warned
    if not AVAILABLE and not _warned:
        _warned = True
        notice = fallback_notice()
        assert notice is not None  # a notice exists whenever the kernels are not compiled
        warnings.warn(notice, FallbackWarning, stacklevel=3)
