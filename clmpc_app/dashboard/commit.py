"""Commit, not keystrokes: apply a typed value once, when the user is done with it.

viser 1.1.1 sends a number, vector or text widget's value on every keystroke (its
``NumberInput`` has no commit or blur event), so typing 40 would otherwise apply 4 and then
40, and typing 60 into N_p would test 6 against N_c first. :class:`Settler` holds the
widgets a browser is editing and hands each one to ``commit`` once:

- when the widget has been quiet for ``settle_s`` seconds (the debounce; the last value
  wins; :data:`SLIDER_SETTLE_S` for a slider), or at the latest ``max_wait_s`` after the
  first unapplied value (so a long slider drag still shows its effect while it goes on);
- a slider (``leading=True``, every value it sends is on its grid and whole) also applies
  its first value at once, when it has been quiet for its settle time: an arrow key or a
  click on the track lands within one simulation step, not after the debounce, and a drag
  then applies its last value when it stops (issue 22: a click within 200 ms);
- at once on :meth:`Settler.flush` — the dashboard calls it when the user presses Enter in a
  widget (viser's form submit).

One daemon thread waits for the deadlines; ``commit(key, client)`` runs on it, one key at a
time, and reads the widget's value itself, so it always applies the latest one.
"""

from __future__ import annotations

import sys
import threading
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..support.clock import MONOTONIC, Clock

#: Seconds a widget must be quiet before its value is applied.
SETTLE_S = 0.6
#: Quiet time of a slider: a drag or an arrow key sends values on the slider's grid, and a
#: slider should feel live (its small number box is rarely typed into).
SLIDER_SETTLE_S = 0.25
#: At the latest this long after the first unapplied value, it is applied anyway.
MAX_WAIT_S = 2.0

#: ``commit(key, client)``: apply the widget value of ``key`` now.
CommitCallback = Callable[[str, Any], None]


@dataclass(slots=True)
class _Edit:
    first: float
    last: float
    client: Any
    settle: float
    leading: bool = False


class Settler:
    """Debounced, one-at-a-time commits of widget values (module docstring).

    Parameters
    ----------
    commit
        Applies the value of one key; called on the settler's thread.
    settle_s, max_wait_s
        The quiet time and the longest wait, in seconds of ``clock``.
    clock
        What the settler's thread reads the time from and waits on for the deadlines
        (:mod:`clmpc_app.support.clock`): the real time unless a test passes a
        :class:`~clmpc_app.support.clock.FakeClock`.

    Attributes
    ----------
    commits
        Values committed so far (``commit`` calls that returned or raised).
    touches
        Values received so far (:meth:`touch` calls).
    """

    def __init__(self, commit: CommitCallback, *, settle_s: float = SETTLE_S,
                 max_wait_s: float = MAX_WAIT_S,
                 clock: Clock = MONOTONIC) -> None:
        self._commit = commit
        self.settle_s = settle_s
        self.max_wait_s = max(max_wait_s, settle_s)
        self._clock = clock
        self._edits: dict[str, _Edit] = {}
        #: When each key's last value arrived (for the leading edge: quiet since then?).
        self._touched: dict[str, float] = {}
        self._now: list[str] = []
        self._cond = threading.Condition()
        self._busy: str | None = None
        self._closed = False
        self.commits = 0
        self.touches = 0
        self._thread = threading.Thread(target=self._loop, name="clmpc-commit", daemon=True)
        self._thread.start()

    def touch(self, key: str, client: Any = None, settle_s: float | None = None,
              leading: bool = False) -> None:
        """A new value of ``key`` arrived from ``client``: (re)start its quiet time
        (``settle_s``, default :attr:`settle_s`). ``leading``: if the key had been quiet for
        that long, apply this value at once (the first click or arrow key of a slider)."""
        now = self._clock.now()
        with self._cond:
            edit = self._edits.get(key)
            settle = -1.0 if settle_s is None else settle_s
            if edit is None:
                quiet = now - self._touched.get(key, -float("inf"))
                at_once = leading and key != self._busy and \
                    quiet >= (self.settle_s if settle < 0 else min(settle, self.settle_s))
                self._edits[key] = _Edit(now, now, client, settle, at_once)
            else:
                edit.last, edit.client, edit.settle = now, client, settle
            self._touched[key] = now
            self.touches += 1
            self._cond.notify_all()

    def flush(self, keys: tuple[str, ...] | None = None) -> None:
        """Apply the waiting values of ``keys`` (all by default) now, without waiting."""
        with self._cond:
            for key in (tuple(self._edits) if keys is None else keys):
                if key in self._edits and key not in self._now:
                    self._now.append(key)
            self._cond.notify_all()

    def waiting(self) -> frozenset[str]:
        """Keys with a value not applied yet (also the one being applied)."""
        with self._cond:
            busy = {self._busy} if self._busy is not None else set()
            return frozenset(self._edits) | busy

    def is_waiting(self, key: str) -> bool:
        with self._cond:
            return key in self._edits or key == self._busy

    def idle(self, timeout: float = 5.0) -> bool:
        """Wait until every waiting value is applied; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._edits and self._busy is None, timeout)

    def close(self) -> None:
        """Stop the thread; values still waiting are dropped."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(2.0)

    def _due(self, edit: _Edit) -> float:
        if edit.leading:
            return edit.first
        settle = self.settle_s if edit.settle < 0 else min(edit.settle, self.settle_s)
        return min(edit.last + settle, edit.first + self.max_wait_s)

    def _next(self) -> tuple[str, Any] | None:
        """The next key to commit (waits for it); None when closed."""
        with self._cond:
            while not self._closed:
                now = self._clock.now()
                key = self._now.pop(0) if self._now else None
                if key is None:
                    due = [(self._due(e), k) for k, e in self._edits.items()]
                    if due:
                        at, k = min(due)
                        if at <= now:
                            key = k
                        else:
                            self._clock.wait(self._cond, at - now)
                            continue
                    else:
                        self._clock.wait(self._cond, 1.0)
                        continue
                edit = self._edits.pop(key, None)
                if edit is None:
                    continue
                self._busy = key
                return key, edit.client
            return None

    def _loop(self) -> None:
        while True:
            job = self._next()
            if job is None:
                return
            key, client = job
            try:
                self._commit(key, client)
            except Exception:  # keep committing the others, but say so
                traceback.print_exc(file=sys.stderr)
            finally:
                with self._cond:
                    self._busy = None
                    self.commits += 1
                    self._cond.notify_all()
