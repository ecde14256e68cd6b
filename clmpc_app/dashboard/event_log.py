"""The Events folder of the side panel: the run's latest events, and a notification in every
browser for a switch, a plant change or a failure (docs/contracts.md, "Dashboard").
"""

from __future__ import annotations

import re
from collections import deque

import viser

from ..core.records import Event
from .messages import LEVEL_COLORS, Messages, colored
from .session import key_name, plant_change_text

_TOASTS = {
    "switch_to_mpc": ("Switch to MPC", "orange"),
    "switch_back": ("Switch back to adaptive", "yellow"),
    "plant_change": ("Plant change", "grape"),
}
_W_CHANGE = re.compile(r"^plant\.W: \[([^\]]*)\] -> \[([^\]]*)\](.*)$")
_PARAM_CHANGE = re.compile(r"^([a-z_]+\.[a-z_0-9]+): (.*)$", re.S)


def event_text(event: Event) -> str:
    """The text an event is listed with, the symbol first: a parameter change reads
    ``"p_max (limits.p_max): 80 → 40 (dashboard)"``, a change of W* names the elements that
    changed (``"W* (plant.W): W*₀ 0.8 → −0.8 (plant change)"``), not two raw 6-vectors. The
    event itself (the recording's text) keeps the key only (docs/contracts.md)."""
    if event.kind == "param_change":
        match = _PARAM_CHANGE.match(event.text)
        if match is None:
            return event.text
        return f"{key_name(match.group(1))}: {match.group(2).replace(' -> ', ' → ')}"
    if event.kind != "plant_change":
        return event.text
    match = _W_CHANGE.match(event.text)
    if match is None:
        return event.text
    try:
        old, new = (tuple(float(x) for x in g.split(",")) for g in match.group(1, 2))
    except ValueError:
        return event.text
    if len(old) != len(new):
        return event.text
    return f"{key_name('plant.W')}: {plant_change_text(old, new)}{match.group(3)}"


class EventLog:
    """The Events list: what happened in this run, newest first, and its notifications.

    Parameters
    ----------
    gui
        Where the list is added (the current container: the panel's Events folder).
    messages
        Sends the notifications to every browser.
    """

    def __init__(self, gui: viser.GuiApi, messages: Messages) -> None:
        self.messages = messages
        self.events = gui.add_html(colored("switches, plant changes and parameter changes "
                                           "appear here", LEVEL_COLORS["INFO"]))
        self._log: deque[Event] = deque(maxlen=8)

    def on_event(self, event: Event) -> None:
        """Show an event of the run (UI thread): log it, notify switches and failures."""
        log = self._log
        if log and event.kind == "param_change" == log[0].kind and \
                event.text.split(":")[0] == log[0].text.split(":")[0]:
            log.popleft()
        log.appendleft(event)
        toast = _TOASTS.get(event.kind)
        if toast is not None:
            self.messages.notify_all(toast[0], f"t = {event.t:.2f} s: {event_text(event)}",
                                     toast[1])
        elif event.level == "ERROR":
            self.messages.notify_all("Simulation paused", event.text, "red")
        self.events.content = "".join(
            colored(f"{e.t:.2f} s  {event_text(e)}", LEVEL_COLORS.get(e.level, "#495057"))
            for e in log)

    def clear_events(self) -> None:
        """Start the event list of a new run (UI thread; after a Reset or preset load)."""
        self._log.clear()
        self.events.content = colored("switches, plant changes and parameter changes of "
                                      "this run appear here", LEVEL_COLORS["INFO"])
