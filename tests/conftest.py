"""Shared fixtures: the built FMUs."""
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def built_fmus() -> dict[str, Path]:
    """Model identifier → built ``.fmu`` in ``fmus/build/``, rebuilt only when stale.

    FMUs whose model class does not exist yet are left out (the build warns).
    """
    from ginscal.fmus.build import ensure_built

    return ensure_built()
