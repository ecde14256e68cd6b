"""What a websocket client may send: an allow-list of message types and bounded frames.

viser 1.1.1 acts on every message type it knows, whatever the dashboard uses: a
``FileTransferStartUpload`` that names an ordinary widget stores an ``UploadedFile`` as that
widget's value and fires its callbacks; ``FileTransferPart`` buffers upload data;
``ShareUrlRequest`` opens a public tunnel. The dashboard's page sends five types only
(measured with a real page, docs/dashboard-security.md): ``GuiUpdateMessage`` (a widget value
or a button press), ``ViewerCameraMessage`` (the 3D view's camera), and, from the forms that
hold the typed number and text boxes, ``GuiFormSubmitMessage`` (Enter: the typed value is
committed at once) and ``GuiFormDirtyMessage`` (the form's "edited" mark); and
``CommandTriggerMessage`` (a keyboard command or the command palette, :mod:`.commands`).
:class:`CheckedConnection` sits between the websocket and viser's frame decoder (installed by
:func:`~clmpc_app.dashboard.guard.start_server` around viser's connection handler), so it sees
every frame before viser does:

- a frame of another viser message type is dropped, and :class:`RefusedMessages` logs one
  rate-limited line; the connection stays open;
- an allowed type whose fields nest deeper than any message of the page (a value is a
  number, a string, a boolean or a flat list of them; maps at most two deep) is dropped the
  same way, before viser builds a single object of it;
- a frame that is no viser message at all (not MessagePack, no ``type``, an unknown type)
  raises inside viser's consumer, so :mod:`.frames` closes the connection with 1007 and one
  line; viser never decodes it.

The frame size and the number of frames buffered per connection are bounded by the
websockets server (:data:`MAX_FRAME`, :data:`MAX_QUEUE`): a frame over the limit closes its
connection with 1009 before it is read.
"""

from __future__ import annotations

import asyncio
import sys
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
from viser import _messages

#: The message types the dashboard's page sends (every other type is refused).
ALLOWED = frozenset({"GuiUpdateMessage", "ViewerCameraMessage", "GuiFormSubmitMessage",
                     "GuiFormDirtyMessage", "CommandTriggerMessage"})
#: Longest frame read (bytes): a text box's longest value (``guard.MAX_TEXT`` = 100 000
#: characters of up to 4 UTF-8 bytes each, measured 400 086 bytes as the page sends it) and
#: the message around it, rounded up. A longer frame closes its connection with 1009.
MAX_FRAME = 512 * 1024
#: Frames a connection may have received and not yet handed to viser.
MAX_QUEUE = 4
#: Refusals logged one by one (first of each type); after that every 100th.
_MAX_LOGGED = 20

_Scalar = str | int | float | bool | None
_Flat = _Scalar | list[_Scalar]
#: A message's field: a value or a flat list, or a map of them (``updates``) whose values
#: may be one map deeper (a crafted ``{"value": {"x": 1}}`` reaches the widget check, which
#: refuses it visibly). Lists never nest: no widget value is a list of lists.
_Field = _Flat | dict[str, _Flat | dict[str, _Flat]]


class _Head(msgspec.Struct):
    type: str


_HEAD = msgspec.msgpack.Decoder(_Head)
_SHAPE = msgspec.msgpack.Decoder(dict[str, _Field])


class NotAMessage(ValueError):
    """A frame that is no viser message (raised inside viser's decoder loop)."""


def known_types() -> frozenset[str]:
    """Every message type viser can decode."""
    return frozenset(_messages.Message._subclass_from_type_string())


def verdict(raw: Any, known: frozenset[str],
            allowed: frozenset[str] | None = None) -> tuple[str, str] | None:
    """``(type, why)`` if the frame ``raw`` is refused, None if viser may decode it
    (``allowed``: the types taken, default :data:`ALLOWED`).

    Raises
    ------
    NotAMessage
        If ``raw`` is binary but not a MessagePack map with a known ``type``.
    """
    if not isinstance(raw, bytes):
        return None  # a text frame: viser's decoder refuses it (closed with 1007)
    try:
        kind = _HEAD.decode(raw).type
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise NotAMessage(f"not a viser message: {exc}") from None
    if kind not in known:
        raise NotAMessage(f"unknown message type {kind[:60]!r}")
    if kind not in (ALLOWED if allowed is None else allowed):
        return kind, "the dashboard takes no such message"
    try:
        _SHAPE.decode(raw)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return kind, "its fields nest deeper than any message of the dashboard's page"
    return None


@dataclass
class RefusedMessages:
    """Counts the refused frames and logs them (rate-limited).

    Attributes
    ----------
    refused
        Frames refused so far.
    by_type
        The same, by message type.
    """

    log: Callable[[str], None] = field(default=lambda line: print(line, file=sys.stderr))
    refused: int = 0
    by_type: Counter[str] = field(default_factory=Counter)
    #: The types the connection takes, named in the log line.
    allowed: frozenset[str] = ALLOWED
    _lock: threading.Lock = field(init=False, default_factory=threading.Lock)

    def report(self, peer: Any, kind: str, why: str) -> None:
        """Count one refused ``kind`` message from ``peer`` (address tuple or None); log it."""
        with self._lock:
            self.refused += 1
            self.by_type[kind] += 1
            count, first = self.refused, self.by_type[kind] == 1
        if (first and len(self.by_type) <= _MAX_LOGGED) or count % 100 == 0:
            where = f" from {peer[0]}:{peer[1]}" if isinstance(peer, tuple) else ""
            self.log(f"clmpc dashboard: refused a {kind} message{where}: {why} (it takes "
                     f"{', '.join(sorted(self.allowed))}); {count} refused so far")


class CheckedConnection:
    """A websocket connection whose :meth:`recv` hands viser only the allowed messages.

    Everything else is the wrapped connection's (``send``, ``close``, ``remote_address`` …).
    """

    def __init__(self, connection: Any, refused: RefusedMessages,
                 known: frozenset[str], allowed: frozenset[str] | None = None) -> None:
        self._connection = connection
        self._refused = refused
        self._known = known
        self._allowed = allowed

    async def recv(self, *args: Any, **kwargs: Any) -> Any:
        """The next frame of an allowed message (refused ones are dropped and counted)."""
        while True:
            await asyncio.sleep(0)  # one frame per turn of the loop: HTTP and others go on
            raw = await self._connection.recv(*args, **kwargs)
            refusal = verdict(raw, self._known, self._allowed)
            if refusal is None:
                return raw
            self._refused.report(getattr(self._connection, "remote_address", None), *refusal)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._connection, name)
