"""The runner's one subscription mechanism: a typed :class:`Topic` per kind of message.

A :class:`~clmpc_app.runner.Runner` publishes five topics (``records``, ``compared``,
``notices``, ``rebuilds``, ``param_changes``); consumers call ``topic.subscribe(fn)`` and keep the
returned function to unsubscribe. Every topic has the same rules:

- subscribers are called in subscription order, one message at a time (a topic's
  publications never overlap);
- unsubscribing returns only after a call of that subscriber in flight has finished, so a
  consumer may release its resources right after unsubscribing;
- a subscriber that raises stays subscribed (a bad message, such as a value a client should
  never have been able to set, must not silently cost a consumer every later message);
  :meth:`Topic.publish` returns the failures, and the runner reports each of them (its
  failure policy: the run pauses with the error, Reset recovers).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from ..core.params import Params
from ..core.records import StepRecord

T = TypeVar("T")

Unsubscribe = Callable[[], None]


@dataclass(frozen=True, slots=True)
class Rebuilt:
    """A ``rebuilds`` message: the simulation was rebuilt at t = 0 (Reset, preset load).

    Attributes
    ----------
    params
        Parameters of the new simulation.
    generation
        Number of rebuilds so far (1 for the first).
    """

    params: Params
    generation: int


@dataclass(frozen=True, slots=True)
class ParamsChanged:
    """A ``param_changes`` message: the accepted parameters changed.

    Attributes
    ----------
    params
        The accepted parameters now (what the next Reset builds).
    source
        Who changed them: ``"dashboard"``, ``"preset"``, a test's name, …
    """

    params: Params
    source: str


@dataclass(frozen=True, slots=True)
class ComparedRecord:
    """A ``compared`` message: one sample of a compared run (another controller on the same
    plant, command, x(0) and noise), published right after the main run's record of the same
    sample, on the simulation thread.

    Attributes
    ----------
    controller
        The compared run's controller (``clmrac``, ``mrac``, ``baseline`` or ``clmpc``).
    generation
        The rebuild it belongs to (:attr:`Rebuilt.generation`; 0 before the first rebuild).
    record
        The sample, exactly as ``Simulation(compare.variant(params, controller))`` emits it:
        it carries the compared run's own events only (no Reset or preset-load notes).
    """

    controller: str
    generation: int
    record: StepRecord


@dataclass(frozen=True, slots=True)
class Failure:
    """A subscriber that raised (it stays subscribed)."""

    topic: str
    subscriber: Callable[..., object]
    error: Exception

    @property
    def name(self) -> str:
        fn = self.subscriber
        return getattr(fn, "__qualname__", None) or repr(fn)


class Topic(Generic[T]):
    """Subscribers to one kind of message, with the rules of the module docstring.

    Parameters
    ----------
    name
        Shown in failure messages (``"records"``, …).
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._subscribers: list[Callable[[T], object]] = []
        self._lock = threading.Lock()          # the list
        self._dispatch = threading.RLock()     # held while a message is delivered

    def subscribe(self, fn: Callable[[T], object]) -> Unsubscribe:
        """Call ``fn(message)`` for every later message; return the unsubscribe function."""
        with self._lock:
            self._subscribers.append(fn)

        def unsubscribe() -> None:
            self._remove(fn)
            with self._dispatch:  # wait for a call in flight
                pass

        return unsubscribe

    def __len__(self) -> int:
        with self._lock:
            return len(self._subscribers)

    def _remove(self, fn: Callable[[T], object]) -> None:
        with self._lock:
            if fn in self._subscribers:
                self._subscribers.remove(fn)

    def publish(self, message: T) -> list[Failure]:
        """Deliver ``message`` to every subscriber; return the failures of those that raised
        (they stay subscribed and get the next message)."""
        failures: list[Failure] = []
        with self._dispatch:
            with self._lock:
                subscribers = tuple(self._subscribers)
            for fn in subscribers:
                try:
                    fn(message)
                except Exception as exc:
                    failures.append(Failure(self.name, fn, exc))
        return failures
