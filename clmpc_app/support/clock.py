"""Time as the application's threads see it: read it and wait on a condition until a deadline.

The :class:`~clmpc_app.runner.Runner` (the real-time schedule) and the dashboard's
:class:`~clmpc_app.dashboard.commit.Settler` (the debounce of typed values) never call
:func:`time.monotonic` or ``Condition.wait(timeout)`` themselves: they ask a :class:`Clock`.
In production that is :data:`MONOTONIC` (``time.monotonic`` and the condition's own wait).
A test passes a :class:`FakeClock` instead and moves time by hand
(:meth:`FakeClock.advance`): nothing waits in wall-clock time, so a test of "applied 0.6 s
after the last keystroke, not at 0.59 s" is exact and does not depend on the machine's load.

The contract a thread keeps with a clock: a timed wait is relative to the last
:meth:`Clock.now` the thread read, and the thread re-reads the time and re-checks its state
whenever the wait returns (a wait may return early, like ``Condition.wait`` itself).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

__all__ = ["MONOTONIC", "Clock", "FakeClock", "MonotonicClock"]


@runtime_checkable
class Clock(Protocol):
    """What a thread needs of time: the present, and a wait that time can end."""

    def now(self) -> float:
        """Seconds on a monotonic scale (only differences mean something)."""
        ...

    def wait(self, cond: threading.Condition, timeout: float | None) -> None:
        """Wait on ``cond`` (held by the caller) until notified or ``timeout`` s after the
        caller's last :meth:`now` (None: no deadline); may return early."""
        ...


class MonotonicClock:
    """The production clock: :func:`time.monotonic` and ``Condition.wait``."""

    def now(self) -> float:
        """:func:`time.monotonic`."""
        return time.monotonic()

    def wait(self, cond: threading.Condition, timeout: float | None) -> None:
        """``cond.wait(timeout)`` (a negative timeout returns at once)."""
        cond.wait(None if timeout is None else max(timeout, 0.0))

    def __repr__(self) -> str:
        return "MONOTONIC"


#: The clock every thread uses unless a test gives it another one.
MONOTONIC = MonotonicClock()


@dataclass(slots=True)
class _Waiter:
    cond: threading.Condition
    epoch: int          # the clock's epoch when the wait began


class FakeClock:
    """A clock that stands still until a test moves it.

    Every :meth:`advance` (also by 0 s) starts a new *epoch*: it wakes every thread waiting
    on this clock, and a thread that read the time in an older epoch and then starts a wait
    returns at once, so it re-reads the time before it decides anything. :meth:`advance`
    returns once every thread that ever waited on this clock (and is still alive) is waiting
    again in the new epoch — it has done everything the new time made due.

    Parameters
    ----------
    start
        The first reading, s.
    settle_timeout
        Wall-clock seconds :meth:`advance` waits for the threads to come back to a wait
        before it raises (a thread stuck elsewhere is a bug of the code under test).
    """

    def __init__(self, start: float = 0.0, *, settle_timeout: float = 30.0) -> None:
        self._t = float(start)
        self._epoch = 0
        self._state = threading.Condition()
        self._waiting: dict[threading.Thread, _Waiter] = {}
        self._known: set[threading.Thread] = set()
        self._read: dict[threading.Thread, int] = {}
        self._stale: dict[threading.Thread, int] = {}
        self.settle_timeout = settle_timeout

    def now(self) -> float:
        """The current fake time (recorded as read by the calling thread in this epoch)."""
        with self._state:
            self._read[threading.current_thread()] = self._epoch
            return self._t

    def wait(self, cond: threading.Condition, timeout: float | None) -> None:
        """Wait on ``cond`` until notified, or until the clock moves (any :meth:`advance`);
        at once if ``timeout`` ≤ 0, or if the time moved since this thread last read it (the
        first such wait of an epoch only)."""
        me = threading.current_thread()
        with self._state:
            self._known.add(me)
            if timeout is not None and timeout <= 0.0:
                return
            if self._read.get(me, -1) != self._epoch and self._stale.get(me) != self._epoch:
                self._stale[me] = self._epoch
                return          # decided on a stale time: re-read it first (once an epoch:
                                # a thread that needs no time waits on from its next call)
            self._waiting[me] = _Waiter(cond, self._epoch)
            self._state.notify_all()
        try:
            cond.wait()         # only a notify ends it: the app's own or advance()'s
        finally:
            with self._state:
                self._waiting.pop(me, None)
                self._state.notify_all()

    def advance(self, seconds: float = 0.0) -> float:
        """Move the time on by ``seconds`` (≥ 0), wake every waiting thread and return, with
        the new time, once each of them waits again having seen it.

        Raises
        ------
        ValueError
            For a negative step.
        TimeoutError
            If a thread does not come back to a wait within :attr:`settle_timeout`.
        """
        if seconds < 0:
            raise ValueError(f"a clock does not go back: advance({seconds})")
        with self._state:
            self._t += seconds
            self._epoch += 1
            conds = [w.cond for w in self._waiting.values()]
        for cond in conds:
            with cond:
                cond.notify_all()
        self.settle()
        return self._t

    def advance_to(self, t: float) -> float:
        """:meth:`advance` to the time ``t`` exactly (≥ the current time)."""
        if t < self._t:
            raise ValueError(f"a clock does not go back: {t} < {self._t}")
        with self._state:
            self._t = float(t)
        return self.advance(0.0)

    def waiters(self, n: int) -> None:
        """Return once at least ``n`` live threads wait on this clock in the current epoch
        (a thread that has just started is not known before its first wait).

        Raises
        ------
        TimeoutError
            After :attr:`settle_timeout` wall-clock seconds.
        """
        deadline = time.monotonic() + self.settle_timeout
        with self._state:
            while sum(w.epoch == self._epoch and th.is_alive()
                      for th, w in self._waiting.items()) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"fewer than {n} threads wait on {self!r}")
                self._state.wait(min(left, 0.05))

    def settle(self) -> None:
        """Return once every live thread known to this clock waits in the current epoch.

        Raises
        ------
        TimeoutError
            After :attr:`settle_timeout` wall-clock seconds.
        """
        deadline = time.monotonic() + self.settle_timeout
        with self._state:
            while True:
                self._known = {th for th in self._known if th.is_alive()}
                behind = [th.name for th in self._known
                          if (w := self._waiting.get(th)) is None or w.epoch != self._epoch]
                if not behind:
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"threads not back in a wait: {', '.join(behind)}")
                # A thread that ends never notifies: look again now and then.
                self._state.wait(min(left, 0.05))

    def run_for(self, seconds: float, step: float) -> float:
        """:meth:`advance` by ``step`` until ``seconds`` have passed (the last step may be
        shorter); return the new time."""
        end = self._t + seconds
        while self._t < end - 1e-12:
            self.advance(min(step, end - self._t))
        return self._t

    def __repr__(self) -> str:
        return f"FakeClock(t={self._t:g}, epoch={self._epoch})"
