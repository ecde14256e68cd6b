"""One trial's results: the rows of its runs → aggregated values, constraints, metrics.

What is stored with a trial (Optuna user attributes, JSON): ``values`` (each objective's
aggregate, None where undefined), ``constraints`` (one violation per constraint, ≤ 0 holds),
``statuses`` (runs ok / diverged / failed), ``metrics`` (the mean over the runs of every
numeric metric) and ``sim_s`` (the runs' simulation wall time, summed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from .metrics import NUMBERS
from .objectives import trial_constraints, trial_values
from .spec import Tune


def summarize(tune: Tune, rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """What a trial leaves in the study, from its runs' results rows (run order)."""
    statuses = {s: sum(r.get("status") == s for r in rows) for s in ("ok", "diverged",
                                                                        "failed")}
    means: dict[str, float | None] = {}
    for key in NUMBERS:
        xs = [r.get(key) for r in rows]
        good = [float(x) for x in xs if x is not None and math.isfinite(x)]
        means[key] = math.fsum(good) / len(good) if good and len(good) == len(xs) else None
    errors = sorted({r["error"] for r in rows if r.get("error")})
    return {
        "values": trial_values(tune.objectives, rows),
        "constraints": trial_constraints(tune.constraints, tune.objectives, rows),
        "statuses": statuses,
        "metrics": means,
        "sim_s": math.fsum(float(r.get("wall_s") or 0.0) for r in rows),
        "errors": errors[:3],
    }


def feasible(summary: Mapping[str, Any]) -> bool:
    """Every constraint holds (violation ≤ 0)."""
    return all(v <= 0 for v in summary["constraints"])


def failing(tune: Tune, constraints: Sequence[float]) -> list[str]:
    """The constraints a trial misses, as written."""
    return [c.text for c, v in zip(tune.constraints, constraints, strict=True) if v > 0]
