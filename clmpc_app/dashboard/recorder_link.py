"""Wiring a rerun recorder (:mod:`clmpc_app.recording`) to a :class:`Runner`.

Only the minimal recorder API is required (``log``, ``log_event``, ``close``); the optional
``new_run`` (after a Reset or preset load), ``set_params`` (live thresholds) and ``flush``
(when the run pauses) are used when the recorder has them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..runner import Runner


def attach(runner: Runner, recorder: Any) -> Callable[[], None]:
    """Subscribe ``recorder`` to ``runner``; return the function that detaches it.

    The recorder's ``log`` runs on the simulation thread, as rerun's timeline needs. If it
    raises, the runner pauses and reports it (see the runner's failure policy).
    """
    unsubscribe = [runner.subscribe(recorder.log),
                   runner.subscribe_notices(recorder.log_event)]
    new_run = getattr(recorder, "new_run", None)
    if callable(new_run):
        unsubscribe.append(runner.subscribe_reset(lambda params, generation: new_run(params)))
    set_params = getattr(recorder, "set_params", None)
    if callable(set_params):
        unsubscribe.append(runner.subscribe_params(lambda params, source: set_params(params)))

    def detach() -> None:
        for fn in unsubscribe:
            fn()

    return detach


def flush(recorder: Any) -> None:
    """Send what ``recorder`` buffered, if it buffers."""
    fn = getattr(recorder, "flush", None)
    if callable(fn):
        fn()
