"""The progress line of a tune: trials done, feasible, rate and time left.

On a terminal a bar redrawn in place with the time left; elsewhere (a log, CI: not a
terminal) nothing at all.
"""

from __future__ import annotations

from collections.abc import Iterable

from ..sweep.progress import Progress, duration


class TrialProgress(Progress):
    """:class:`~clmpc_app.sweep.progress.Progress` counting trials (feasible or not)."""

    def update(self, statuses: Iterable[bool]) -> None:  # type: ignore[override]
        """Count newly told trials, ``True`` for a feasible one, and redraw."""
        flags = list(statuses)
        self.diverged += sum(not f for f in flags)      # here: infeasible trials
        super().update("ok" for _ in flags)

    def _show(self, force: bool = False) -> None:
        if self._tty:
            super()._show(force)

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        rate = self.rate
        left = (self.total - self.done) / rate if rate > 0 else None
        parts = [f"{self.done}/{self.total} trials", f"{self.diverged} infeasible",
                 f"{60 * rate:.1f} trials/min",
                 f"ETA {duration(left)}" if left is not None else "ETA —"]
        if self._tty:
            filled = int(frac * 30)
            return f"[{'#' * filled}{'.' * (30 - filled)}] {frac:4.0%} " + " · ".join(parts)
        return f"tune {frac:4.0%}: " + ", ".join(parts)  # pragma: no cover - tty only
