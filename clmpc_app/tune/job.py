"""A ``clmpc tune`` run as a child process (the dashboard's Start and Stop; docs/tuning.md).

The child runs in a session and process group of its own, at a lower priority (``nice``),
so that the process that starts it (the dashboard's live run) keeps its pace and a Ctrl-C
on its terminal is not also the child's. :meth:`TuneJob.stop` asks the child to stop with
SIGTERM (``clmpc tune`` then keeps every told trial and exits 130, resumable); a child that
has not ended after ``grace`` seconds, and anything left in its process group once it has
ended, is killed (SIGKILL, which a tune survives too: ``study.db`` holds every told trial).
The worker processes of ``clmpc tune`` end with it in any case (they are the sweep
backend's, which never outlive their client).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

#: Seconds a stopped tune may take to end on its own before it is killed.
GRACE_S = 20.0
#: The priority increment of the child and its workers.
NICE = 10
#: Exit statuses of ``clmpc tune``: done, a user error, interrupted (resumable).
DONE, USER_ERROR, INTERRUPTED = 0, 2, 130


def tune_command(file: Path, out: Path, workers: int | None = None) -> list[str]:
    """The ``clmpc tune FILE --out DIR [--workers N] --quiet`` command line."""
    command = [sys.executable, "-m", "clmpc_app", "tune", str(Path(file).resolve()), "--out",
               str(Path(out).resolve()), "--quiet"]
    if workers is not None:
        command += ["--workers", str(int(workers))]
    return command


class TuneJob:
    """One ``clmpc tune`` child process.

    Parameters
    ----------
    command
        Its command line (:func:`tune_command`).
    log
        The file its standard error goes to (kept, for the message of a failed tune).
    nice
        Priority increment of the child (and so of the worker processes it starts).
    """

    def __init__(self, command: Sequence[str], log: Path, nice: int = NICE) -> None:
        self.command = list(command)
        self.log = Path(log)
        with open(self.log, "wb") as err:
            self.process = subprocess.Popen(self.command, stdin=subprocess.DEVNULL,
                                            stdout=subprocess.DEVNULL, stderr=err,
                                            start_new_session=True)
        self.pgid = self.process.pid     # a session leader: its group is its pid
        self.stop_requested = False
        self._deadline: float | None = None
        with contextlib.suppress(OSError):     # already gone, or not allowed
            os.setpriority(os.PRIO_PGRP, self.pgid, min(19, os.getpriority(
                os.PRIO_PROCESS, 0) + nice))

    @property
    def running(self) -> bool:
        return self.process.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.process.poll()

    def stop(self, grace: float = GRACE_S) -> None:
        """Ask the tune to stop (SIGTERM); :meth:`wait` kills it after ``grace`` seconds."""
        if self.running:
            self.stop_requested = True
            self._deadline = time.monotonic() + grace
            self._signal(signal.SIGTERM, group=False)

    def wait(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` seconds for the child to end; its exit status or None.

        Past the deadline of :meth:`stop` the child is killed. Once it has ended, whatever
        is left in its process group is killed and the child is reaped.
        """
        if self._deadline is not None and time.monotonic() >= self._deadline and self.running:
            self._signal(signal.SIGKILL, group=True)
        try:
            status = self.process.wait(timeout=max(0.0, timeout))
        except subprocess.TimeoutExpired:
            return None
        self.reap_group()
        return status

    def close(self, grace: float = GRACE_S) -> int:
        """Stop the tune and wait for it (at most ``grace`` seconds, then SIGKILL)."""
        self.stop(grace)
        while True:
            status = self.wait(0.1)
            if status is not None:
                return status

    def survivors(self) -> list[int]:
        """Live processes (not zombies) still in the child's process group."""
        out = []
        for entry in Path("/proc").iterdir() if Path("/proc").is_dir() else ():
            if not entry.name.isdigit():
                continue
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()   # after "pid (comm) "
            if fields[0] != "Z" and int(fields[2]) == self.pgid:
                out.append(int(entry.name))
        return out

    def reap_group(self) -> None:
        """Kill what is left of the child's process group (its workers, if any)."""
        if self.survivors():
            self._signal(signal.SIGKILL, group=True)

    def last_error(self, limit: int = 300) -> str:
        """The last line of the child's standard error (its ``error:`` line), or ''."""
        try:
            lines = self.log.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1][:limit] if lines else ""

    def _signal(self, sig: int, group: bool) -> None:
        try:
            if group:
                os.killpg(self.pgid, sig)
            else:
                self.process.send_signal(sig)
        except (ProcessLookupError, PermissionError):
            pass
