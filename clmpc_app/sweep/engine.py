"""Run a sweep: expand, skip what is done, batch, execute on a backend, write parts, merge.

The engine is the same for both backends. It keeps a bounded number of batches in flight,
writes each finished batch as a part file the moment it comes back, and handles the two ways a
sweep is cut short:

- a signal (Ctrl-C, SIGTERM) to the client: the first stops submitting, cancels what is in
  flight and returns (parts written so far stay; a second signal interrupts at once);
- a dead worker: the batches it lost are resubmitted; a batch lost twice is split and its
  runs are tried one at a time with nothing else in flight, so that a run which kills its
  worker by itself is identified and recorded as ``failed`` instead of stopping the sweep.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from ..support.signals import SignalCatcher
from .backends import Batch, Outcome, Rows, WorkerLost
from .expand import RunSpec, expand
from .progress import Progress
from .spec import Sweep, SweepError
from .store import SweepFolder
from .worker import Item

#: Largest batch: a dead worker loses at most this many runs.
MAX_BATCH = 20


class Backend(Protocol):
    capacity: int

    def describe(self) -> str: ...

    def submit(self, batch: Batch) -> None: ...

    def wait(self, timeout: float) -> list[Outcome]: ...

    def close(self, cancel: bool = False) -> None: ...


class BackendError(SweepError):
    """A task failed for a reason that is not its run's (the cluster, the installation)."""


class StopFlag(SignalCatcher):
    """SIGINT / SIGTERM while a sweep runs: the first asks it to stop, a second interrupts.

    While ``at_once`` is set (connecting to a backend, which may wait on the network) the
    first signal interrupts too.
    """

    at_once = False

    def handle(self, signum: int, first: bool) -> None:
        if self.at_once or not first:
            raise KeyboardInterrupt

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def reason(self) -> str | None:
        return self.signal_name


@dataclass
class SweepOutcome:
    """What one ``clmpc sweep`` session did."""

    folder: Path
    total: int
    already_done: int
    ran: int = 0
    complete: bool = False
    interrupted: str | None = None
    table: Any = None
    statuses: dict[str, int] = field(default_factory=dict)


def guided_size(remaining: int, slots: int) -> int:
    """Runs in the next batch: a quarter of a fair share of what is left, 1 … :data:`MAX_BATCH`.

    Batches shrink as the sweep ends (guided self-scheduling), so no worker is left idle
    while another finishes a long last batch, and early tasks are few and large.
    """
    return max(1, min(MAX_BATCH, math.ceil(remaining / (4 * max(slots, 1)))))


class Work:
    """What is left to submit.

    ``fresh`` runs are cut into batches as they go out (``size`` runs each, or
    :func:`guided_size`); ``retry`` holds batches lost with a dead worker; ``suspects`` hold
    runs to be tried one at a time with nothing else in flight.
    """

    def __init__(self, items: Sequence[Item], size: int | None = None, slots: int = 1) -> None:
        self.fresh: deque[Item] = deque(items)
        self.size = size
        self.slots = slots
        self.retry: deque[Batch] = deque()
        self.suspects: deque[Batch] = deque()

    def __bool__(self) -> bool:
        return bool(self.fresh or self.retry or self.suspects)

    def take(self) -> Batch:
        if self.retry:
            return self.retry.popleft()
        n = self.size or guided_size(len(self.fresh), self.slots)
        return Batch([self.fresh.popleft() for _ in range(min(n, len(self.fresh)))])

    def lost(self, batch: Batch, lost: WorkerLost, on_rows: Callable[[Batch, Rows], None]
             ) -> None:
        """Where a batch lost with a dead worker goes next."""
        batch.attempts += 1
        if lost.attributed or batch.alone:
            if len(batch.items) == 1:
                why = f"the worker died running this run by itself ({lost})"
                on_rows(batch, [_failed_row(batch.runs[0], why)])
            else:  # the backend already retried it: retry its runs one by one
                self.retry.extendleft(reversed(batch.singles()))
        elif batch.attempts >= 2:
            self.suspects.extend(batch.singles())
        else:
            self.retry.appendleft(batch)


def _failed_row(run: int, why: str) -> dict[str, Any]:
    return {"run": run, "status": "failed", "error": f"WorkerLost: {why}"}


