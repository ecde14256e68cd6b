"""Opening and closing rerun ``RecordingStream`` s so that they give their threads back.

rerun 0.46 keeps the batcher and sink threads of a stream (2 per stream, about 0.5 MB of
memory each) after it is disconnected and dropped, until a sweep of orphaned recordings
runs; ``rr.init`` runs it, dropping a stream does not. A stream opened with a default
blueprint also makes a blueprint stream of its own, which that sweep never frees. So every
Reset of a recorded dashboard (a new run: a new stream) left about 4 threads and 2 MB
behind: 200 Resets took a server from 13 to 808 threads.

Here a stream is opened with :func:`open_stream`, which logs the blueprint through one
blueprint stream per process (a fresh in-memory copy for each data stream), and closed with
:func:`close_stream`, which sweeps the orphaned recordings once the stream is gone. N runs
then leave the thread count where it was (``bench/bench_load.py --resets``,
``tests/dashboard/test_recording_leaks.py``).

This uses two of rerun's own internals (the ``rerun_bindings.set_sinks`` call that
``RecordingStream.set_sinks`` makes, and ``Blueprint._log_to_stream``), checked against
the pinned rerun-sdk range by the tests.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from typing import Any

import rerun as rr
import rerun_bindings
from rerun.recording_stream import RecordingStream

_lock = threading.Lock()
_blueprint_streams: dict[str, RecordingStream] = {}


def _blueprint_stream(application_id: str) -> RecordingStream:
    stream = _blueprint_streams.get(application_id)
    if stream is None:
        stream = RecordingStream._from_native(rerun_bindings.new_blueprint(
            application_id=application_id, make_default=False, make_thread_default=False,
            default_enabled=True))
        _blueprint_streams[application_id] = stream
    return stream


def open_stream(application_id: str, recording_id: str, sinks: Sequence[Any],
                blueprint: Any) -> rr.RecordingStream:
    """A new recording stream writing to ``sinks``, with ``blueprint`` as default blueprint.

    Parameters
    ----------
    application_id, recording_id
        Of the recording (a new ``recording_id`` makes a new recording in the viewer).
    sinks
        rerun sinks (``rr.FileSink``, ``rr.GrpcSink``, ``rr.GrpcServerSink``).
    blueprint
        A ``rerun.blueprint`` Blueprint, View or Container.
    """
    stream = rr.RecordingStream(application_id, recording_id=recording_id)
    with _lock:  # one in-memory copy of the blueprint for this stream
        source = _blueprint_stream(application_id)
        memory = source.memory_recording()
        source.set_time("blueprint", sequence=0)
        blueprint.to_blueprint()._log_to_stream(source)
        storage = memory.storage
    rerun_bindings.set_sinks(list(sinks), default_blueprint=storage,
                             recording=stream.to_native())
    return stream


#: Longest wait for a stream's last data to be written when it is closed, s.
FLUSH_TIMEOUT_S = 5.0


def close_stream(holder: list[rr.RecordingStream]) -> None:
    """Flush and disconnect the stream in ``holder`` (a file gets its footer) and free it.

    The stream is passed in a one-element list that is emptied, so that no reference is
    left when the orphaned recordings are swept; the caller must hold none either.
    """
    stream = holder.pop()
    try:
        # bounded: a file writer stuck on a full disk must not hold a shutdown for ever (the
        # timeout is a RuntimeError, reported like any failed write)
        stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
    finally:
        # rerun's disconnect can block for ever when its file writer failed (seen with a
        # full tmpfs): it runs on a helper thread that is given up after the timeout
        done = threading.Thread(target=stream.disconnect, name="clmpc-rerun-disconnect",
                                daemon=True)
        done.start()
        done.join(FLUSH_TIMEOUT_S)
        del stream
        if done.is_alive():
            # rerun's exit hook (``rerun_shutdown``) would wait on the same stuck writer for
            # ever: the stream is given up, and so is that hook
            rr.unregister_shutdown()
        else:
            release_streams()
    if done.is_alive():
        raise RuntimeError(f"the recording's file writer did not finish within "
                           f"{FLUSH_TIMEOUT_S:g} s")


def release_streams() -> None:
    """Free the threads of every recording stream nothing refers to any more."""
    rerun_bindings.flush_and_cleanup_orphaned_recordings()
