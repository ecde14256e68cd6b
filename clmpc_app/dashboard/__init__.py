"""The live tuning dashboard (``clmpc serve``): a viser app around a background runner.

:func:`serve` is the CLI entry point; :class:`Dashboard` builds the app for a given
:class:`~clmpc_app.runner.Runner` (used by the tests and the benchmark).
"""

from .app import Dashboard, serve

__all__ = ["Dashboard", "serve"]
