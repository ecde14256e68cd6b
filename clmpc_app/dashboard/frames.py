"""Websocket messages that viser cannot read: the connection is closed with one log line.

viser 1.1.1 decodes every incoming frame in its message consumer; a frame that is not
MessagePack, a text frame, an unknown message type or one with missing fields raises there,
ends the connection and leaves the websockets library to log "connection handler failed"
with a traceback. :func:`closing_on_malformed` wraps viser's connection handler (installed by
:func:`~clmpc_app.dashboard.guard.start_server`): such a connection is closed with code 1007
(invalid payload) and :class:`MalformedFrames` writes one rate-limited line instead. viser's
own teardown of the client still runs (its handler's ``finally``); every other client and
the simulation are untouched.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

#: The function of viser's that decodes incoming frames (viser/infra/_infra.py).
CONSUMER = "_message_consumer"
#: Websocket close code for a message that cannot be read (RFC 6455: invalid payload).
CLOSE_MALFORMED = 1007
#: Closed connections logged one by one; after that every 100th.
_MAX_LOGGED = 20


def from_consumer(exc: BaseException) -> bool:
    """True if ``exc`` was raised in viser's frame decoder (its traceback passes through it)."""
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_name == CONSUMER:
            return True
        tb = tb.tb_next
    return False


@dataclass
class MalformedFrames:
    """Counts the connections closed for a malformed message and logs them (rate-limited).

    Attributes
    ----------
    closed
        Connections closed so far.
    """

    log: Callable[[str], None] = field(default=lambda line: print(line, file=sys.stderr))
    closed: int = 0
    _lock: threading.Lock = field(init=False, default_factory=threading.Lock)

    def report(self, peer: Any, exc: BaseException) -> None:
        """Count one closed connection from ``peer`` (address tuple or None) and log it."""
        with self._lock:
            self.closed += 1
            count = self.closed
        if count <= _MAX_LOGGED or count % 100 == 0:
            where = f" from {peer[0]}:{peer[1]}" if isinstance(peer, tuple) else ""
            text = " ".join(str(exc).split())[:160]
            self.log(f"clmpc dashboard: closed a websocket connection{where} that sent a "
                     f"message viser cannot read ({type(exc).__name__}: {text}); "
                     f"{count} closed so far")


Handler = Callable[[Any], Awaitable[None]]


def closing_on_malformed(handler: Handler, frames: MalformedFrames) -> Handler:
    """viser's connection ``handler``, closing a connection that sends a malformed message."""

    async def guarded(connection: Any) -> None:
        try:
            await handler(connection)
        except Exception as exc:
            if not from_consumer(exc):
                raise
            frames.report(getattr(connection, "remote_address", None), exc)
            with contextlib.suppress(Exception):
                await connection.close(CLOSE_MALFORMED, "malformed message")

    return guarded