def execute(work: Work, backend: Backend, on_rows: Callable[[Batch, Rows], None],
            stop: StopFlag, warn: Callable[[str], None], poll: float = 0.2) -> None:
    """Run ``work`` on ``backend`` until all is done or ``stop`` is requested."""
    in_flight = 0
    alone = False
    while (work or in_flight) and not stop.requested:
        while not alone:
            if work.suspects:
                if in_flight:
                    break
                batch = work.suspects.popleft()
                batch.alone = alone = True
            elif (work.fresh or work.retry) and in_flight < backend.capacity:
                batch = work.take()
            else:
                break
            backend.submit(batch)
            in_flight += 1
        lost: list[int] = []
        for batch, outcome in backend.wait(poll):
            in_flight -= 1
            alone = alone and not batch.alone
            if isinstance(outcome, list):
                on_rows(batch, outcome)
            elif isinstance(outcome, WorkerLost):
                lost += batch.runs
                work.lost(batch, outcome, on_rows)
            else:
                raise BackendError(f"a task failed outside its runs (runs {batch.runs[0]}…): "
                                   f"{type(outcome).__name__}: {outcome}") from outcome
        if lost:
            warn(f"{outcome_text(lost)} lost with a dead worker; trying again")


def outcome_text(runs: list[int]) -> str:
    runs = sorted(runs)
    shown = ", ".join(map(str, runs[:8])) + (" …" if len(runs) > 8 else "")
    return f"run{'s' if len(runs) != 1 else ''} {shown}"


def run_sweep(sweep: Sweep, out: Path, backend_factory: Callable[[dict[str, Any]], Backend],
              progress_stream: Any = None, warn: Callable[[str], None] = print,
              size: int | None = None, note: Callable[[str], None] | None = None
              ) -> SweepOutcome:
    """Run (or resume) ``sweep`` into the folder ``out``.

    Parameters
    ----------
    backend_factory
        Called with the runs' starting parameters (a dict) once there is work to do.
    progress_stream
        Where the progress bar goes (None: no bar).
    size
        Runs per batch (default: :func:`guided_size`).
    note
        Called with one-line messages about the session (resuming, where it runs).
    """
    runs = expand(sweep)  # every run validated before anything runs
    folder = SweepFolder.open(out, sweep)
    try:
        done = folder.done_runs(warn)  # a damaged part is moved aside: its runs run again
        todo = [r for r in runs if r.run not in done]
        result = SweepOutcome(folder.path, len(runs), len(done))
        if done and todo and note:
            note(f"resuming {folder.path}: {len(done)} of {len(runs)} runs already done")
        if todo:
            _run(sweep, folder, todo, result, backend_factory, progress_stream, warn, size,
                 note)
        if not result.interrupted:
            result.table = folder.write_results()
            result.complete = True
    finally:
        folder.discard()  # a new folder that nothing was written to goes; else unlocked
    return result


def _run(sweep: Sweep, folder: SweepFolder, todo: list[RunSpec], result: SweepOutcome,
         backend_factory: Callable[[dict[str, Any]], Backend], progress_stream: Any,
         warn: Callable[[str], None], size: int | None,
         note: Callable[[str], None] | None) -> None:
    keys = sweep.swept
    progress = Progress(result.total, result.already_done, progress_stream)

    def on_rows(batch: Batch, rows: Rows) -> None:
        values = dict(batch.items)
        folder.write_part(keys, [{**values[row["run"]], **row} for row in rows])
        result.ran += len(rows)
        for row in rows:
            result.statuses[row["status"]] = result.statuses.get(row["status"], 0) + 1
        progress.update(row["status"] for row in rows)

    with StopFlag() as stop:
        stop.at_once = True  # a signal while connecting ends the sweep now
        try:
            backend = backend_factory(sweep.start.as_dict())
        except KeyboardInterrupt:
            if not stop.requested:
                raise
            result.interrupted = stop.reason
            return
        finally:
            stop.at_once = False
        cancel = True
        try:
            if note:
                note(f"{len(todo)} runs on {backend.describe()}")
            items = [(r.run, dict(r.values)) for r in todo]
            progress.start()
            execute(Work(items, size, backend.capacity // 2), backend, on_rows, stop, warn)
            cancel = stop.requested
        finally:
            backend.close(cancel=cancel)
            progress.close()
        result.interrupted = stop.reason
