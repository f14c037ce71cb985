"""The ``ginscal`` command."""
from .main import main

__all__ = ["main"]
