"""The top of the side panel: status line, transport, speed, presets, plant change,
recording, messages and the event log (docs/contracts.md, "Dashboard").

Every callback only issues commands to the :class:`~clmpc_app.runner.Runner`.
"""

from __future__ import annotations

import html
import math
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from .. import presets
from ..core.params import ParamError
from ..core.records import MODE_NAMES, Event
from ..runner import SPEED_FASTEST, Runner, Snapshot
from .recorder_link import RecorderFactory, RunRecorder, rerun_file_recorder
from .session import DEFAULT_RECORDINGS, Session, recording_target

CURRENT = "(current)"
_MODE_COLORS = {0: "#1c7ed6", 1: "#e8590c"}
_TOASTS = {
    "switch_to_mpc": ("Switch to MPC", "orange"),
    "switch_back": ("Switch back to adaptive", "yellow"),
    "plant_change": ("Plant change", "grape"),
}
_LEVEL_COLORS = {"ERROR": "#c92a2a", "WARN": "#e67700", "INFO": "#495057"}


def ignore_departed_client_warnings() -> None:
    """Do not warn about notifications for a browser that has just left.

    A browser can leave between ``get_clients()`` and ``add_notification()`` in
    :meth:`Panel.notify_all`; viser then warns on stderr that the notification "will never be
    delivered". The race is harmless (the handle is dropped at once, and the departed client's
    buffer with it). Installed by every :class:`Panel` (idempotent), so also inside a
    ``warnings.catch_warnings`` block such as each pytest test.
    """
    warnings.filterwarnings("ignore", category=UserWarning,
                            message="Queued a NotificationShowMessage on a closed connection")


def speed_label(speed: float) -> str:
    """``"1×"``, ``"0.25×"`` or ``"max"``."""
    return "max" if math.isinf(speed) else f"{speed:g}×"


SPEEDS: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, SPEED_FASTEST)
SPEED_OPTIONS: tuple[str, ...] = tuple(speed_label(s) for s in SPEEDS)


def mode_name(mode: int) -> str:
    """``"adaptive"`` or ``"MPC"``."""
    return MODE_NAMES.get(mode, str(mode))


def status_text(snap: Snapshot) -> str:
    """The status line (docs/contracts.md, "Dashboard"), e.g. ``"t = 27.74 s · MPC"``.

    The time is the next sample's, and at the end of a run its last sample's: a 60 s run
    ends at ``t = 60.00 s``.
    """
    return f"t = {shown_time(snap):.2f} s · {mode_name(snap.mode)}"


def shown_time(snap: Snapshot) -> float:
    """The simulated time the status shows, s: never past the run's last sample."""
    return min(snap.t, max(snap.n_samples - 1, 0) * snap.dt)


def mode_badge(mode: int) -> str:
    """HTML of the colored mode indicator."""
    color = _MODE_COLORS.get(mode, "#495057")
    name = html.escape(mode_name(mode))
    return (f'<div style="padding:2px 0 4px 0"><span style="background:{color};color:white;'
            f'border-radius:4px;padding:2px 8px;font-weight:600">● {name}</span></div>')


def info_text(snap: Snapshot) -> str:
    """Play state, speed and the values waiting for Reset."""
    state = "playing" if snap.playing else ("finished" if snap.finished else "paused")
    line = f"{state} at {speed_label(snap.speed)}"
    if snap.playing:
        line += f" (measured {snap.measured_speed:.2f}× real time)"
    if snap.finished and not snap.playing:
        line += " · end of the run: Play restarts at t = 0"
    if snap.pending:
        line += " · on Reset: " + ", ".join(snap.pending)
    return line


def unused_path(path: Path) -> Path:
    """``path``, or the first of ``stem-2.rrd``, ``stem-3.rrd``, … that does not exist."""
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


def _colored(text: str, color: str) -> str:
    return f'<div style="color:{color};font-size:0.85em">{html.escape(text)}</div>'


