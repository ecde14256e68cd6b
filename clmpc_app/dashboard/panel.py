"""The top of the side panel: status line, learning summary, transport, speed, presets with
the "modified" mark and Revert, plant change, recording, messages and the event log
(docs/contracts.md, "Dashboard").

Every callback only issues commands to the :class:`~clmpc_app.runner.Runner` (through the
:class:`~clmpc_app.dashboard.session.Session` for whole parameter sets, reverts and the
plant change). The displays are refreshed on the dashboard's UI thread (:meth:`Panel.update`).
"""

from __future__ import annotations

import html
import math
import re
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from ..config import presets
from ..core.params import ParamError
from ..core.records import MODE_NAMES, Event
from ..runner import SEEK_KINDS, SPEED_FASTEST, Runner, Snapshot
from .recorder_link import RecorderFactory, RunRecorder, rerun_file_recorder
from .session import (
    DEFAULT_RECORDINGS,
    Session,
    change_text,
    number,
    plant_change_text,
    recording_target,
)
from .summary import LearningSummary

CURRENT = "(current)"
#: Seconds between refreshes of the info and learning lines while the run plays.
SLOW_TEXT_S = 0.5
_MODE_COLORS = {0: "#1c7ed6", 1: "#e8590c"}
_TOASTS = {
    "switch_to_mpc": ("Switch to MPC", "orange"),
    "switch_back": ("Switch back to adaptive", "yellow"),
    "plant_change": ("Plant change", "grape"),
}
_LEVEL_COLORS = {"ERROR": "#c92a2a", "WARN": "#e67700", "INFO": "#495057"}
#: What "Run to next event" stops at, in words (the runner's ``SEEK_KINDS``).
SEEK_WORDS = {"switch_to_mpc": "switch to MPC", "switch_back": "switch back to adaptive",
              "full_rank": "full rank of the history stack"}
#: The info line while no browser is connected yet (``clmpc serve``).
WAITING = "waiting for a browser: the run starts when the first browser connects"
#: Diff lines shown under the Preset dropdown (the rest are counted).
MAX_DIFF_LINES = 8
NONE_MODIFIED = "(none)"
_W_CHANGE = re.compile(r"^plant\.W: \[([^\]]*)\] -> \[([^\]]*)\](.*)$")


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


def info_text(snap: Snapshot, waiting: bool = False, plant: str = "") -> str:
    """Play state, speed, the values waiting for Reset and what Reset does to W*.

    Parameters
    ----------
    waiting
        No browser has connected yet (``clmpc serve`` starts the run on the first one).
    plant
        What the next Reset does to a changed W*, e.g. ``"Reset restores W*"`` ("" if W* is
        the preset's).
    """
    if waiting:
        line = WAITING
    elif snap.seeking:
        line = "seeking the next event… (" + ", ".join(SEEK_WORDS[k] for k in SEEK_KINDS) + ")"
    else:
        state = "playing" if snap.playing else ("finished" if snap.finished else "paused")
        line = f"{state} at {speed_label(snap.speed)}"
        if snap.playing:
            line += f" (measured {snap.measured_speed:.2f}× real time)"
        if snap.finished and not snap.playing:
            line += " · end of the run: Play restarts at t = 0"
    if snap.pending:
        line += " · on Reset: " + ", ".join(snap.pending)
    if plant:
        line += f" · {plant}"
    return line


def event_text(event: Event) -> str:
    """The text an event is listed with: a change of W* names the elements that changed
    (``"plant.W: W*₀ 0.8 → −0.8 (plant change)"``), not two raw 6-vectors."""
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
    return f"plant.W: {plant_change_text(old, new)}{match.group(3)}"


