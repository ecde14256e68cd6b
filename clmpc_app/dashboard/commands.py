"""Keyboard commands: viser's command palette (Ctrl/Cmd+K) and a hotkey for each.

viser 1.1.1 registers commands with ``gui.add_command(label, description=, hotkey=,
modifier=, icon=)``: they are listed in its command palette and triggered by their hotkey
anywhere on the page except while typing in a box (not the arrow keys: they move a
focused slider; the browser sends a
``CommandTriggerMessage``, on the inbound allow-list). Each command does what its button
does, for every browser (the run is shared):

===================  =======  ===============================================
command              hotkey   does
===================  =======  ===============================================
Play / Pause         Space    the Play/Pause button
Step                 S        the Step button
Run to next event    E        the Run-to-next-event button
Step Δt_MPC          M        the Step Δt_MPC button
Reset                R        the Reset button
Whole run / Last 20  W        the View buttons: whole run, or back to the last
                              20 s
Now                  L        the Now button (the live view)
Next step            N        the Lesson panel's Next (only with a lesson open)
Previous step        B        the Lesson panel's Back (only with a lesson open)
===================  =======  ===============================================
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

from .lesson_panel import LessonPlayer, LessonView
from .timeline import Timeline
from .transport import Transport


@dataclass(frozen=True, slots=True)
class Command:
    """One keyboard command: its palette label, description and hotkey."""

    label: str
    description: str
    hotkey: str
    key_name: str


#: Every command, in palette order (the README's table is checked against it).
COMMANDS = (
    Command("Play / Pause", "Play or pause the run (the Play/Pause button).", "space",
            "Space"),
    Command("Step", "Pause and advance one sample.", "S", "S"),
    Command("Run to next event", "Advance to the next switch, full rank or plant change.",
            "E", "E"),
    Command("Step Δt_MPC", "Pause and advance one MPC interval.", "M", "M"),
    Command("Reset", "Restart at t = 0 with the current values.", "R", "R"),
    Command("Whole run / Last 20 s", "Show the whole run in the charts, or the last 20 s "
            "again.", "W", "W"),
    Command("Now", "Back to the newest sample (the live view).", "L", "L"),
    Command("Next step", "The Lesson panel's Next.", "N", "N"),
    Command("Previous step", "The Lesson panel's Back.", "B", "B"),
)
_LESSON = ("Next step", "Previous step")


class Commands:
    """The keyboard commands of the page (one set for every browser).

    Parameters
    ----------
    gui
        The server's GUI API (commands for every client, also those that connect later).
    transport, timeline, lesson
        What the commands drive.
    """

    def __init__(self, gui: viser.GuiApi, transport: Transport, timeline: Timeline,
                 lesson: LessonPlayer) -> None:
        self.transport, self.timeline, self.lesson = transport, timeline, lesson
        self.triggered: list[str] = []
        actions: dict[str, Callable[[Any], object]] = {
            "Play / Pause": lambda client: transport.toggle_play(client),
            "Step": lambda client: transport.runner.step(),
            "Run to next event": lambda client: transport.run_to_event(client),
            "Step Δt_MPC": lambda client: transport.runner.step_mpc_interval(),
            "Reset": lambda client: transport.reset_run(),
            "Whole run / Last 20 s": lambda client: timeline.toggle_span(),
            "Now": lambda client: timeline.follow(),
            "Next step": lambda client: lesson.next(),
            "Previous step": lambda client: lesson.back(),
        }
        self.handles: dict[str, viser.CommandHandle] = {}
        self._closed = False
        for c in COMMANDS:
            handle = gui.add_command(c.label, description=c.description,
                                     hotkey=c.hotkey,  # type: ignore[arg-type]
                                     disabled=c.label in _LESSON)
            handle.on_trigger(self._trigger(c.label, actions[c.label]))
            self.handles[c.label] = handle
        lesson.listen(self._lesson_changed)

    def _trigger(self, label: str, action: Callable[[Any], object]
                 ) -> Callable[[viser.CommandEvent], None]:
        def run(event: viser.CommandEvent) -> None:
            self.triggered.append(label)
            action(event.client)

        return run

    def close(self) -> None:
        """Take every command off the page (a page that steers nothing: the classroom's
        students' page)."""
        self._closed = True
        for handle in self.handles.values():
            handle.remove()
        self.handles = {}

    def _lesson_changed(self, view: LessonView) -> None:
        """Next and Back are offered only where the Lesson panel's buttons are enabled."""
        if self._closed or not self.handles:
            return
        can_next = view.lesson is not None and view.number < view.n and \
            view.status != "seeking"
        can_back = view.lesson is not None and view.number > 1
        for label, enabled in (("Next step", can_next), ("Previous step", can_back)):
            handle = self.handles[label]
            if handle.disabled == enabled:
                handle.disabled = not enabled
