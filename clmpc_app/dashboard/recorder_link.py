"""Wiring a recorder to a :class:`~clmpc_app.runner.Runner`, through a typed Protocol.

The dashboard never imports rerun itself: it reaches :class:`clmpc_app.outputs.recording.Recorder`
(or a test's stand-in) through :class:`RunRecorder`, and builds file recorders with a
:data:`RecorderFactory`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol

from ..core.params import Params
from ..core.records import Event, StepRecord
from ..runner import Runner
from ..runner.topics import Unsubscribe


class RunRecorder(Protocol):
    """What the dashboard needs from a recorder (:class:`clmpc_app.outputs.recording.Recorder`)."""

    @property
    def path(self) -> Path | None:
        """The file being written now, or None (a live stream only)."""
        ...

    @property
    def files(self) -> list[Path]:
        """Every file written so far, in order (one per run)."""
        ...

    #: Why the file could not be written (a full disk), or None; the file recording has
    #: stopped and its unfinished file is gone when it is set.
    failure: str | None

    def log(self, rec: StepRecord) -> None:
        """One sample, on the simulation thread."""
        ...

    def log_event(self, event: Event) -> None:
        """An event that is in no record (any thread)."""
        ...

    def new_run(self, params: Mapping[str, Any]) -> None:
        """A Reset or preset load: t restarts at 0."""
        ...

    def set_params(self, params: Mapping[str, Any]) -> None:
        """Accepted parameters changed (thresholds shown in the plots)."""
        ...

    def flush(self) -> None:
        """Send what is buffered now."""
        ...

    def close(self, reason: str | None = None) -> None:
        """Finish every sink; idempotent."""
        ...


#: What a recorder's ``log`` raises when its file can no longer be written (a full disk):
#: rerun's recorder raises a ``RecorderError``, a ``RuntimeError``.
RecorderFailed = RuntimeError

#: Builds a recorder writing a file: ``factory(path, params)``.
RecorderFactory = Callable[[Path, Params], RunRecorder]


def rerun_file_recorder(path: Path, params: Params) -> RunRecorder:
    """The default :data:`RecorderFactory`: a rerun file recording (imports rerun lazily)."""
    from ..outputs.recording import Recorder

    return Recorder.to_file(path, params)


def flush_recorder(recorder: RunRecorder) -> None:
    """``recorder.flush()``; a file that can no longer be written is left to the Record view
    (``recorder.failure`` is set), anything else is raised."""
    try:
        recorder.flush()
    except RecorderFailed:
        if not recorder.failure:
            raise


def attach(runner: Runner, recorder: RunRecorder) -> Unsubscribe:
    """Subscribe ``recorder`` to ``runner``; return the function that detaches it.

    The recorder's ``log`` runs on the simulation thread, as rerun's timeline needs. A
    recording whose file cannot be written (:data:`RecorderFailed`, with ``failure`` set) is
    not the simulation's failure: the run goes on. Anything else it raises the runner reports
    (see the runner's failure policy).
    """
    def log(rec: StepRecord) -> None:
        try:
            recorder.log(rec)
        except RecorderFailed:
            # its file could not be written: ``recorder.failure`` says why, and the Record
            # view, which polls it, ends the recording and tells every browser
            if not recorder.failure:
                raise

    unsubscribe = [
        runner.records.subscribe(log),
        runner.notices.subscribe(recorder.log_event),
        runner.rebuilds.subscribe(lambda m: recorder.new_run(m.params)),
        runner.param_changes.subscribe(lambda m: recorder.set_params(m.params)),
    ]

    def detach() -> None:
        for fn in unsubscribe:
            fn()

    return detach
