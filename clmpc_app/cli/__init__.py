"""The ``clmpc`` command: ``run``, ``serve``, ``presets``, ``figures`` and ``sweep``."""

from .command import main

__all__ = ["main"]
