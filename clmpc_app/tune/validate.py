"""Held-out validation of the Pareto points, and the run each ``pareto/NN.toml`` reproduces.

The chosen Pareto points (at most ``[holdout] points``, by the first objective) are run
again on the held-out set: new seeds and new draws of the robustness set's uncertain keys.
Each point's objectives are aggregated there as in the study, and its constraints checked on
every held-out run; a point whose constraint fails there is marked, never dropped. Each point
is also run once as its preset (the base with ``[set]`` and the point's values, no draw):
the metrics ``clmpc run pareto/NN.toml --metrics`` reproduces.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..sweep.engine import Backend, StopFlag
from .engine import run_rows
from .results import TrialRecord
from .spec import Tune
from .trials import failing, summarize


@dataclass(frozen=True, slots=True)
class Validation:
    """One Pareto point on the held-out set, and its preset's own run."""

    number: int
    values: tuple[float | None, ...]
    constraints: tuple[float, ...]
    failing: tuple[str, ...]
    nominal: Mapping[str, Any]

    @property
    def holds(self) -> bool:
        return not self.failing


def validate(tune: Tune, points: Sequence[TrialRecord], backend: Backend, stop: StopFlag,
             warn: Callable[[str], None]) -> list[Validation]:
    """Run ``points`` on the held-out set and once each as a preset (empty when stopped)."""
    held = tune.holdout.runs
    per = len(held) + 1
    items: list[tuple[int, Mapping[str, Any]]] = []
    for j, p in enumerate(points):
        items.append((j * per, {**p.params, "name": preset_name(tune, p)}))   # its preset
        items += [(j * per + 1 + r, {**values, **p.params}) for r, values in enumerate(held)]
    rows = run_rows(backend, items, stop, warn)
    if stop.requested:
        return []
    out = []
    for j, p in enumerate(points):
        mine = [rows[j * per + 1 + r] for r in range(len(held))]
        s = summarize(tune, mine)
        nominal = {k: v for k, v in rows[j * per].items()
                   if k not in ("run", "status", "error")}
        out.append(Validation(p.number, tuple(s["values"]), tuple(s["constraints"]),
                              tuple(failing(tune, s["constraints"])), nominal))
    return out


def preset_name(tune: Tune, point: TrialRecord) -> str:
    """The ``name`` of a Pareto point's preset: stable, by its trial number."""
    return f"{tune.name}_trial_{point.number}"


def as_json(v: Validation) -> dict[str, Any]:
    return {"trial": v.number, "holdout_values": list(v.values),
            "holdout_constraints": list(v.constraints), "holdout_failing": list(v.failing),
            "preset_metrics": dict(v.nominal)}
