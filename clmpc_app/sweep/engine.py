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
import signal
import threading
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from .backends import Batch, Outcome, Rows, WorkerLost
from .expand import RunSpec, expand
from .progress import Progress
from .spec import Sweep, SweepError
from .store import SweepFolder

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


class StopFlag:
    """SIGINT / SIGTERM while a sweep runs: the first asks it to stop, a second interrupts."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def _handle(self, signum: int, _frame: object) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def reason(self) -> str | None:
        return None if self.signum is None else signal.Signals(self.signum).name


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


def batch_size(remaining: int, slots: int) -> int:
    """About eight batches per worker slot, between 1 and :data:`MAX_BATCH` runs each."""
    return max(1, min(MAX_BATCH, math.ceil(remaining / (max(slots, 1) * 8))))


def make_batches(specs: Sequence[RunSpec], size: int) -> list[Batch]:
    items = [(s.run, dict(s.values)) for s in specs]
    return [Batch(items[i:i + size]) for i in range(0, len(items), size)]


def _failed_row(run: int, why: str) -> dict[str, Any]:
    return {"run": run, "status": "failed", "error": f"WorkerLost: {why}"}


def execute(batches: Sequence[Batch], backend: Backend, on_rows: Callable[[Batch, Rows], None],
            stop: StopFlag, warn: Callable[[str], None], poll: float = 0.2) -> None:
    """Run ``batches`` on ``backend`` until all are done or ``stop`` is requested."""
    queue: deque[Batch] = deque(batches)
    suspects: deque[Batch] = deque()
    in_flight = 0
    alone = False
    while (queue or suspects or in_flight) and not stop.requested:
        while not alone:
            if suspects:
                if in_flight:
                    break
                batch = suspects.popleft()
                batch.alone = alone = True
            elif queue and in_flight < backend.capacity:
                batch = queue.popleft()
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
                _requeue(batch, outcome, queue, suspects, on_rows)
            else:
                raise BackendError(f"a task failed outside its runs (runs {batch.runs[0]}…): "
                                   f"{type(outcome).__name__}: {outcome}") from outcome
        if lost:
            warn(f"{outcome_text(lost)} lost with a dead worker; trying again")


def outcome_text(runs: list[int]) -> str:
    runs = sorted(runs)
    shown = ", ".join(map(str, runs[:8])) + (" …" if len(runs) > 8 else "")
    return f"run{'s' if len(runs) != 1 else ''} {shown}"


def _requeue(batch: Batch, lost: WorkerLost, queue: deque[Batch], suspects: deque[Batch],
             on_rows: Callable[[Batch, Rows], None]) -> None:
    """Where a batch lost with a dead worker goes next."""
    batch.attempts += 1
    if lost.attributed or batch.alone:
        if len(batch.items) == 1:
            why = f"the worker died running this run by itself ({lost})"
            on_rows(batch, [_failed_row(batch.runs[0], why)])
        else:  # the backend already retried it: retry its runs one by one
            queue.extendleft(reversed(batch.singles()))
    elif batch.attempts >= 2:
        suspects.extend(batch.singles())
    else:
        queue.appendleft(batch)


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
        Runs per batch (default: :func:`batch_size`).
    note
        Called with one-line messages about the session (resuming, where it runs).
    """
    runs = expand(sweep)  # every run validated before anything runs
    folder = SweepFolder.open(out, sweep)
    try:
        done = folder.done_runs()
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
        folder.close()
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
        backend = backend_factory(sweep.start.as_dict())
        cancel = True
        try:
            if note:
                note(f"{len(todo)} runs on {backend.describe()}")
            n = size or batch_size(len(todo), backend.capacity // 2)
            progress.start()
            execute(make_batches(todo, n), backend, on_rows, stop, warn)
            cancel = stop.requested
        finally:
            backend.close(cancel=cancel)
            progress.close()
        result.interrupted = stop.reason
