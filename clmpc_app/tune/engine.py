"""Run a tune: ask Optuna for trials, run them through the sweep engine, tell the results.

Ask-and-tell in generations of ``batch`` trials: the sampler proposes ``batch`` trials, every
run of every trial (the robustness set) goes to the backend as the sweep engine's work
(:func:`clmpc_app.sweep.engine.execute`: batched, the same retry rules after a dead worker),
and the trials are told in trial order once the generation is back. The sequence of trials
thus depends only on the tune file and the sampler seed, not on the backend or the timing.

Every told trial is in ``DIR/study.db`` at once (one transaction). A signal stops the
generation in flight and its trials are dropped (never told); the next session (the same
command) reloads the study and asks again, so an interrupted tune (SIGINT, SIGTERM or SIGKILL)
loses nothing but the runs that were in flight.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna

from ..sweep.backends import Batch, Rows
from ..sweep.engine import Backend, StopFlag, Work, execute
from .folder import TuneFolder
from .progress import TrialProgress
from .spec import Tune
from .study import Studies, distributions, told_values
from .trials import feasible, summarize


@dataclass
class TuneOutcome:
    """What one ``clmpc tune`` session did."""

    folder: Path
    total: int
    already_done: int
    ran: int = 0
    interrupted: str | None = None
    optuna_s: float = 0.0
    store_s: float = 0.0
    sim_s: float = 0.0
    wall_s: float = 0.0
    timings: list[float] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return self.interrupted is None


def run_rows(backend: Backend, start_items: list[tuple[int, Mapping[str, Any]]],
             stop: StopFlag, warn: Callable[[str], None]) -> dict[int, dict[str, Any]]:
    """Run ``(index, values)`` items on ``backend``; the rows by index (fewer when stopped)."""
    rows: dict[int, dict[str, Any]] = {}

    def on_rows(_batch: Batch, got: Rows) -> None:
        for row in got:
            rows[int(row["run"])] = row

    execute(Work(start_items, None, max(backend.capacity // 2, 1)), backend, on_rows, stop,
            warn)
    return rows


def _ask(study: optuna.Study, tune: Tune, n: int) -> list[optuna.trial.Trial]:
    space = distributions(tune)
    return [study.ask(space) for _ in range(n)]


def run_tune(tune: Tune, out: Path, backend_factory: Callable[[dict[str, Any]], Backend],
             trials: int | None = None, progress_stream: Any = None,
             warn: Callable[[str], None] = print,
             note: Callable[[str], None] | None = None) -> TuneOutcome:
    """Run (or resume) ``tune`` into ``out`` until ``trials`` trials are complete.

    Parameters
    ----------
    backend_factory
        Called with the runs' starting parameters once there is work to do.
    trials
        Trials to complete in all (default: the file's ``trials``).
    """
    total = trials or tune.trials
    folder = TuneFolder.open(out, tune)
    t_start = time.perf_counter()
    try:
        studies = Studies(tune, folder.url)
        done = studies.complete
        result = TuneOutcome(folder.path, total, done)
        if note and done and done < total:
            note(f"resuming {folder.path}: {done} of {total} trials done")
        try:
            if done < total:
                _loop(tune, studies, total - done, result, backend_factory, progress_stream,
                      warn, note)
        finally:
            studies.flush()
            result.store_s = studies.store_s
    finally:
        folder.close()
    result.wall_s = time.perf_counter() - t_start
    return result


def _loop(tune: Tune, studies: Studies, todo: int, result: TuneOutcome,
          backend_factory: Callable[[dict[str, Any]], Backend], progress_stream: Any,
          warn: Callable[[str], None], note: Callable[[str], None] | None) -> None:
    runs = tune.robust.runs
    study = studies.memory
    progress = TrialProgress(result.total, result.already_done, progress_stream)
    with StopFlag() as stop:
        backend = backend_factory(tune.start.as_dict())
        cancel = True
        try:
            if note:
                note(f"{todo} trials x {len(runs)} runs on {backend.describe()}")
            progress.start()
            left = todo
            while left > 0 and not stop.requested:
                t0 = time.perf_counter()
                gen = _ask(study, tune, min(tune.batch, left))
                asked = time.perf_counter() - t0
                items = [(j * len(runs) + r, {**values, **trial.params})
                         for j, trial in enumerate(gen) for r, values in enumerate(runs)]
                rows = run_rows(backend, items, stop, warn)
                if stop.requested:
                    break
                t1 = time.perf_counter()
                flags = []
                for j, trial in enumerate(gen):
                    mine = [rows[j * len(runs) + r] for r in range(len(runs))]
                    summary = summarize(tune, mine)
                    for key, value in summary.items():
                        trial.set_user_attr(key, value)
                    studies.keep(study.tell(trial, told_values(tune, summary["values"])))
                    result.sim_s += summary["sim_s"]
                    flags.append(feasible(summary))
                spent = asked + time.perf_counter() - t1
                result.optuna_s += spent
                result.timings.append(spent / len(gen))
                result.ran += len(gen)
                left -= len(gen)
                progress.update(flags)
            cancel = stop.requested
        finally:
            backend.close(cancel=cancel)
            progress.close()
        result.interrupted = stop.reason
