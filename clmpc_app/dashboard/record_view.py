"""The Record toggle of the side panel and its file (docs/contracts.md, "Dashboard";
docs/dashboard-security.md for the one folder recordings go to).

The recorder is built by a :data:`~clmpc_app.dashboard.recorder_link.RecorderFactory` and fed
from the run through the ``attach`` function it is given, so this module never imports rerun.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from ..core.params import ParamError
from ..runner import Rebuilt, Runner
from .messages import Messages
from .recorder_link import RecorderFactory, RunRecorder, rerun_file_recorder
from .session import DEFAULT_RECORDINGS, recording_target


def unused_path(path: Path) -> Path:
    """``path``, or the first of ``stem-2.rrd``, ``stem-3.rrd``, … that does not exist."""
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


class RecordView:
    """The Recording file and the Record toggle: record the session to a rerun file.

    Parameters
    ----------
    gui
        Where the file name and the checkbox are added (the current container: the panel's
        "Save & record" folder).
    runner
        Its parameters start each recording.
    messages
        Where refusals and the files written are said.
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

    def __init__(self, gui: viser.GuiApi, runner: Runner, messages: Messages,
                 attach: Callable[[RunRecorder], Callable[[], None]],
                 record_path: Path | None = None, record_dir: Path | None = None,
                 recorder_factory: RecorderFactory = rerun_file_recorder) -> None:
        self._attach = attach
        self.runner = runner
        self.messages = messages
        self.recorder_factory = recorder_factory
        if record_dir is None:
            record_dir = record_path.parent if record_path else Path.cwd() / DEFAULT_RECORDINGS
        self.record_dir = record_dir.absolute()
        default = record_path or self.record_dir / "clmpc-session.rrd"
        self.record_file = gui.add_text(
            "Recording file", initial_value=str(default),
            hint=f"A NAME.rrd file in {self.record_dir} (the only folder recordings go to).")
        self.record = gui.add_checkbox(
            "Record", initial_value=False,
            hint="Record the session to the .rrd file (rerun). An existing file is never "
                 "overwritten. Each Reset or preset load starts a new file next to it: "
                 "NAME-run2.rrd, NAME-run3.rrd, …")
        self._recorder: RunRecorder | None = None
        # the name asked for, the first file written, the file shown (a run's)
        self._record_request = self._record_base = self._record_shown = default
        self._detach: Callable[[], None] | None = None
        self._record_lock = threading.RLock()
        #: Why the last recording failed (a full disk), or None: ``clmpc serve`` exits with
        #: status 2 and this line when it is set.
        self.failure: str | None = None
        #: Record was ticked after the run had ended: the file to start with the next run.
        self._armed: Path | None = None
        self._unsubscribe = runner.rebuilds.subscribe(self._on_rebuild)

        @self.record.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self.follow_toggle(event.client)

    @property
    def recorder(self) -> RunRecorder | None:
        """The Record toggle's recorder, or None (once a stopped one's files are closed)."""
        with self._record_lock:
            return self._recorder

    def follow_toggle(self, client: viser.ClientHandle | None = None) -> None:
        """Start or stop recording as the Record checkbox says *now*.

        viser runs callbacks on a thread pool, so an off and an on in quick succession may
        run in either order; each acts on the checkbox's latest value, so the last one
        leaves the recording as the checkbox shows it.
        """
        with self._record_lock:
            if self.record.value and self._recorder is None and self._armed is None:
                self.start_recording(self.record_file.value, client)
            elif not self.record.value and self._armed is not None:
                self._armed = None
                self.messages.show("info", "not recording (the next run is not recorded)",
                                   client)
            elif not self.record.value and self._recorder is not None:
                self.stop_recording(uncheck=False)  # a later "on" may have come meanwhile

    @property
    def armed(self) -> Path | None:
        """The file the next run is recorded to (Record ticked after the run ended)."""
        return self._armed

    def start_recording(self, path: Path | str,
                        client: viser.ClientHandle | None = None) -> bool:
        """Record every following step to ``path`` (rerun .rrd); False if refused.

        ``path`` must be a ``NAME.rrd`` in :attr:`record_dir` (see
        :func:`~clmpc_app.dashboard.session.recording_target`). An existing file is never
        overwritten: a numbered sibling is used instead.

        After the run has ended nothing would be recorded until the next run, which would go
        to ``NAME-run2.rrd`` and leave ``NAME.rrd`` empty (issue 22, item 13): the file is
        then opened when the next run starts (Play restarts it, or Reset, or a preset load),
        and the message says so.
        """
        with self._record_lock:
            if self._recorder is not None:
                return True
            try:
                target = recording_target(str(path), self.record_dir)
                self.record_dir.mkdir(parents=True, exist_ok=True)
                path = unused_path(target)
            except (ParamError, OSError) as exc:
                self.messages.show("refused", f"{exc}", client)
                self.record.value = False
                return False
            snap = self.runner.snapshot()
            if snap.finished and not snap.playing:
                self._armed = target
                self.messages.show("info", f"the run has ended: recording to {path.name} "
                                   "starts with the next run (Play restarts it at t = 0; "
                                   "Reset too)", client)
                return True
            return self._open(target, path, self.runner.params, client)

    def _on_rebuild(self, rebuilt: Rebuilt) -> None:
        """A new run: start the recording that waits for it (the runner's thread, before
        the run's first sample)."""
        if self._armed is None:
            return
        with self._record_lock:
            target, self._armed = self._armed, None
            if target is None or self._recorder is not None or not self.record.value:
                return
            try:
                path = unused_path(target)
            except OSError as exc:
                self.messages.show("refused", f"{exc}", None)
                self.record.value = False
                return
            self._open(target, path, rebuilt.params, None)

    def _open(self, target: Path, path: Path, params: Any,
              client: viser.ClientHandle | None) -> bool:
        """Start the recorder writing ``path`` (asked for as ``target``)."""
        with self._record_lock:
            try:
                rec = self.recorder_factory(path, params)
            except Exception as exc:  # missing module, rerun or disk errors
                self.messages.show("refused", f"cannot record: {type(exc).__name__}: {exc}",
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
        self.messages.show("info", f"recording to {path}", client)

    def follow_recording(self) -> None:
        """Show the file a new run is recorded to (UI thread; after a Reset or preset load),
        and end a recording whose file could not be written (a full disk)."""
        with self._record_lock:  # not while the recording starts or stops
            rec = self._recorder
            if rec is not None and rec.failure:
                self.stop_recording()
                return
            path = rec.path if rec is not None else None
            if path is None or path == self._record_shown:
                return
            self._record_shown = path
            self.record_file.value = str(path)
            self.messages.show("info", f"new run: recording to {path.name} (each Reset or "
                               f"preset load starts a new file next to "
                               f"{self._record_base.name})", None)

    def close(self) -> None:
        """Stop waiting for the next run (the dashboard is stopping)."""
        self._unsubscribe()
        self._armed = None

    def stop_recording(self, uncheck: bool = True) -> None:
        """Close the Record toggle's recording (every file gets its footer).

        ``uncheck``: also clear the Record checkbox (not when the checkbox asked for it).
        """
        self._armed = None
        with self._record_lock:
            rec, self._recorder = self._recorder, None
            if self._detach is not None:
                self._detach()
                self._detach = None
            failure = None
            if rec is not None:
                try:
                    rec.close()
                    failure = rec.failure
                except (OSError, RuntimeError) as exc:     # its file could not be written
                    failure = rec.failure or str(exc)
                if failure:
                    self.messages.show("error", f"recording failed: {failure}", None)
                    self.messages.notify_all("Recording failed", failure, "red")
                else:
                    files = list(rec.files)
                    more = f" and {len(files) - 1} run files up to {files[-1].name}" \
                        if len(files) > 1 else ""
                    self.messages.show("info", f"recording saved to {self._record_base}{more}",
                                       None)
                self.record_file.value = str(self._record_request)
            if uncheck:
                self.record.value = False
            if failure:
                self.failure = failure      # last: the view is in its final state by now
