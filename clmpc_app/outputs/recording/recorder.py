"""The :class:`Recorder`: step records in, rerun recordings (files, a live gRPC stream) out."""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import stat
import threading
import time
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import rerun as rr

from ...analysis.aircraft import COMPARE_COLORS
from ...core.plant_loader import resolve
from ...core.plant_model import PlantModel
from ...core.records import Event, StepRecord
from ...support.atomic import writable_target
from .batch import SampleBuffer, send_batch, send_events
from .layout import (
    APPLICATION_ID,
    COMPARE,
    PARAMS_DOC,
    SUMMARY,
    blueprint,
    legends,
    params_document,
    static_styling,
)
from .learning import LearningLog
from .plant_names import PLANT_DOC, plant_document
from .review import RunReview, compared_lane_static, lane_static, summary_document
from .scene import compared_static, plant_model3d, scene_static
from .streams import close_stream, open_stream

#: Address the live stream binds; never anything else (docs/contracts.md).
LOOPBACK = "127.0.0.1"


class RecorderError(RuntimeError):
    """A recording cannot be started (port in use, already recording to a file, closed), or
    its file cannot be written (a full disk)."""


#: Seconds between two checks that the file sink writes what it is sent (a blocking flush).
WRITE_CHECK_S = 1.0
#: How long such a check waits for the file writer, s.
WRITE_TIMEOUT_S = 10.0


@dataclass(slots=True)
class _Sink:
    """One rerun stream and where it goes.

    ``announced`` is False until the sink has received its first sample of the current run
    (then it gets the run's opening event: the preset load, or "recording starts" mid-run).
    A file sink writes ``partial`` and renames it onto ``final`` when it is closed.
    """

    kind: Literal["file", "grpc"]
    stream: rr.RecordingStream | None
    target: str
    announced: bool = False
    partial: Path | None = None
    final: Path | None = None

    @property
    def active(self) -> rr.RecordingStream:
        """The stream, while the sink is open."""
        if self.stream is None:
            raise RecorderError(f"the stream to {self.target} is closed")
        return self.stream

    def close(self, discard: bool = False) -> None:
        """Flush, disconnect (a file gets its footer) and free the stream's threads; a file
        is then renamed from its partial name onto its own, or removed if ``discard``."""
        if self.stream is None:
            return
        holder = [self.stream]
        self.stream = None
        try:
            close_stream(holder)
        except RuntimeError as exc:         # the file is incomplete: nothing usable is kept
            discard = True
            raise RecorderError(write_failure(self.final, exc)) from None
        finally:
            if discard and self.partial is not None:
                with contextlib.suppress(FileNotFoundError):
                    self.partial.unlink()
        if not discard and self.partial is not None and self.final is not None:
            publish(self.partial, self.final)


def write_failure(target: Path | None, exc: BaseException) -> str:
    """Why writing a recording to ``target`` failed, in words: rerun only says that its
    writer thread stopped, so a full file system is looked up here."""
    if target is not None:
        with contextlib.suppress(OSError):
            fs = os.statvfs(target.parent)
            if fs.f_bavail == 0 or fs.f_favail == 0:
                return "No space left on device (ENOSPC)"
    return str(exc) or type(exc).__name__


def partial_path(target: Path) -> Path:
    """Where a recording to ``target`` is written until it is closed: ``NAME.partial.rrd``.

    After a SIGKILL (or a crash) this file holds the recording up to its last batch and is
    readable (:func:`~clmpc_app.outputs.recording.load_recording` reads files without footer); the
    file ``target`` is as it was before the run. The next recording to ``target`` replaces it.
    """
    return target.with_name(f"{target.stem}.partial{target.suffix}")