class Panel:
    """Status, transport and session controls in the current GUI container.

    Parameters
    ----------
    server
        The viser server (notifications go to every connected client).
    runner
        Receives the transport commands.
    session
        Loads, perturbs and saves parameter sets.
    attach
        Subscribes a recorder to the run; returns the function that detaches it.
    record_path
        Default file of the Record toggle.
    record_dir
        The only folder the Record toggle writes to (default: the folder of
        ``record_path``, else ``recordings/`` in the current folder, created when needed).
    recorder_factory
        Builds the Record toggle's file recorder.
    """

    def __init__(self, server: viser.ViserServer, runner: Runner, session: Session,
                 attach: Callable[[RunRecorder], Callable[[], None]],
                 record_path: Path | None = None, record_dir: Path | None = None,
                 recorder_factory: RecorderFactory = rerun_file_recorder) -> None:
        ignore_departed_client_warnings()
        self._attach = attach
        self.server = server
        self.runner = runner
        self.session = session
        self.recorder_factory = recorder_factory
        if record_dir is None:
            record_dir = record_path.parent if record_path else Path.cwd() / DEFAULT_RECORDINGS
        self.record_dir = record_dir.absolute()
        gui = server.gui
        snap = runner.snapshot()
        self.status = gui.add_markdown(status_text(snap))
        self.mode = gui.add_html(mode_badge(snap.mode))
        self.info = gui.add_markdown(info_text(snap))
        self.message = gui.add_html("")
        self._shown: dict[str, Any] = {"status": status_text(snap), "mode": snap.mode,
                                       "info": info_text(snap), "playing": snap.playing,
                                       "error": None, "finished": snap.finished}
        self.play = gui.add_button("Pause" if snap.playing else "Play",
                                   hint="Play or pause the simulation (shared by all viewers).")
        self.step = gui.add_button("Step", hint="Pause and advance one sample (Δt).")
        self.step_mpc = gui.add_button("Step Δt_MPC", hint="Pause and advance one MPC interval.")
        self.reset = gui.add_button("Reset", hint="Restart at t = 0 with the current values "
                                    "(applies the values marked 'on Reset').")
        self.speed = gui.add_dropdown("Speed", options=SPEED_OPTIONS,
                                      initial_value=speed_label(snap.speed),
                                      hint="Simulated seconds per wall-clock second.")
        self.preset = gui.add_dropdown("Preset", options=self._preset_options(snap.preset),
                                       initial_value=self._preset_value(snap.preset),
                                       hint="Load a built-in or saved preset (restarts at t = 0).")
        with gui.add_folder("Plant change"):
            self.perturb = gui.add_button(
                "Plant change (−W*₀)", hint="Flip the sign of the true constant term W*₀ while "
                "running: the residual jumps and the supervisor switches back to adaptive.")
            self.restore = gui.add_button("Restore W*", hint="Set W* back to the preset's.")
        with gui.add_folder("Save & record", expand_by_default=False):
            self.save_name = gui.add_text("Preset name", initial_value="",
                                          hint="Letters, digits, '-' or '_'; not a built-in.")
            self.save = gui.add_button("Save preset", hint="Save the current values as a user "
                                       f"preset in {presets.user_dir()}.")
            default = record_path or self.record_dir / "clmpc-session.rrd"
            self.record_file = gui.add_text(
                "Recording file", initial_value=str(default),
                hint=f"A NAME.rrd file in {self.record_dir} (the only folder recordings go to).")
            self.record = gui.add_checkbox(
                "Record", initial_value=False,
                hint="Record the session to the .rrd file (rerun). An existing file is never "
                     "overwritten. Each Reset or preset load starts a new file next to it: "
                     "NAME-run2.rrd, NAME-run3.rrd, …")
        with gui.add_folder("Events"):
            self.events = gui.add_html(_colored("switches, plant changes and parameter changes "
                                                "appear here", _LEVEL_COLORS["INFO"]))
        self._log: deque[Event] = deque(maxlen=8)
        self._recorder: RunRecorder | None = None
        # the name asked for, the first file written, the file shown (a run's)
        self._record_request = self._record_base = self._record_shown = default
        self._detach: Callable[[], None] | None = None
        self._record_lock = threading.RLock()
        self._last_toast: dict[str, float] = {}
        self._wire()

    # ------------------------------------------------------------------ callbacks
    def _wire(self) -> None:
        r = self.runner
        self.play.on_click(lambda e: self.toggle_play(e.client))
        self.step.on_click(lambda e: r.step())
        self.step_mpc.on_click(lambda e: r.step_mpc_interval())
        self.reset.on_click(lambda e: self.reset_run())
        self.perturb.on_click(lambda e: self.perturb_plant(e.client))
        self.restore.on_click(lambda e: self.restore_plant(e.client))
        self.save.on_click(lambda e: self.save_preset(self.save_name.value.strip(), e.client))

        @self.speed.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and self.speed.value in SPEED_OPTIONS:
                r.set_speed(SPEEDS[SPEED_OPTIONS.index(self.speed.value)])

        @self.preset.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and self.preset.value != CURRENT:
                self.load_preset(self.preset.value, event.client)

        @self.record.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self.follow_toggle(event.client)

    def toggle_play(self, client: viser.ClientHandle | None = None) -> bool:
        """The Play/Pause button: toggle the play state; return it."""
        playing = self.runner.toggle()
        if not playing and self.runner.error:
            self.show_message("refused", "the run is paused by an error; press Reset", client)
        self.play.label = "Pause" if playing else "Play"
        return playing

    def reset_run(self) -> None:
        """The Reset button: restart at t = 0 and clear the message line."""
        self.runner.reset()
        self.message.content = ""

    def perturb_plant(self, client: viser.ClientHandle | None = None) -> bool:
        """The plant-change button (flip W*₀); False if refused."""
        try:
            self.session.perturb_plant()
        except ParamError as exc:
            self.show_message("refused", f"refused: {exc}", client)
            return False
        return True

    def restore_plant(self, client: viser.ClientHandle | None = None) -> bool:
        """The Restore W* button; False if refused."""
        try:
            self.session.restore_plant()
        except ParamError as exc:
            self.show_message("refused", f"refused: {exc}", client)
            return False
        return True

    def load_preset(self, name: str, client: viser.ClientHandle | None = None) -> bool:
        """Load the listed preset ``name`` (the Preset dropdown); False if refused."""
        try:
            self.session.load_preset(name)
        except (ParamError, OSError) as exc:
            self.show_message("refused", f"preset not loaded: {exc}", client)
            self.sync_preset(self.runner.params["name"])
            return False
        self.message.content = ""
        self.notify_all(f"Preset '{name}' loaded", "Restarted at t = 0.", "blue")
        return True

    def save_preset(self, name: str, client: viser.ClientHandle | None = None) -> Path | None:
        """Save the accepted values as user preset ``name`` (the Save button)."""
        try:
            path = self.session.save_preset(name)
        except (ParamError, OSError) as exc:
            self.show_message("refused", f"preset not saved: {exc}", client)
            return None
        self.preset.options = self._preset_options(name)
        self.preset.value = name
        self.show_message("info", f"saved preset '{name}' to {path}", client)
        return path

    # ------------------------------------------------------------------ recording
    def follow_toggle(self, client: viser.ClientHandle | None = None) -> None:
        """Start or stop recording as the Record checkbox says *now*.

        viser runs callbacks on a thread pool, so an off and an on in quick succession may
        run in either order; each acts on the checkbox's latest value, so the last one
        leaves the recording as the checkbox shows it.
        """
        with self._record_lock:
            if self.record.value and self._recorder is None:
                self.start_recording(self.record_file.value, client)
            elif not self.record.value and self._recorder is not None:
                self.stop_recording(uncheck=False)  # a later "on" may have come meanwhile

    def start_recording(self, path: Path | str,
                        client: viser.ClientHandle | None = None) -> bool:
        """Record every following step to ``path`` (rerun .rrd); False if refused.

        ``path`` must be a ``NAME.rrd`` in :attr:`record_dir` (see
        :func:`~clmpc_app.dashboard.session.recording_target`). An existing file is never
        overwritten: a numbered sibling is used instead.
        """
        with self._record_lock:
            if self._recorder is not None:
                return True
            try:
                target = recording_target(str(path), self.record_dir)
                self.record_dir.mkdir(parents=True, exist_ok=True)
                path = unused_path(target)
            except (ParamError, OSError) as exc:
                self.show_message("refused", f"{exc}", client)
                self.record.value = False
                return False
            try:
                rec = self.recorder_factory(path, self.runner.params)
            except Exception as exc:  # missing module, rerun or disk errors
                self.show_message("refused", f"cannot record: {type(exc).__name__}: {exc}",
                                  client)
                self.record.value = False
                return False
            self.adopt_recording(rec, path, client)
            self._record_request = target  # the next recording is numbered from this name
            return True

    def adopt_recording(self, rec: RunRecorder, path: Path,
                        client: viser.ClientHandle | None = None) -> None:
        """Make the running file recorder ``rec`` (writing ``path``) the Record toggle's."""
        self._recorder = rec
        self._record_request = self._record_base = self._record_shown = path
        self._detach = self._attach(rec)
        self.record.value = True
        self.record_file.value = str(path)
        self.show_message("info", f"recording to {path}", client)

    def follow_recording(self) -> None:
        """Show the file a new run is recorded to (UI thread; after a Reset or preset load)."""
        with self._record_lock:  # not while the recording starts or stops
            rec = self._recorder
            path = rec.path if rec is not None else None
            if path is None or path == self._record_shown:
                return
            self._record_shown = path
            self.record_file.value = str(path)
            self.show_message("info", f"new run: recording to {path.name} (each Reset or "
                              f"preset load starts a new file next to "
                              f"{self._record_base.name})", None)

    @property
    def recorder(self) -> RunRecorder | None:
        """The Record toggle's recorder, or None."""
        return self._recorder

    def stop_recording(self, uncheck: bool = True) -> None:
        """Close the Record toggle's recording (every file gets its footer).

        ``uncheck``: also clear the Record checkbox (not when the checkbox asked for it).
        """
        with self._record_lock:
            rec, self._recorder = self._recorder, None
            if self._detach is not None:
                self._detach()
                self._detach = None
            if rec is not None:
                rec.close()
                files = list(rec.files)
                more = f" and {len(files) - 1} run files up to {files[-1].name}" \
                    if len(files) > 1 else ""
                self.show_message("info", f"recording saved to {self._record_base}{more}",
                                  None)
                self.record_file.value = str(self._record_request)
            if uncheck:
                self.record.value = False

    # ------------------------------------------------------------------ display
    def show_message(self, kind: str, text: str, client: viser.ClientHandle | None) -> None:
        """Show ``text`` in the message line; a refusal also pops up for ``client``."""
        color = {"refused": _LEVEL_COLORS["ERROR"], "error": _LEVEL_COLORS["ERROR"],
                 "on_reset": _LEVEL_COLORS["WARN"]}.get(kind, _LEVEL_COLORS["INFO"])
        self.message.content = _colored(("⚠ " if kind in ("refused", "error") else "")
                                        + text, color)
        if kind == "refused" and client is not None:
            client.add_notification("Value refused", text, auto_close_seconds=8.0, color="red")

    def notify_all(self, title: str, body: str, color: str, min_interval: float = 0.5) -> None:
        """A notification in every connected browser (rate-limited per title)."""
        now = time.monotonic()
        if now - self._last_toast.get(title, -math.inf) < min_interval:
            return
        self._last_toast[title] = now
        for client in self.server.get_clients().values():
            client.add_notification(title, body, auto_close_seconds=6.0,
                                    color=color)  # type: ignore[arg-type]

    def on_event(self, event: Event) -> None:
        """Show an event of the run (UI thread): log it, notify switches and failures."""
        log = self._log
        if log and event.kind == "param_change" == log[0].kind and \
                event.text.split(":")[0] == log[0].text.split(":")[0]:
            log.popleft()
        log.appendleft(event)
        toast = _TOASTS.get(event.kind)
        if toast is not None:
            self.notify_all(toast[0], f"t = {event.t:.2f} s: {event.text}", toast[1])
        elif event.level == "ERROR":
            self.notify_all("Simulation paused", event.text, "red")
        self.events.content = "".join(
            _colored(f"{e.t:.2f} s  {e.text}", _LEVEL_COLORS.get(e.level, "#495057"))
            for e in log)

    def clear_events(self) -> None:
        """Start the event list of a new run (UI thread; after a Reset or preset load)."""
        self._log.clear()
        self.events.content = _colored("switches, plant changes and parameter changes of "
                                       "this run appear here", _LEVEL_COLORS["INFO"])

    def update(self, snap: Snapshot) -> None:
        """Refresh the status line, mode badge and info line (UI thread)."""
        shown = self._shown
        text = status_text(snap)
        if text != shown["status"]:
            self.status.content = shown["status"] = text
        if snap.mode != shown["mode"]:
            shown["mode"] = snap.mode
            self.mode.content = mode_badge(snap.mode)
        info = info_text(snap)
        if info != shown["info"]:
            self.info.content = shown["info"] = info
        if snap.playing != shown["playing"]:
            shown["playing"] = snap.playing
            self.play.label = "Pause" if snap.playing else "Play"
        if snap.finished != shown["finished"]:
            shown["finished"] = snap.finished
            if snap.finished:
                self.notify_all("End of the run", f"t = {shown_time(snap):.2f} s. Play "
                                "restarts at t = 0.", "blue")
        if snap.error != shown["error"]:
            shown["error"] = snap.error
            if snap.error:
                self.show_message("error", f"{snap.error} — press Reset", None)
        label = speed_label(snap.speed)
        if self.speed.value != label:
            self.speed.value = label

    def sync_preset(self, name: str) -> None:
        """Show ``name`` in the Preset dropdown."""
        self.preset.options = self._preset_options(name)
        self.preset.value = self._preset_value(name)

    def _preset_options(self, current: str) -> tuple[str, ...]:
        names = self.session.preset_names()
        return names if current in names else (CURRENT, *names)

    def _preset_value(self, current: str) -> str:
        return current if current in self._preset_options(current) else CURRENT