def modified_html(preset: str, changes: dict[str, tuple[Any, Any]]) -> str:
    """The mark under the Preset dropdown: ``"paper · modified: 2"`` and the diff lines."""
    name = html.escape(preset)
    if not changes:
        return (f'<div style="font-size:0.85em;color:{_LEVEL_COLORS["INFO"]}">'
                f'<b>{name}</b> · as loaded</div>')
    lines = [change_text(k, old, new) for k, (old, new) in changes.items()]
    shown = lines[:MAX_DIFF_LINES]
    if len(lines) > MAX_DIFF_LINES:
        shown.append(f"… and {len(lines) - MAX_DIFF_LINES} more")
    diff = "<br>".join(html.escape(line) for line in shown)
    return (f'<div style="font-size:0.85em"><b>{name}</b> · '
            f'<span style="color:{_LEVEL_COLORS["WARN"]};font-weight:600">modified: '
            f'{len(lines)}</span></div>'
            f'<div style="font-size:0.8em;color:{_LEVEL_COLORS["WARN"]};'
            f'padding:0 0 4px 0">{diff}</div>')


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
        self.summary = LearningSummary(runner.params)
        self.learning = gui.add_markdown(self.summary.text())
        self.message = gui.add_html("")
        self._waiting = False
        self._shown: dict[str, Any] = {"status": status_text(snap), "mode": snap.mode,
                                       "info": info_text(snap), "playing": snap.playing,
                                       "error": None, "finished": snap.finished,
                                       "learning": self.learning.content,
                                       "base": None, "params": None, "modified": ()}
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
        self.preset = gui.add_dropdown("Preset", options=self._preset_options(snap.preset),
                                       initial_value=self._preset_value(snap.preset),
                                       hint="Load a built-in or saved preset (restarts at t = 0).")
        self.modified_mark = gui.add_html(modified_html(session.base["name"], {}))
        self.revert_key = gui.add_dropdown(
            "Modified", options=(NONE_MODIFIED,), initial_value=NONE_MODIFIED, visible=False,
            hint="A value that differs from the loaded preset; Revert sets it back.")
        self.revert_one = gui.add_button(
            "Revert", visible=False, hint="Set the chosen value back to the preset's (a value "
            "marked 'on Reset' is applied on Reset).")
        self.revert_all = gui.add_button(
            "Revert all", visible=False, hint="Set every modified value back to the preset's.")
        with gui.add_folder("Plant change"):
            self.perturb = gui.add_button(
                "Plant change (−W*₀)", hint="Set the true constant term W*₀ to minus the "
                "preset's while running: the residual jumps and the supervisor switches back "
                "to adaptive. Pressing it again changes nothing more.")
            self.restore = gui.add_button("Restore W*", hint="Set W* back to the preset's.")
            self.keep_plant = gui.add_checkbox(
                "Keep plant change on Reset", initial_value=session.keep_plant_change,
                hint="Unchecked: Reset (and Play after the end) restores the preset's W*. "
                     "Checked: the next run keeps the changed W*.")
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
        self._display_lock = threading.Lock()
        self._unsubscribe = (
            runner.records.subscribe(self.summary.push),
            runner.rebuilds.subscribe(lambda rebuilt: self.summary.clear(rebuilt.params)),
            runner.param_changes.subscribe(lambda change: self.summary.set_thresholds(
                change.params)),
        )
        self._wire()

    def close(self) -> None:
        """Stop following the run (the dashboard is stopping)."""
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe = ()

    # ------------------------------------------------------------------ callbacks
    def _wire(self) -> None:
        r = self.runner
        self.play.on_click(lambda e: self.toggle_play(e.client))
        self.step.on_click(lambda e: r.step())
        self.to_event.on_click(lambda e: self.run_to_event(e.client))
        self.step_mpc.on_click(lambda e: r.step_mpc_interval())
        self.reset.on_click(lambda e: self.reset_run())
        self.perturb.on_click(lambda e: self.perturb_plant(e.client))
        self.restore.on_click(lambda e: self.restore_plant(e.client))
        self.revert_one.on_click(lambda e: self.revert(self.revert_key.value, e.client))
        self.revert_all.on_click(lambda e: self.revert(None, e.client))

        @self.keep_plant.on_update
        def _(event: viser.GuiEvent) -> None:
            self.session.keep_plant_change = bool(self.keep_plant.value)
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
        """The Play/Pause button: toggle the play state; return it.

        Play at the end of a run restarts it at t = 0 (a new run: a plant change is undone
        as on Reset) and says so in every browser.
        """
        snap = self.runner.snapshot()
        restart = snap.finished and not snap.playing and snap.error is None
        undone = self.session.prepare_new_run() if restart else None
        playing = self.runner.toggle()
        if not playing and self.runner.error:
            self.show_message("refused", "the run is paused by an error; press Reset", client)
        self.play.label = "Pause" if playing else "Play"
        if restart and playing:
            self._say_undone(undone, "Play")
            self.notify_all("Restarted at t = 0", "The run had ended; Play started a new one "
                            "at t = 0.", "blue")
        return playing

    def run_to_event(self, client: viser.ClientHandle | None = None) -> bool:
        """The Run-to-next-event button; False if the run cannot advance (Reset first)."""
        if not self.runner.run_to_event():
            self.show_message("refused", "the run has ended or is paused by an error: press "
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
        self.message.content = ""
        self._say_undone(undone, "Reset")

    def _say_undone(self, undone: tuple[float, ...] | None, what: str) -> None:
        if undone is None:
            return
        text = plant_change_text(undone, tuple(self.session.base["plant.W"]))
        self.runner.note(f"{what} restored the preset's W* ({text})", "info")
        self.show_message("info", f"{what} restored the preset's W* ({text}); check 'Keep "
                          "plant change on Reset' to keep a plant change", None)

    def perturb_plant(self, client: viser.ClientHandle | None = None) -> bool:
        """The plant-change button: W*₀ = −(the preset's W*₀); True if W* changed.

        Pressed again it changes nothing ("already changed"); Restore W* undoes it.
        """
        session = self.session
        current = tuple(self.runner.params["plant.W"])
        target = session.plant_change_target()
        if current[0] == target[0]:
            self.show_message("info", f"already changed: W*₀ is {number(current[0])}, minus "
                              f"the preset's {number(session.base['plant.W'][0])} (Restore "
                              "W* undoes it)", client)
            return False
        try:
            session.perturb_plant(target)
        except ParamError as exc:
            self.show_message("refused", f"refused: {exc}", client)
            return False
        self.show_message("info", f"plant change: {plant_change_text(current, target)}",
                          client)
        return True

    def restore_plant(self, client: viser.ClientHandle | None = None) -> bool:
        """The Restore W* button: W* = the preset's; True if W* changed."""
        session = self.session
        base = tuple(session.base["plant.W"])
        current = tuple(self.runner.params["plant.W"])
        if current == base and tuple(self.runner.sim_params["plant.W"]) == base:
            self.show_message("info", "W* is the preset's already", client)
            return False
        try:
            session.restore_plant()
        except ParamError as exc:
            self.show_message("refused", f"refused: {exc}", client)
            return False
        self.show_message("info", f"W* restored: {plant_change_text(current, base)}", client)
        return True

    def revert(self, key: str | None, client: viser.ClientHandle | None = None) -> bool:
        """Revert ``key`` (None: every modified value) to the preset's; False if refused.

        Live values apply at the next step, rebuild-only ones on Reset (the info line lists
        them), as for any change.
        """
        changes = self.session.modified()
        if key is not None and key not in changes:
            self.show_message("refused", f"{key} is not modified" if key != NONE_MODIFIED
                              else "nothing is modified", client)
            return False
        if not changes:
            self.show_message("info", "nothing to revert: every value is the preset's", client)
            return False
        keys = tuple(changes) if key is None else (key,)
        try:
            result = self.session.revert(keys)
        except ParamError as exc:
            self.show_message("refused", f"refused: {exc}; revert the other value first, or "
                              "Revert all", client)
            return False
        done = ", ".join(change_text(k, *reversed(changes[k])) for k in keys)
        later = f"; on Reset: {', '.join(result.on_reset)}" if result.on_reset else ""
        self.show_message("on_reset" if result.on_reset else "info",
                          f"reverted {done}{later}", client)
        self.refresh_modified()
        return True

    def set_waiting(self, flag: bool) -> None:
        """Say in the info line that the run waits for the first browser (``clmpc serve``)."""
        self._waiting = bool(flag)
        info = info_text(self.runner.snapshot(), self._waiting, self.plant_note())
        self.info.content = self._shown["info"] = info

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
        self.refresh_modified()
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
        self.refresh_modified()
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
            self.notify_all(toast[0], f"t = {event.t:.2f} s: {event_text(event)}", toast[1])
        elif event.level == "ERROR":
            self.notify_all("Simulation paused", event.text, "red")
        self.events.content = "".join(
            _colored(f"{e.t:.2f} s  {event_text(e)}", _LEVEL_COLORS.get(e.level, "#495057"))
            for e in log)

    def clear_events(self) -> None:
        """Start the event list of a new run (UI thread; after a Reset or preset load)."""
        self._log.clear()
        self.events.content = _colored("switches, plant changes and parameter changes of "
                                       "this run appear here", _LEVEL_COLORS["INFO"])

    def plant_note(self) -> str:
        """What the next Reset does to a changed W* ("" if W* is the preset's)."""
        if not self.session.plant_changed():
            return ""
        return ("Reset keeps the plant change" if self.session.keep_plant_change
                else "Reset restores W*")

    def update(self, snap: Snapshot) -> None:
        """Refresh the status line, mode badge, learning summary, info line and the
        "modified" mark (UI thread)."""
        shown = self._shown
        text = status_text(snap)
        if text != shown["status"]:
            self.status.content = shown["status"] = text
        if snap.mode != shown["mode"]:
            shown["mode"] = snap.mode
            self.mode.content = mode_badge(snap.mode)
        # While playing, the info and summary lines (their numbers change every sample)
        # refresh at most every SLOW_TEXT_S: every browser re-renders a markdown update.
        now = time.monotonic()
        due = not snap.playing or snap.playing != shown["playing"] or \
            now - shown.get("text_at", -math.inf) >= SLOW_TEXT_S
        if due:
            shown["text_at"] = now
            info = info_text(snap, self._waiting, self.plant_note())
            if info != shown["info"]:
                self.info.content = shown["info"] = info
            learning = self.summary.text()
            if learning != shown["learning"]:
                self.learning.content = shown["learning"] = learning
        self.refresh_modified()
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

    def refresh_modified(self) -> None:
        """Show how the accepted values differ from the loaded preset (the "modified" mark,
        the Revert dropdown); only when either changed."""
        with self._display_lock:
            shown = self._shown
            base, params = self.session.base, self.runner.params
            if base is shown["base"] and params is shown["params"]:
                return
            shown["base"], shown["params"] = base, params
            changes = self.session.modified()
            self.modified_mark.content = modified_html(base["name"], changes)
            keys = tuple(changes)
            if keys == shown["modified"]:
                return
            shown["modified"] = keys
            if keys:
                chosen = self.revert_key.value
                self.revert_key.options = keys
                self.revert_key.value = chosen if chosen in keys else keys[0]
            else:
                self.revert_key.options = (NONE_MODIFIED,)
                self.revert_key.value = NONE_MODIFIED
            for handle in (self.revert_key, self.revert_one, self.revert_all):
                handle.visible = bool(keys)

    def modified_keys(self) -> tuple[str, ...]:
        """The keys the Revert dropdown offers (empty when nothing is modified)."""
        return tuple(self._shown["modified"])

    def sync_preset(self, name: str) -> None:
        """Show ``name`` in the Preset dropdown."""
        self.preset.options = self._preset_options(name)
        self.preset.value = self._preset_value(name)

    def _preset_options(self, current: str) -> tuple[str, ...]:
        names = self.session.preset_names()
        return names if current in names else (CURRENT, *names)

    def _preset_value(self, current: str) -> str:
        return current if current in self._preset_options(current) else CURRENT
