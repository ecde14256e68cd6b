"""A tune's trials read back from its study, classified: Pareto, dominated or infeasible."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import optuna

from .pareto import Point, as_minimum, history, nondominated, reference_point
from .spec import Tune
from .trials import failing

CLASSES = ("pareto", "dominated", "infeasible")


@dataclass(frozen=True, slots=True)
class TrialRecord:
    """One told trial: its parameters, aggregated values, constraints and class."""

    number: int
    params: Mapping[str, Any]
    values: tuple[float | None, ...]
    constraints: tuple[float, ...]
    failing: tuple[str, ...]
    kind: str
    metrics: Mapping[str, float | None]
    statuses: Mapping[str, int]
    sim_s: float

    @property
    def feasible(self) -> bool:
        return self.kind != "infeasible"


@dataclass(frozen=True, slots=True)
class StudyResults:
    """Every complete trial in trial order, the reference point and hypervolume history."""

    trials: tuple[TrialRecord, ...]
    reference: Point
    hypervolume: tuple[float, ...]

    @property
    def pareto(self) -> list[TrialRecord]:
        """The Pareto trials, sorted by the first objective."""
        return sorted((t for t in self.trials if t.kind == "pareto"),
                      key=lambda t: (t.values[0], t.number))


def collect(tune: Tune, study: optuna.Study) -> StudyResults:
    """Read and classify the complete trials of ``study``."""
    frozen = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    raw = []
    for t in sorted(frozen, key=lambda t: t.number):
        attrs = t.user_attrs
        values = tuple(attrs.get("values", [None] * len(tune.objectives)))
        cons = tuple(attrs.get("constraints", [1.0]))
        ok = all(v <= 0 for v in cons) and all(v is not None for v in values)
        raw.append((t, values, cons, ok))
    points = [as_minimum(tune.objectives, v) for _, v, _, ok in raw if ok]
    front = set(nondominated(points))
    ref = reference_point(tune.objectives, points)
    records, k = [], 0
    for t, values, cons, ok in raw:
        if ok:
            kind = "pareto" if k in front else "dominated"
            k += 1
        else:
            kind = "infeasible"
        records.append(TrialRecord(t.number, dict(t.params), values, cons,
                                   tuple(failing(tune, cons)), kind,
                                   dict(t.user_attrs.get("metrics", {})),
                                   dict(t.user_attrs.get("statuses", {})),
                                   float(t.user_attrs.get("sim_s", 0.0))))
    hv = history([as_minimum(tune.objectives, r.values) if r.feasible else None
                  for r in records], ref)
    return StudyResults(tuple(records), ref, tuple(hv))


def front_hypervolume(results: StudyResults) -> float:
    return results.hypervolume[-1] if results.hypervolume else 0.0


def by_number(records: Sequence[TrialRecord]) -> dict[int, TrialRecord]:
    return {r.number: r for r in records}
