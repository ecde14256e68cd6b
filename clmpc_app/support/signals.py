"""SIGINT and SIGTERM caught for the length of a ``with`` block (``clmpc run``, ``clmpc sweep``).

Subclasses decide what a signal does (:meth:`SignalCatcher.handle`); this class only installs
the handler on the main thread, remembers the first signal and restores the old handlers.
"""

from __future__ import annotations

import signal
import threading
from typing import Any

CAUGHT = (signal.SIGINT, signal.SIGTERM)


class SignalCatcher:
    """Install :meth:`handle` for SIGINT and SIGTERM inside ``with`` (main thread only)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> Any:
        if threading.current_thread() is threading.main_thread():
            for sig in CAUGHT:
                self._old[sig] = signal.signal(sig, self._dispatch)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def _dispatch(self, signum: int, _frame: object) -> None:
        first = self.signum is None
        if first:
            self.signum = signum
        self.handle(signum, first)

    def handle(self, signum: int, first: bool) -> None:
        """React to ``signum``; ``first`` is True for the first signal of the block."""

    @property
    def signal_name(self) -> str | None:
        """``SIGINT`` or ``SIGTERM`` for the first signal caught, or None."""
        return None if self.signum is None else signal.Signals(self.signum).name
