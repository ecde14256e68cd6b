"""The Optuna side of a tune: the study in SQLite, its sampler, the search space.

The sampler is Optuna's constrained one for the tune's ``sampler``: TPE (``tpe``, the
default; multivariate, with ``constraints_func``), NSGA-II (``nsga2``), Optuna's Gaussian
process (``gp``, needs PyTorch) or random search (``random``). Its constraints come from the
trial's user attribute ``constraints`` (one violation per constraint, ≤ 0: holds), written
before the trial is told. The sampler's seed is the tune's ``seed`` mixed with the number of
trials already stored, so a resumed study does not repeat the first session's draws. Optuna 5
deprecates ``constraints_func`` for ``Trial.set_constraint`` (one SQL transaction per
constraint); it is kept (until Optuna 7) because the constraints come with the trial's one
user attribute.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import optuna

from .spec import Range, Tune, TuneError

CONSTRAINTS = "constraints"
STUDY = "clmpc-tune"
COMPLETE = optuna.trial.TrialState.COMPLETE
#: A finite stand-in told to Optuna for an objective a trial leaves undefined (the trial is
#: infeasible by the constraint ``defined``, so the samplers rank it by its violation only).
PENALTY = 1e6

optuna.logging.set_verbosity(logging.WARNING)


def constraints_of(trial: optuna.trial.FrozenTrial) -> Sequence[float]:
    """The ``constraints_func`` of every sampler: violations stored with the trial."""
    return trial.user_attrs.get(CONSTRAINTS, (1.0,))


def make_sampler(tune: Tune, stored: int) -> optuna.samplers.BaseSampler:
    """The tune's sampler, seeded by ``tune.seed`` and the ``stored`` trial count."""
    seed = (tune.seed * 1_000_003 + stored) % 2**32
    with warnings.catch_warnings():  # constraints_func: deprecated in Optuna 5, kept to 7
        warnings.simplefilter("ignore", FutureWarning)
        return _sampler(tune, seed)


def _sampler(tune: Tune, seed: int) -> optuna.samplers.BaseSampler:
    if tune.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=seed, multivariate=True,
                                          constraints_func=constraints_of,
                                          n_startup_trials=max(tune.batch, 8))
    if tune.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=max(tune.batch, 10),
                                             constraints_func=constraints_of)
    if tune.sampler == "gp":
        try:
            import torch  # noqa: F401 - Optuna's GPSampler needs it
        except ImportError:
            raise TuneError(f"{tune.source}: sampler = \"gp\" needs PyTorch (pip install "
                            "torch); or use sampler = \"tpe\"") from None
        return optuna.samplers.GPSampler(seed=seed, constraints_func=constraints_of)
    return optuna.samplers.RandomSampler(seed=seed)


class Studies:
    """The study a tune keeps (SQLite) and the one its sampler works on (in memory).

    Optuna's RDB storage makes several SQL transactions per suggested value and per
    attribute, far more than a trial's simulation can hide on a busy disk; so the sampler
    asks and is told on an in-memory copy, and every told trial is added to the SQLite study
    in one transaction (:meth:`keep`). Opening copies the stored trials into memory first,
    so a resumed tune samples as if it had never stopped (trials asked but not told when it
    stopped are asked anew).
    """

    def __init__(self, tune: Tune, url: str) -> None:
        directions = [o.direction for o in tune.objectives]
        self.stored = optuna.create_study(storage=optuna.storages.RDBStorage(url),
                                          study_name=STUDY, directions=directions,
                                          load_if_exists=True)
        if "clmpc.tune" not in self.stored.user_attrs:
            self.stored.set_user_attr("clmpc.tune", tune.normalized())
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                self.stored.set_metric_names([o.name for o in tune.objectives])
        elif self.stored.user_attrs["clmpc.tune"] != tune.normalized():
            raise TuneError(f"{url}: the study was started from a different tune file")
        done = self.stored.get_trials(deepcopy=False, states=(COMPLETE,))
        self.memory = optuna.create_study(directions=directions,
                                          sampler=make_sampler(tune, len(done)))
        self.memory.add_trials(done)
        self._queue: queue.Queue[optuna.trial.FrozenTrial | None] = queue.Queue()
        self._writer: threading.Thread | None = None
        self._error: Exception | None = None
        #: Seconds the writer thread spent adding trials to SQLite (overlapping the runs).
        self.store_s = 0.0

    @property
    def complete(self) -> int:
        return len(self.memory.get_trials(deepcopy=False, states=(COMPLETE,)))

    def keep(self, trial: optuna.trial.FrozenTrial) -> None:
        """Add a told trial to the SQLite study (one transaction), on the writer thread:
        the write overlaps the next generation's runs."""
        if self._writer is None:
            self._writer = threading.Thread(target=self._write, name="clmpc-tune-store",
                                            daemon=True)
            self._writer.start()
        self._queue.put(trial)

    def _write(self) -> None:
        while (trial := self._queue.get()) is not None:
            t0 = time.perf_counter()
            try:
                self.stored.add_trial(trial)
                self.store_s += time.perf_counter() - t0
            except Exception as exc:  # reported by flush(), in the caller's thread
                self._error = exc

    def flush(self) -> None:
        """Wait until every kept trial is in the SQLite study.

        Raises
        ------
        TuneError
            If a write failed (a full disk, a removed folder).
        """
        if self._writer is not None:
            self._queue.put(None)
            self._writer.join()
            self._writer = None
        if self._error is not None:
            raise TuneError(f"cannot write the study: {type(self._error).__name__}: "
                            f"{self._error}")


def distributions(tune: Tune) -> dict[str, optuna.distributions.BaseDistribution]:
    """Optuna's distribution of every tuned key."""
    return {k: _distribution(r) for k, r in tune.params.items()}


def _distribution(r: Range) -> optuna.distributions.BaseDistribution:
    if r.values is not None:
        return optuna.distributions.CategoricalDistribution(r.values)
    assert r.low is not None and r.high is not None
    if r.kind == "int":
        return optuna.distributions.IntDistribution(int(r.low), int(r.high), log=r.log)
    return optuna.distributions.FloatDistribution(r.low, r.high, log=r.log)


def told_values(tune: Tune, values: Sequence[float | None]) -> list[float]:
    """What Optuna is told: the values, a penalty where one is undefined."""
    return [v if v is not None else (PENALTY if o.direction == "minimize" else -PENALTY)
            for o, v in zip(tune.objectives, values, strict=True)]


def params_of(trial: optuna.trial.FrozenTrial | optuna.trial.Trial) -> Mapping[str, Any]:
    """A trial's values of the tuned keys, in the spec's canonical form."""
    return dict(trial.params)
