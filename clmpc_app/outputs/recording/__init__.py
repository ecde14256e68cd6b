"""rerun recordings of clmpc runs: files, a live gRPC stream, the default blueprint.

Only this package imports rerun; it consumes the core's
:class:`~clmpc_app.core.records.StepRecord` s. Contents of a recording (entities, series names,
units, the MPC plan view, the history-stack inspector): :mod:`clmpc_app.outputs.recording.layout`
and :mod:`clmpc_app.outputs.recording.learning`. Reading one back into numpy: :func:`load_recording`
(``.stack_frames()`` for the stack).

API
---
``Recorder.to_file(path, params)``
    Records to an ``.rrd`` file (with the default blueprint). ``clmpc run --record``.
``Recorder.serve_grpc(port, params)``
    Serves a live gRPC stream on ``127.0.0.1:port`` only (``port=0``: any free port) through
    ``rr.GrpcServerSink(bind_ip="127.0.0.1")``; rerun's ``serve_grpc()`` (0.46) has no bind
    address and listens on 0.0.0.0, so it is not used. ``rec.connect_hint`` is the command to
    print: ``rerun --connect rerun+http://127.0.0.1:PORT/proxy``; ``rec.url``, ``rec.port``.
    Raises :class:`RecorderError` if the port is taken (rerun itself would only log it).
``Recorder(params)``
    A recorder with no sink yet (samples are dropped until ``start_file``).
``rec.log(record)``
    Every sample, from the thread that steps the simulation. Appends the record to a buffer
    and sends a batch every ``batch_size`` samples (2000) or ``max_latency_s`` of wall time
    (0.5 s for files, 0.1 s for the live stream), whichever comes first. Record events
    (``record.events``) and MPC plans (``record.prediction``) go with the batch. Records
    must not be mutated after they are logged.
``rec.log_event(event)``
    An event from outside the stream (dashboard parameter change, preset load), any thread,
    sent at once at ``event.t`` / ``event.step``. An event both passed here and attached to a
    later record (``Simulation.set_params`` does both) is recorded once.
``rec.start_file(path)`` / ``rec.stop_file()``
    The dashboard's Record toggle: a file alongside the live stream (or alone) from the next
    sample on; a file started mid-run opens with a "recording starts at t = …" event.
    ``rec.path`` is the file being written, ``rec.files`` every file this recorder wrote.
``rec.new_run(params)``
    After a dashboard Reset / preset load (t restarts at 0): the live stream continues as a
    new recording in the same viewer, a file continues in ``NAME-run2.rrd``, … (never
    replacing an existing file: :func:`~clmpc_app.outputs.recording.recorder.run_file`) so runs
    never overlay on the timeline. Each run opens with a "preset load: …" event at step 0.
    The previous run's streams are closed and their threads freed
    (:mod:`clmpc_app.outputs.recording.streams`: rerun 0.46 keeps them otherwise).
``rec.set_params(params)``
    Live parameter changes that the plots show (switch thresholds ε_tol, ε_back).
``rec.flush()``
    Send what is buffered now (call it when the dashboard pauses).
``rec.close(reason=None)``
    Flush, close every sink (a file gets its footer, the gRPC server stops); idempotent;
    ``reason`` logs a WARN "recording stopped: REASON" event at the last sample first.
    ``with Recorder.to_file(...) as rec:`` closes on exit.

Threads: every row is sent with explicit ``step`` / ``sim_time`` indexes (``send_columns``
and ``Chunk.from_record_batch`` + ``rr.send_chunks``), so no thread-local ``set_time`` state
is used and the recorder is safe to call from any thread (one internal lock). Each recorder
owns its ``rr.RecordingStream`` s (application id ``"clmpc"``); the global recording is never
touched.

Cost (``bench/bench_recording.py``, paper run; figures in the README, "Benchmarks"): a few
µs per sample for the batches plus a fixed cost to open (blueprint, static styling) and close
(flush, footer) a file. A headless batch path (writing a finished ``RunResult``) is
deliberately absent: the trace does not keep the MPC plans, an interrupted run has no
``RunResult``, and it would only save the per-sample field extraction (about 2 µs).

Atomic files: a recording to ``NAME.rrd`` is written to ``NAME.partial.rrd`` beside it and
renamed onto ``NAME.rrd`` when it is closed (:func:`~clmpc_app.outputs.recording.recorder.publish`:
synced first; a replaced file keeps its mode; a symbolic link is followed). ``clmpc run`` and
``clmpc serve`` close their recordings on SIGINT / SIGTERM, with a "recording stopped:
interrupted by SIGTERM" event. After a SIGKILL or a crash, ``NAME.rrd`` is the previous
recording, untouched, and ``NAME.partial.rrd`` holds the killed run up to its last batch:
everything sent is on disk in order, and ``load_recording`` reads files without footer.
"""

from .layout import APPLICATION_ID, SERIES, TIMELINE_STEP, TIMELINE_TIME, blueprint
from .reader import (
    BlueprintView,
    LoadedRecording,
    LoggedEvent,
    LoggedStack,
    LoggedState,
    ScalarSeries,
    load_blueprint_views,
    load_recording,
)
from .recorder import LOOPBACK, Recorder, RecorderError

__all__ = [
    "APPLICATION_ID", "LOOPBACK", "SERIES", "TIMELINE_STEP", "TIMELINE_TIME", "BlueprintView",
    "LoadedRecording", "LoggedEvent", "LoggedStack", "LoggedState", "Recorder", "RecorderError",
    "ScalarSeries", "blueprint", "load_blueprint_views", "load_recording",
]
