"""The ``clmpc`` command: ``run``, ``serve``, ``presets``, ``figures`` and ``sweep``."""

from .main import main

__all__ = ["main"]
