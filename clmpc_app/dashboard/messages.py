"""The side panel's message line and notifications (docs/contracts.md, "Dashboard").

Every other view of the panel reports through the one :class:`Messages` it is given: a line
under the learning summary, a pop-up for the browser whose value was refused, and
rate-limited notifications in every connected browser.
"""

from __future__ import annotations

import contextlib
import html
import math
import threading
import time
import warnings

import viser

#: Notifications a browser shows at once (older ones are taken down); a new one replaces a
#: shown one with the same title (issue 22, item 11: five switch toasts piled up at 5×).
MAX_TOASTS = 3
#: Seconds a notification stays up.
TOAST_S = 6.0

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
        #: Per browser: the notifications it may still show, oldest first (shown at, title).
        self._toasts: dict[int, list[tuple[float, str, viser.NotificationHandle]]] = {}
        self._toast_lock = threading.Lock()
        server.on_client_disconnect(self._forget)

    def _forget(self, client: viser.ClientHandle) -> None:
        """A browser left: its notification handles (and with them its client) are dropped."""
        with self._toast_lock:
            self._toasts.pop(client.client_id, None)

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
            self._toast(client, "Value refused", text, "red", 8.0)

    def _toast(self, client: viser.ClientHandle, title: str, body: str, color: str,
               seconds: float = TOAST_S) -> None:
        """Show a notification in ``client``: it replaces a shown one with the same title,
        and at most :data:`MAX_TOASTS` are up at once (the oldest go first)."""
        now = time.monotonic()
        with self._toast_lock:
            shown = self._toasts.get(client.client_id, [])
            live = [t for t in shown if now - t[0] < TOAST_S + 2.0 and t[1] != title]
            gone = [t for t in shown if t not in live]
            while len(live) >= MAX_TOASTS:
                gone.append(live.pop(0))
            for shown_at, _, handle in gone:
                if now - shown_at < TOAST_S + 2.0:      # still up in that browser
                    with contextlib.suppress(Exception):
                        handle.remove()
            handle = client.add_notification(title, body, auto_close_seconds=seconds,
                                             color=color)  # type: ignore[arg-type]
            live.append((now, title, handle))
            self._toasts[client.client_id] = live
            known = set(self.server.get_clients())
            for cid in [c for c in self._toasts if c not in known]:
                del self._toasts[cid]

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
            self._toast(client, title, body, color)
