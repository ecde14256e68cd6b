"""The side panel's message line and notifications (docs/contracts.md, "Dashboard").

Every other view of the panel reports through the one :class:`Messages` it is given: a line
under the learning summary, a pop-up for the browser whose value was refused, and
rate-limited notifications in every connected browser.
"""

from __future__ import annotations

import html
import math
import time
import warnings

import viser

#: Text colors of the message line and the event list, by level.
LEVEL_COLORS = {"ERROR": "#c92a2a", "WARN": "#e67700", "INFO": "#495057"}


def colored(text: str, color: str) -> str:
    """HTML of one line of ``text`` (escaped) in ``color``, as the panel lists messages."""
    return f'<div style="color:{color};font-size:0.85em">{html.escape(text)}</div>'


def ignore_departed_client_warnings() -> None:
    """Do not warn about notifications for a browser that has just left.

    A browser can leave between ``get_clients()`` and ``add_notification()`` in
    :meth:`Messages.notify_all`; viser then warns on stderr that the notification "will never
    be delivered". The race is harmless (the handle is dropped at once, and the departed
    client's buffer with it). Installed by every :class:`Messages` (idempotent), so also
    inside a ``warnings.catch_warnings`` block such as each pytest test.
    """
    warnings.filterwarnings("ignore", category=UserWarning,
                            message="Queued a NotificationShowMessage on a closed connection")


class Messages:
    """The message line and the notifications: what every view of the panel says.

    Parameters
    ----------
    server
        The viser server (notifications go to every connected client); the line is added
        to its current GUI container.
    """

    def __init__(self, server: viser.ViserServer) -> None:
        ignore_departed_client_warnings()
        self.server = server
        self.line = server.gui.add_html("")
        self._last_toast: dict[str, float] = {}

    def show(self, kind: str, text: str, client: viser.ClientHandle | None) -> None:
        """Show ``text`` in the message line; a refusal also pops up for ``client``.

        ``kind`` is ``"refused"`` or ``"error"`` (red, with a ⚠), ``"on_reset"`` (orange) or
        anything else (``"info"``: grey).
        """
        color = {"refused": LEVEL_COLORS["ERROR"], "error": LEVEL_COLORS["ERROR"],
                 "on_reset": LEVEL_COLORS["WARN"]}.get(kind, LEVEL_COLORS["INFO"])
        self.line.content = colored(("⚠ " if kind in ("refused", "error") else "") + text,
                                    color)
        if kind == "refused" and client is not None:
            client.add_notification("Value refused", text, auto_close_seconds=8.0, color="red")

    def clear(self) -> None:
        """Empty the message line (a new run, a preset loaded)."""
        self.line.content = ""

    def notify_all(self, title: str, body: str, color: str, min_interval: float = 0.5) -> None:
        """A notification in every connected browser (rate-limited per title)."""
        now = time.monotonic()
        if now - self._last_toast.get(title, -math.inf) < min_interval:
            return
        self._last_toast[title] = now
        for client in self.server.get_clients().values():
            client.add_notification(title, body, auto_close_seconds=6.0,
                                    color=color)  # type: ignore[arg-type]
