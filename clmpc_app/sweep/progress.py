"""The progress line of a sweep: runs done, failed, diverged, rate and time left.

On a terminal it is a bar redrawn in place (at most ten times a second); elsewhere (a log
file, CI) one line at every tenth of the sweep, so logs stay short.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable
from typing import TextIO


def duration(seconds: float) -> str:
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Progress:
    """Counts finished runs and shows them.

    Parameters
    ----------
    total
        Runs in the sweep.
    done
        Runs already done when this session starts (a resumed sweep).
    stream
        Where to write; None writes nothing.
    tty
        Redraw one bar in place (default: whether ``stream`` is a terminal).
    """

    def __init__(self, total: int, done: int = 0, stream: TextIO | None = sys.stderr,
                 tty: bool | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.total = total
        self.done = done
        self.failed = 0
        self.diverged = 0
        self.session = 0
        self._stream = stream
        self._tty = bool(tty if tty is not None else stream is not None and stream.isatty())
        self._clock = clock
        self._t0 = clock()
        self._shown = -1.0
        self._tenth = int(10 * done / total) if total else 10

    def update(self, statuses: Iterable[str]) -> None:
        """Count the statuses of newly finished runs and redraw."""
        for status in statuses:
            self.done += 1
            self.session += 1
            self.failed += status == "failed"
            self.diverged += status == "diverged"
        self._show()

    @property
    def rate(self) -> float:
        """Runs per second in this session."""
        elapsed = self._clock() - self._t0
        return self.session / elapsed if elapsed > 0 else 0.0

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        rate = self.rate
        left = (self.total - self.done) / rate if rate > 0 else None
        parts = [f"{self.done}/{self.total} runs", f"{self.failed} failed",
                 f"{self.diverged} diverged", f"{rate:.1f} runs/s",
                 f"{duration(left)} left" if left is not None else "time left: —"]
        if self._tty:
            filled = int(frac * 30)
            return f"[{'#' * filled}{'.' * (30 - filled)}] {frac:4.0%} " + " · ".join(parts)
        return f"sweep {frac:4.0%}: " + ", ".join(parts)

    def _show(self, force: bool = False) -> None:
        if self._stream is None:
            return
        if self._tty:
            now = self._clock()
            if force or now - self._shown >= 0.1 or self.done >= self.total:
                self._shown = now
                self._stream.write("\r" + self.line() + "\x1b[K")
                self._stream.flush()
            return
        tenth = int(10 * self.done / self.total) if self.total else 10
        if tenth > self._tenth or force:
            self._tenth = tenth
            self._stream.write(self.line() + "\n")
            self._stream.flush()

    def start(self) -> None:
        if self._tty:
            self._show(force=True)

    def close(self) -> None:
        """End the bar's line (a terminal keeps the last state on screen)."""
        if self._stream is not None and self._tty:
            self._show(force=True)
            self._stream.write("\n")
            self._stream.flush()
