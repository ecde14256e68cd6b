"""The transport buttons of the side panel: Play/Pause, Step, Run to next event, Step Δt_MPC,
Reset and Speed (docs/contracts.md, "Dashboard").

Every callback only issues commands to the :class:`~clmpc_app.runner.Runner`; a new run
(Reset, Play at the end) asks the :class:`~clmpc_app.dashboard.session.Session` first
whether a plant change is undone.
"""

from __future__ import annotations

from typing import Any

import viser

from ..runner import SEEK_KINDS, SPEED_FASTEST, Runner, Snapshot
from .messages import Messages
from .session import Session, plant_change_text
from .status_view import SEEK_WORDS, shown_time, speed_label

SPEEDS: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, SPEED_FASTEST)
SPEED_OPTIONS: tuple[str, ...] = tuple(speed_label(s) for s in SPEEDS)


class Transport:
    """Play/Pause, Step, Run to next event, Step Δt_MPC, Reset and Speed: drive the run.

    Parameters
    ----------
    gui
        Where the buttons and the Speed dropdown are added (the current container).
    runner
        Receives the transport commands.
    session
        Undoes a plant change when a new run starts (unless it is kept).
    messages
        Where refusals, restarts and the run's error are said.
    snap
        The run's state when the panel is built (the Play label, the speed shown).
    """

    def __init__(self, gui: viser.GuiApi, runner: Runner, session: Session,
                 messages: Messages, snap: Snapshot) -> None:
        self.runner = runner
        self.session = session
        self.messages = messages
        self._shown: dict[str, Any] = {"playing": snap.playing, "error": None,
                                       "finished": snap.finished}
        self.play = gui.add_button("Pause" if snap.playing else "Play",
                                   hint="Play or pause the simulation (shared by all viewers). "
                                   "At the end of a run Play restarts at t = 0.")
        self.step = gui.add_button("Step", hint="Pause and advance one sample (Δt).")
        seek = ", ".join(SEEK_WORDS[k] for k in SEEK_KINDS)
        self.to_event = gui.add_button(
            "Run to next event", hint=f"Advance as fast as possible and pause right after the "
            f"next {seek}.")
        self.step_mpc = gui.add_button("Step Δt_MPC", hint="Pause and advance one MPC interval.")
        self.reset = gui.add_button(
            "Reset", hint="Restart at t = 0 with the current values (applies the values "
            "marked 'on Reset'). Reset restores the preset's W* after a plant change unless "
            "'Keep plant change on Reset' is checked.")
        self.speed = gui.add_dropdown("Speed", options=SPEED_OPTIONS,
                                      initial_value=speed_label(snap.speed),
                                      hint="Simulated seconds per wall-clock second.")
        self._wire()

    def _wire(self) -> None:
        r = self.runner
        self.play.on_click(lambda e: self.toggle_play(e.client))
        self.step.on_click(lambda e: r.step())
        self.to_event.on_click(lambda e: self.run_to_event(e.client))
        self.step_mpc.on_click(lambda e: r.step_mpc_interval())
        self.reset.on_click(lambda e: self.reset_run())

        @self.speed.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and self.speed.value in SPEED_OPTIONS:
                r.set_speed(SPEEDS[SPEED_OPTIONS.index(self.speed.value)])

    def toggle_play(self, client: viser.ClientHandle | None = None) -> bool:
        """The Play/Pause button: toggle the play state; return it.

        Play at the end of a run restarts it at t = 0 (a new run: a plant change is undone
        as on Reset) and says so in every browser.
        """
        snap = self.runner.snapshot()
        restart = snap.finished and not snap.playing and snap.error is None
        undone = self.session.prepare_new_run() if restart else None
        playing = self.runner.toggle()
        if not playing and self.runner.error:
            self.messages.show("refused", "the run is paused by an error; press Reset", client)
        self.play.label = "Pause" if playing else "Play"
        if restart and playing:
            self._say_undone(undone, "Play")
            self.messages.notify_all("Restarted at t = 0", "The run had ended; Play started a "
                                     "new one at t = 0.", "blue")
        return playing

    def run_to_event(self, client: viser.ClientHandle | None = None) -> bool:
        """The Run-to-next-event button; False if the run cannot advance (Reset first)."""
        if not self.runner.run_to_event():
            self.messages.show("refused", "the run has ended or is paused by an error: press "
                               "Reset (or Play, which restarts a finished run)", client)
            return False
        return True

    def reset_run(self) -> None:
        """The Reset button: restart at t = 0 and clear the message line.

        Unless "Keep plant change on Reset" is checked, a changed W* goes back to the
        preset's first (the plant change belongs to the run it was made in).
        """
        undone = self.session.prepare_new_run()
        self.runner.reset()
        self.messages.clear()
        self._say_undone(undone, "Reset")

    def _say_undone(self, undone: tuple[float, ...] | None, what: str) -> None:
        if undone is None:
            return
        text = plant_change_text(undone, tuple(self.session.base["plant.W"]))
        self.runner.note(f"{what} restored the preset's W* ({text})", "info")
        self.messages.show("info", f"{what} restored the preset's W* ({text}); check 'Keep "
                           "plant change on Reset' to keep a plant change", None)

    def update(self, snap: Snapshot) -> None:
        """Refresh the Play label and the speed shown; say the end of the run and an error
        of the run (UI thread)."""
        shown = self._shown
        if snap.playing != shown["playing"]:
            shown["playing"] = snap.playing
            self.play.label = "Pause" if snap.playing else "Play"
        if snap.finished != shown["finished"]:
            shown["finished"] = snap.finished
            if snap.finished:
                self.messages.notify_all("End of the run", f"t = {shown_time(snap):.2f} s. "
                                         "Play restarts at t = 0.", "blue")
        if snap.error != shown["error"]:
            shown["error"] = snap.error
            if snap.error:
                self.messages.show("error", f"{snap.error} — press Reset", None)
        label = speed_label(snap.speed)
        if self.speed.value != label:
            self.speed.value = label
