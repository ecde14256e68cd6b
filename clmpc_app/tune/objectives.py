"""Objectives and hard constraints of a tune, and how they aggregate over the robustness set.

A trial runs the same parameters on every member of the robustness set (seeds × draws).
Each objective aggregates its per-run values by ``mean``, ``worst`` (the largest for a
minimized objective, the smallest for a maximized one) or ``cvar`` (the mean of the worst
``alpha`` share of the runs, at least one run). A constraint must hold on *every* run: its
violation is the largest over the runs (≤ 0: satisfied), as Optuna's ``constraints_func``
expects. Two constraints are always added: ``not_diverged`` (a diverged or failed run makes
the trial infeasible, never a crash) and ``defined`` (every objective has a value, e.g. the
run switched at all when ``switch_times[0]`` is an objective).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..core.text import show
from .metrics import ExpressionError, Metric, parse_metric

DIRECTIONS = ("minimize", "maximize")
AGGREGATES = ("mean", "worst", "cvar")
#: Named constraints (no operator): what each asks of every run.
NAMED = {
    "not_diverged": "no run diverged or failed",
    "no_switch_back": "no switch back to adaptive control",
    "switched": "every run switched to MPC",
}
#: Constraints every tune has.
IMPLICIT = ("not_diverged", "defined")
OPERATORS = ("<=", ">=", "==")
_CONSTRAINT = re.compile(r"^\s*(\S.*?)\s*(<=|>=|==|<|>|=)\s*(\S+)\s*$")


@dataclass(frozen=True, slots=True)
class Objective:
    """One objective: a metric, its direction, its aggregate over the robustness set."""

    metric: Metric
    direction: str
    aggregate: str = "mean"
    alpha: float = 0.2
    reference: float | None = None

    @property
    def name(self) -> str:
        return self.metric.text

    def combine(self, values: Sequence[float | None]) -> float | None:
        """The aggregate of the per-run values; None if any run leaves it undefined."""
        if not values or any(v is None or not math.isfinite(v) for v in values):
            return None
        xs = sorted(float(v) for v in values if v is not None)
        if self.direction == "maximize":
            xs.reverse()                  # worst first either way: the end of the list
        if self.aggregate == "mean":
            return math.fsum(xs) / len(xs)
        if self.aggregate == "worst":
            return xs[-1]
        k = max(1, math.ceil(self.alpha * len(xs) - 1e-9))
        tail = xs[-k:]
        return math.fsum(tail) / len(tail)

    def as_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"direction": self.direction, "aggregate": self.aggregate}
        if self.aggregate == "cvar":
            out["alpha"] = self.alpha
        if self.reference is not None:
            out["reference"] = self.reference
        return out

    def label(self) -> str:
        how = f"CVaR {show(self.alpha)}" if self.aggregate == "cvar" else self.aggregate
        return f"{self.name} ({how}, {'min' if self.direction == 'minimize' else 'max'})"


@dataclass(frozen=True, slots=True)
class Constraint:
    """``METRIC OP BOUND`` or a named constraint; :meth:`violation` ≤ 0 when it holds."""

    text: str
    metric: Metric | None = None
    op: str | None = None
    bound: float = 0.0

    def violation(self, row: Mapping[str, Any], objectives: Sequence[Objective] = ()) -> float:
        """How far one run's results row misses this constraint (≤ 0: it holds).

        An undefined metric (an MPC figure of a run that never switched) holds vacuously;
        ``defined`` is what asks for the objectives' values.
        """
        failed = row.get("status") == "failed"
        if self.text == "not_diverged":
            return 1.0 if failed or row.get("diverged") else 0.0
        if failed:
            return 1.0
        if self.text == "defined":
            return float(sum(o.metric.value(row) is None for o in objectives))
        if self.text == "no_switch_back":
            return float(len(row.get("switch_back_times") or ()))
        if self.text == "switched":
            return 0.0 if row.get("switch_times") else 1.0
        assert self.metric is not None
        x = self.metric.value(row)
        if x is None:
            return 0.0
        if self.op == "<=":
            return x - self.bound
        if self.op == ">=":
            return self.bound - x
        return abs(x - self.bound)


def parse_constraint(text: str) -> Constraint:
    """Read ``"p_excess_max_mpc <= 0.8"``, ``"qp_failures == 0"`` or a named constraint.

    Raises
    ------
    ExpressionError
        One line naming what is wrong and what is allowed.
    """
    s = text.strip()
    if s in NAMED or s in IMPLICIT:
        return Constraint(s)
    m = _CONSTRAINT.match(s)
    if not m:
        raise ExpressionError(f"{text!r}: expected 'METRIC <= NUMBER', 'METRIC >= NUMBER', "
                              f"'METRIC == NUMBER' or one of {', '.join(NAMED)}")
    lhs, op, rhs = m.groups()
    if op not in OPERATORS:
        raise ExpressionError(f"{text!r}: operator {op!r}; allowed: {', '.join(OPERATORS)}")
    try:
        bound = float(rhs)
    except ValueError:
        raise ExpressionError(f"{text!r}: the bound {rhs!r} is not a number") from None
    if not math.isfinite(bound):
        raise ExpressionError(f"{text!r}: the bound must be a finite number")
    return Constraint(s, parse_metric(lhs), op, bound)


def check_satisfiable(constraints: Sequence[Constraint]) -> None:
    """Refuse constraints that no run could satisfy: a bound outside the metric's range
    (``p_excess_max_mpc <= -1``), or two that contradict each other.

    Raises
    ------
    ExpressionError
        Naming the constraint(s) and the metric's range.
    """
    ranges: dict[str, tuple[float, float, list[str]]] = {}
    for c in constraints:
        if c.metric is None:
            continue
        lo, hi, seen = ranges.get(c.metric.text, (*c.metric.bounds, []))
        if c.op in ("<=", "=="):
            hi = min(hi, c.bound)
        if c.op in (">=", "=="):
            lo = max(lo, c.bound)
        seen = [*seen, c.text]
        if lo > hi:
            b_lo, b_hi = c.metric.bounds
            if len(seen) == 1:
                raise ExpressionError(f"{c.text!r} can never hold: {c.metric.text} lies in "
                                      f"{show(b_lo)} … {show(b_hi)}")
            raise ExpressionError(f"{' and '.join(repr(t) for t in seen)} cannot hold together")
        ranges[c.metric.text] = (lo, hi, seen)


def trial_constraints(constraints: Sequence[Constraint], objectives: Sequence[Objective],
                      rows: Sequence[Mapping[str, Any]]) -> list[float]:
    """One violation per constraint, the largest over the runs (≤ 0: feasible)."""
    return [max(c.violation(r, objectives) for r in rows) for c in constraints]


def trial_values(objectives: Sequence[Objective], rows: Sequence[Mapping[str, Any]]
                 ) -> list[float | None]:
    """Each objective aggregated over the runs (None: undefined on some run)."""
    out = []
    for o in objectives:
        ok = [r for r in rows if r.get("status") != "failed"]
        values = [o.metric.value(r) for r in ok] if len(ok) == len(rows) else [None]
        out.append(o.combine(values))
    return out


__all__ = ["AGGREGATES", "DIRECTIONS", "IMPLICIT", "NAMED", "Constraint", "ExpressionError",
           "Objective", "check_satisfiable", "parse_constraint", "trial_constraints",
           "trial_values"]
