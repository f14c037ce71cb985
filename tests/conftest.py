"""Shared fixtures: the built FMUs."""
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def built_fmus() -> dict[str, Path]:
    """Model identifier → built ``.fmu`` in ``fmus/build/``, rebuilt only when stale.

    FMUs whose model class does not exist yet are left out (the build warns).
    """
    from filelock import FileLock

    from ginscal.fmus.build import DEFAULT_BUILD_DIR, ensure_built

    DEFAULT_BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with FileLock(DEFAULT_BUILD_DIR.parent / ".build.lock"):  # pytest-xdist: one worker builds, the others wait
        return ensure_built()


def pytest_sessionstart(session: pytest.Session) -> None:
    """Stale FMUs are rebuilt once, before any test, in the controlling process (pytest-xdist's workers then
    find them fresh: no two processes build into ``fmus/build/`` at once, also not the ``ginscal`` commands
    that tests run, which build stale FMUs themselves)."""
    if hasattr(session.config, "workerinput"):
        return
    from filelock import FileLock

    from ginscal.fmus.build import DEFAULT_BUILD_DIR, ensure_built

    DEFAULT_BUILD_DIR.mkdir(parents=True, exist_ok=True)
    with FileLock(DEFAULT_BUILD_DIR.parent / ".build.lock"):
        ensure_built()