def publish(partial: Path, target: Path) -> None:
    """Rename the finished ``partial`` onto ``target`` atomically.

    The data are synced to disk first; a file that is replaced keeps its mode, a new one has
    the mode the umask gives.
    """
    fd = os.open(partial, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    with contextlib.suppress(FileNotFoundError):
        os.chmod(partial, stat.S_IMODE(os.stat(target).st_mode))
    os.replace(partial, target)
    with contextlib.suppress(OSError):  # the rename itself on disk (not on every system)
        dir_fd = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


def run_file(base: Path, run: int) -> Path:
    """The file of run ``run`` (2, 3, …) of a recording started as ``base``.

    ``NAME-runN.rrd``, or if that exists already (from another session), the first free
    ``NAME-runN-2.rrd``, ``NAME-runN-3.rrd``, …: an existing file is never replaced.
    """
    first = base.with_name(f"{base.stem}-run{run}{base.suffix}")
    candidate, n = first, 1
    while candidate.exists():
        n += 1
        candidate = first.with_name(f"{first.stem}-{n}{first.suffix}")
    return candidate


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _check_port_free(port: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((LOOPBACK, port))
        except OSError as exc:
            in_use = exc.errno == errno.EADDRINUSE
            why = "is in use" if in_use else f"is not usable ({exc.strerror})"
            raise RecorderError(f"rerun port {port} on {LOOPBACK} {why}; pick another with "
                                "--rerun-port") from None


def _wait_listening(port: int, timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex((LOOPBACK, port)) == 0:
                return
        if time.monotonic() > deadline:
            raise RecorderError(f"the rerun gRPC server did not start on {LOOPBACK}:{port}")
        time.sleep(0.02)


class Recorder:
    """Consumes :class:`~clmpc_app.core.records.StepRecord` s and writes them to rerun.

    Build one with :meth:`to_file` or :meth:`serve_grpc`; see the package docstring for the
    whole API and the thread model.

    Parameters
    ----------
    params
        Parameters of the run (preset name, thresholds, MPC horizon, the ``/params`` doc).
    batch_size
        Samples buffered before they are sent.
    max_latency_s
        Wall-clock time after which buffered samples are sent even if the batch is not full.
    announce
        Log the run's opening event (preset load at step 0, "recording starts" later).
    """

    def __init__(self, params: Mapping[str, Any], *, batch_size: int = 2000,
                 max_latency_s: float = 0.5, announce: bool = True) -> None:
        if batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        self._params = params
        self._thresholds = _thresholds(params)
        self._batch_size = int(batch_size)
        self._max_latency_s = float(max_latency_s)
        self._announce = announce
        self._lock = threading.Lock()
        self._buf = SampleBuffer()
        self._run_id = uuid.uuid4().hex
        self._run = 1
        self._file: _Sink | None = None
        self._file_base: Path | None = None    # the path start_file was given
        self._live: _Sink | None = None        # receives the current run's data
        self._server: _Sink | None = None      # owns the gRPC server (kept until close)
        self._port: int | None = None
        self._external: set[Event] = set()
        self._compared: dict[str, list[StepRecord]] = {}   # compared runs' unsent samples
        self._compared_styled: set[str] = set()
        self._learning = LearningLog(params)                # /learning/stack, /learning/rate
        self._compared_learning: dict[str, LearningLog] = {}
        self._review = RunReview(params)                    # /state lanes, /scene, /summary
        self._compared_review: dict[str, RunReview] = {}
        self._last: StepRecord | None = None   # the last sample logged
        self._last_flush = self._last_check = time.perf_counter()
        #: Why the file recording failed (see :meth:`_check_file_locked`), or None.
        self.failure: str | None = None
        self._closed = False
        self.connect_hint: str | None = None
        self.files: list[Path] = []

    # ------------------------------------------------------------------ construction
    @classmethod
    def to_file(cls, path: str | Path, params: Mapping[str, Any], **kwargs: Any) -> Recorder:
        """A recorder writing ``path`` (an ``.rrd``), with the default blueprint."""
        rec = cls(params, **kwargs)
        rec.start_file(path)
        return rec

    @classmethod
    def serve_grpc(cls, port: int, params: Mapping[str, Any], **kwargs: Any) -> Recorder:
        """A recorder serving a live gRPC stream on 127.0.0.1:``port`` (0: any free port).

        The server buffers the session for viewers that connect late; ``connect_hint`` is the
        command that opens it. ``max_latency_s`` defaults to 0.1 s here.

        Raises
        ------
        RecorderError
            If the port is in use or the server does not start.
        """
        kwargs.setdefault("max_latency_s", 0.1)
        rec = cls(params, **kwargs)
        rec._start_server(port)
        return rec

    def _new_stream(self, sink: Any) -> rr.RecordingStream:
        return open_stream(APPLICATION_ID, self._run_id, [sink], self._blueprint())

    def _plant(self) -> PlantModel:
        """The plant of the recorded run (``plant.model``)."""
        plant = getattr(self._params, "plant", None)
        return plant if isinstance(plant, PlantModel) else resolve(self._params["plant.model"])

    def _blueprint(self) -> Any:
        p = self._params
        return blueprint(p["mpc.horizon"] * p["mpc.dt"], p["limits.p_max"], plant=self._plant())

    def _init_stream(self, stream: rr.RecordingStream) -> None:
        stream.send_recording_name(f"{self._params['name']} · run {self._run}")
        m, plant = len(self._params["plant.W"]), self._plant()
        for path, archetype in static_styling(m, plant):
            stream.log(path, archetype, static=True)
        stream.log(PARAMS_DOC, params_document(self._params), static=True)
        stream.log(PLANT_DOC, plant_document(plant, self._params["plant.W"]), static=True)
        p = self._params
        for path, archetype in (*scene_static(plant_model3d(self._params)), *lane_static(m),
                                *legends(p["mpc.horizon"] * p["mpc.dt"], p["limits.p_max"], plant)):
            stream.log(path, archetype, static=True)
        stream.log(SUMMARY, summary_document(self._params, None, self._run, final=False),
                   static=True)

    def _log_summary(self, interrupted: bool) -> None:
        """The run's summary document, over the placeholder, on every open sink."""
        review = self._review
        doc = summary_document(self._params, review.metrics(interrupted), self._run,
                               comparison=review.comparison)
        for sink in self._sinks():
            sink.active.log(SUMMARY, doc, static=True)

    def set_metrics(self, metrics: Mapping[str, Any]) -> None:
        """The metrics of the current run as written to ``--metrics``: the summary logged
        when the recording closes shows these (by default it shows the metrics streamed from
        the recorded samples, the same computation)."""
        with self._lock:
            self._review.set_metrics(metrics)

    def _start_server(self, port: int) -> None:
        port = _free_port() if port == 0 else int(port)
        _check_port_free(port)
        sink = _Sink("grpc", self._new_stream(rr.GrpcServerSink(bind_ip=LOOPBACK, port=port)),
                     f"rerun+http://{LOOPBACK}:{port}/proxy")
        try:
            _wait_listening(port)
        except RecorderError:
            sink.close()
            raise
        self._init_stream(sink.active)
        self._port = port
        self._server = self._live = sink
        self._last_flush = time.perf_counter()
        self.connect_hint = f"rerun --connect {self.url}"

    def _open_file(self, path: Path) -> _Sink:
        final = writable_target(path)  # a link is followed: its (regular) file is replaced
        partial = partial_path(final)
        try:
            sink = _Sink("file", self._new_stream(rr.FileSink(partial)), str(path),
                         partial=partial, final=final)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                partial.unlink()               # a file that could not even start: remove it
            raise
        try:
            self._init_stream(sink.active)
        except BaseException:
            with contextlib.suppress(Exception):
                sink.close(discard=True)
            raise
        self.files.append(path)
        return sink

    # ------------------------------------------------------------------ properties
    @property
    def url(self) -> str | None:
        """``rerun+http://127.0.0.1:PORT/proxy`` of the live stream, or None."""
        return None if self._port is None else f"rerun+http://{LOOPBACK}:{self._port}/proxy"

    @property
    def port(self) -> int | None:
        """Port of the live stream, or None."""
        return self._port

    @property
    def path(self) -> Path | None:
        """The file being recorded, or None."""
        return None if self._file is None else Path(self._file.target)

    @property
    def closed(self) -> bool:
        return self._closed

    # ------------------------------------------------------------------ file toggle
    def start_file(self, path: str | Path) -> Path:
        """Start recording to ``path`` (the dashboard's Record toggle); returns the path.

        Samples logged from now on go to the file (and to the live stream, if any).

        Raises
        ------
        RecorderError
            If a file is already being recorded or the recorder is closed.
        """
        path = Path(path)
        with self._lock:
            self._check_open()
            if self._file is not None:
                raise RecorderError(f"already recording to {self._file.target}")
            self._flush_locked()
            self._file = self._open_file(path)
            self._file_base = path
            # the latency clock starts when the file is ready: opening it (blueprint, meshes,
            # documents) must not make the first batch a single sample
            self._last_flush = time.perf_counter()
        return path

    def stop_file(self) -> Path | None:
        """Finish the file being recorded (flush, footer) and return its path, or None."""
        with self._lock:
            if self._file is None:
                return None
            self._flush_locked()
            sink, self._file = self._file, None
            sink.close()
        return Path(sink.target)

    # ------------------------------------------------------------------ logging
    def log(self, rec: StepRecord) -> None:
        """Buffer one sample (and its events and MPC plan); send when the batch is due.

        Cheap (a list append; the conversion happens per batch); call it for every record,
        from the thread that steps the simulation, and do not mutate the record afterwards.
        Does nothing once closed.
        """
        with self._lock:
            if self._closed:
                return
            records = self._buf.records
            records.append(rec)
            if rec.events:
                self._queue_events(rec.events)
            self._last = rec
            if (len(records) >= self._batch_size
                    or time.perf_counter() - self._last_flush >= self._max_latency_s):
                self._flush_locked()

    def log_compared(self, controller: str, rec: StepRecord) -> None:
        """Buffer one sample of a compared run; it is recorded under ``/compare/<controller>/``
        with the same entity names as the main run (``clmpc run --compare``)."""
        with self._lock:
            if self._closed:
                return
            records = self._compared.setdefault(controller, [])
            records.append(rec)
            if len(records) >= self._batch_size:
                self._flush_compared(controller)

    def _flush_compared(self, controller: str) -> None:
        records = self._compared.pop(controller, [])
        if not records:
            return
        prefix = f"{COMPARE}/{controller}"
        if controller not in self._compared_styled:   # series names and colours, once
            self._compared_styled.add(controller)
            for sink in self._sinks():
                for path, archetype in static_styling(len(self._params["plant.W"])):
                    sink.active.log(prefix + path, archetype, static=True)
                color = COMPARE_COLORS.get(controller, "#808080")
                for path, archetype in (*compared_static(controller, plant_model3d(self._params)),
                                        *compared_lane_static(controller, color)):
                    sink.active.log(path, archetype, static=True)
        review = self._compared_review.get(controller)
        if review is None:
            review = self._compared_review[controller] = RunReview(self._params, controller)
        learning = self._compared_learning.get(controller)
        if learning is None:
            learning = self._compared_learning[controller] = LearningLog(self._params,
                                                                         controller)
        events = [e for r in records for e in r.events]
        send_batch([s.active for s in self._sinks()], SampleBuffer(records, events),
                   self._thresholds, learning, prefix, review)

    def log_comparison_table(self, lines: Iterable[str], t: float, step: int) -> None:
        """The comparison table's rows as ``/events`` at the end of the run (``t`` s,
        sample ``step``), after every compared sample."""
        with self._lock:
            if self._closed:
                return
            for controller in list(self._compared):
                self._flush_compared(controller)
            lines = list(lines)
            self._review.comparison = lines
            rows = [Event(t, step, "info", f"comparison: {line}") for line in lines]
            for sink in self._sinks():
                send_events(sink.active, rows)

    def log_event(self, event: Event) -> None:
        """Log an event from outside the record stream now (any thread).

        For param changes from the dashboard, preset loads and the like. An event logged
        here and also attached to a later record (as ``Simulation.set_params`` does) is
        recorded once.
        """
        with self._lock:
            if self._closed:
                return
            self._external.add(event)
            for sink in self._sinks():
                send_events(sink.active, [event])

    def log_events(self, events: Iterable[Event]) -> None:
        """:meth:`log_event` for each of ``events``."""
        for event in events:
            self.log_event(event)

    def _queue_events(self, events: Iterable[Event]) -> None:
        for event in events:
            if event in self._external:
                self._external.discard(event)
            else:
                self._buf.events.append(event)

    def set_params(self, params: Mapping[str, Any]) -> None:
        """Tell the recorder about live parameter changes (switch thresholds in the plots)."""
        with self._lock:
            self._flush_locked()
            self._params = params
            self._thresholds = _thresholds(params)
            for learning in (self._learning, *self._compared_learning.values()):
                learning.set_params(params)

    def new_run(self, params: Mapping[str, Any]) -> None:
        """Begin a new run (dashboard Reset or preset load): t restarts at 0.

        The live stream continues as a new recording in the same viewer (the run's data
        never overlay the previous run's on the timeline); a file continues in a numbered
        sibling (``NAME-run2.rrd``, … see :func:`run_file`), listed in :attr:`files`. The
        streams of the previous run are closed and their threads freed.
        """
        with self._lock:
            self._check_open()
            self._flush_locked()
            self._params = params
            self._thresholds = _thresholds(params)
            if self._last is not None:
                self._log_summary(interrupted=True)   # the run ended by a Reset
            self._run += 1
            self._run_id = uuid.uuid4().hex
            self._last = None
            self._learning = LearningLog(params)
            self._compared_learning.clear()
            self._review = RunReview(params)
            self._compared_review.clear()
            self._external.clear()
            if self._live is not None:
                self._next_live_run()
            if self._file is not None:
                old, self._file = self._file, None
                old.close()
                base = self._file_base or Path(old.target)
                self._file = self._open_file(run_file(base, self._run))

    def _next_live_run(self) -> None:
        if self._live is not None and self._live is not self._server:
            self._live.close()
        sink = _Sink("grpc", self._new_stream(rr.GrpcSink(self.url)), self.url or "")
        self._init_stream(sink.active)
        self._live = sink

    # ------------------------------------------------------------------ flushing
    def _sinks(self) -> list[_Sink]:
        return [s for s in (self._live, self._file) if s is not None]

    def _check_open(self) -> None:
        if self._closed:
            raise RecorderError("the recorder is closed")

    def _opening_events(self, buf: SampleBuffer) -> None:
        """The first sample a sink gets in a run opens with a preset-load or start event.

        A run whose first record already carries a preset-load event (the dashboard runner's
        ``load_preset``) keeps that one only.
        """
        first = buf.records[0]
        step, t = first.step, first.t
        p = self._params
        loaded = any(e.kind == "preset_load" and e.step == step for e in buf.events)
        for sink in self._sinks():
            if sink.announced:
                continue
            sink.announced = True
            if step != 0:   # a file started mid-run: the stack and lanes as they are now
                self._learning.send_snapshot(sink.active, step, t)
                self._review.send_snapshot(sink.active, step, t)
            if not self._announce or (step == 0 and loaded):
                continue
            if step == 0:
                text = (f"preset load: {p['name']} (controller {p['controller']}, "
                        f"{p['sim.duration']:g} s at dt = {p['sim.dt']:g} s)")
                kind = "preset_load"
            else:
                text = f"recording starts at t = {t:.2f} s (preset {p['name']})"
                kind = "info"
            send_events(sink.active, [Event(t, step, kind, text)])  # type: ignore[arg-type]

    def _flush_locked(self) -> None:
        for controller in list(self._compared):
            self._flush_compared(controller)
        self._last_flush = time.perf_counter()
        if not self._buf.records and not self._buf.events:
            return
        buf = self._buf.take()
        if buf.records:
            self._opening_events(buf)
        send_batch([s.active for s in self._sinks()], buf, self._thresholds, self._learning,
                   review=self._review)
        if self._file is not None and self._last_flush - self._last_check >= WRITE_CHECK_S:
            self._check_file_locked()

    def _check_file_locked(self) -> None:
        """Wait for the file sink to write what was sent; a sink that failed (a full disk)
        ends the file recording: its partial file is removed and :attr:`failure` says why.

        rerun's file writer fails silently until a blocking flush or the disconnect, so this
        runs every :data:`WRITE_CHECK_S` seconds while samples come, not per batch, and on
        every explicit :meth:`flush`.

        Raises
        ------
        RecorderError
            With the reason, once (the next samples are no longer recorded to the file).
        """
        sink = self._file
        self._last_check = time.perf_counter()
        if sink is None:
            return
        try:
            sink.active.flush(timeout_sec=WRITE_TIMEOUT_S)
        except RuntimeError as exc:
            why = write_failure(sink.final, exc)       # before the partial file is removed
            self._file = None
            with contextlib.suppress(Exception):
                sink.close(discard=True)
            self.failure = f"cannot write {sink.target}: {why}; the recording stopped and its " \
                "unfinished file was removed"
            raise RecorderError(why) from None

    def flush(self) -> None:
        """Send everything buffered now and check that the file takes it (e.g. when the
        dashboard pauses or a run ends: a failure is then known before the next sample).

        Raises
        ------
        RecorderError
            If the file can no longer be written (see :meth:`_check_file_locked`).
        """
        with self._lock:
            if not self._closed:
                self._flush_locked()
                if self._file is not None:
                    self._check_file_locked()

    def close(self, reason: str | None = None, discard: bool = False) -> None:
        """Flush and close every sink (a file gets its footer); idempotent.

        Parameters
        ----------
        reason
            If given (e.g. "interrupted"), a WARN event "recording stopped: REASON" is logged
            at the last recorded sample first.
        discard
            Remove the file being written instead of putting it in place (a run that failed:
            the previous recording stays as it was).
        """
        with self._lock:
            if self._closed:
                return
            last = self._last
            if reason and last is not None:
                self._buf.events.append(Event(last.t, last.step, "info",
                                              f"recording stopped: {reason}", "WARN"))
            try:
                if not discard:
                    self._flush_locked()
                    if last is not None:
                        self._log_summary(interrupted=reason is not None)
            finally:
                self._closed = True
                sinks: list[_Sink] = []
                for sink in (self._file, self._live, self._server):
                    if sink is not None and all(sink is not s for s in sinks):
                        sinks.append(sink)
                self._file = self._live = self._server = None
                failed: list[str] = []
                for sink in sinks:            # every sink is closed, even after a failure
                    try:
                        sink.close(discard)
                    except RecorderError as exc:
                        failed.append(str(exc))
                    except (OSError, RuntimeError) as exc:
                        failed.append(write_failure(sink.final, exc))
                if failed:
                    self.failure = f"cannot write the recording: {failed[0]}; its unfinished " \
                        "file was removed"
                    raise RecorderError(failed[0])

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close(None if exc_type is None else f"{exc_type.__name__}")

    def __repr__(self) -> str:
        where = [s.target for s in self._sinks()]
        return f"Recorder(run={self._run}, sinks={where}, closed={self._closed})"


def _thresholds(params: Mapping[str, Any]) -> dict[str, float]:
    return {"eps_tol": float(params["switch.eps_tol"]),
            "eps_back": float(params["switch.eps_back"])}
