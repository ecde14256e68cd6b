"""The top of the side panel, composed of one view per job (docs/contracts.md, "Dashboard").

From top to bottom: :class:`~.status_view.StatusView` (status line, mode badge, info line,
learning summary), :class:`~.messages.Messages` (the message line and the notifications),
:class:`~.transport.Transport` (Play/Pause, Step, Run to next event, Step Δt_MPC, Reset,
Speed), :class:`~.preset_view.PresetView` (Preset, the "modified" mark, Revert), the Plant
change folder (:class:`~.plant_view.PlantChangeView`), the "Save & record" folder (Save
preset, then :class:`~.record_view.RecordView`) and the Events folder
(:class:`~.event_log.EventLog`).

Every callback only issues commands to the :class:`~clmpc_app.runner.Runner` (through the
:class:`~clmpc_app.dashboard.session.Session` for whole parameter sets, reverts and the
plant change). The displays are refreshed on the dashboard's UI thread (:meth:`Panel.update`).
The views know each other only through what they are given: the one :class:`Messages`,
the session and the runner.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import viser

from ..runner import Runner, Snapshot
from .event_log import EventLog
from .messages import Messages
from .plant_view import PlantChangeView
from .preset_view import PresetView
from .record_view import RecordView
from .recorder_link import RecorderFactory, RunRecorder, rerun_file_recorder
from .session import Session
from .status_view import StatusView
from .transport import Transport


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
        gui = server.gui
        snap = runner.snapshot()
        self.status_view = StatusView(gui, runner, session, snap)
        self.messages = Messages(server)
        self.transport = Transport(gui, runner, session, self.messages, snap)
        self.presets = PresetView(gui, runner, session, self.messages, snap)
        with gui.add_folder("Plant change"):
            self.plant_change = PlantChangeView(gui, runner, session, self.messages)
        with gui.add_folder("Save & record", expand_by_default=False):
            self.presets.add_save_controls(gui)
            self.recording = RecordView(gui, runner, self.messages, attach, record_path,
                                        record_dir, recorder_factory)
        with gui.add_folder("Events"):
            self.event_log = EventLog(gui, self.messages)

    def update(self, snap: Snapshot) -> None:
        """Refresh the status line, mode badge, learning summary, info line, the "modified"
        mark, the Play label and the speed shown (UI thread)."""
        self.status_view.update(snap)
        self.presets.refresh_modified()
        self.transport.update(snap)

    def close(self) -> None:
        """Stop following the run (the dashboard is stopping)."""
        self.status_view.close()
        self.recording.close()
