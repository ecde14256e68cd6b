"""Replaced charts, removed late: hidden at once, removed a few updates later.

The browser applies a batch's removals before its updates, so a chart removed right after a
data update sent to it logged "Tried to update non-existent component" (issue 22, item 8).
A replaced chart is therefore hidden now and removed :data:`RETIRE_TICKS` updates later,
when no update sent to it can still be on its way.
"""

from __future__ import annotations

from typing import Any

#: Updates between hiding a replaced chart and removing it.
RETIRE_TICKS = 10


class Retired:
    """GUI handles waiting for their removal (one owner's update thread uses it)."""

    def __init__(self, ticks: int = RETIRE_TICKS) -> None:
        self._ticks = ticks
        self._now = 0
        self._due: list[tuple[Any, int]] = []

    def add(self, handle: Any) -> None:
        """Hide ``handle`` now; it is removed :data:`RETIRE_TICKS` :meth:`tick` s later."""
        handle.visible = False
        self._due.append((handle, self._now + self._ticks))

    def tick(self) -> None:
        """One update went out: remove the handles that are due."""
        self._now += 1
        if not self._due:
            return
        keep = []
        for handle, due in self._due:
            if self._now >= due:
                handle.remove()
            else:
                keep.append((handle, due))
        self._due = keep

    def remove_all(self) -> None:
        """Remove every waiting handle now (the owner is closing)."""
        for handle, _ in self._due:
            handle.remove()
        self._due = []

    def __len__(self) -> int:
        return len(self._due)
