"""Metric expressions of a tune file: objectives and constraints read from a run's metrics.

An expression names a key of the metrics JSON (docs/contracts.md, "Metrics JSON"), or an
element of one of its lists (``switch_times[0]``: the first switch to MPC), or the length of
a list (``count(switch_back_times)``). Each number has a known range (an excess is never
negative, a fraction lies in 0 … 1), so that a constraint no run could satisfy is refused
before anything runs.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..core.params import suggest

INF = math.inf

#: Numeric metrics → the range their value lies in.
NUMBERS: dict[str, tuple[float, float]] = {
    "duration_s": (0.0, INF), "steps": (1.0, INF), "t_full_rank": (0.0, INF),
    "w_err_at_switch": (0.0, INF), "w_err_final": (0.0, INF), "rms_cmd_pre": (0.0, INF),
    "rms_cmd_post": (0.0, INF), "rms_cmd": (0.0, INF), "frac_within_2deg_post": (0.0, 1.0),
    "max_abs_p": (0.0, INF), "p_excess_max": (0.0, INF), "p_excess_max_mpc": (0.0, INF),
    "delta_excess_max_mpc": (0.0, INF), "qp_solves": (0.0, INF), "qp_failures": (0.0, INF),
    "dt": (0.0, INF), "mpc_fraction": (0.0, 1.0),
}
#: List metrics (times, s): ``KEY[i]`` is one element, ``count(KEY)`` their number.
LISTS = ("switch_times", "switch_back_times")
#: Metrics that measure the machine, not the run: not reproducible, so never tuned for.
MACHINE = ("wall_s", "realtime_factor", "qp_us_p50", "qp_us_p99")
#: Metrics that are not numbers.
OTHER = ("preset", "controller", "diverged", "interrupted")
#: Every key of the metrics JSON.
ALL_KEYS = (*NUMBERS, *LISTS, *MACHINE, *OTHER)

_INDEX = re.compile(r"^([a-z_0-9]+)\[(\d+)\]$")
_COUNT = re.compile(r"^count\(([a-z_0-9]+)\)$")


class ExpressionError(ValueError):
    """A metric expression that names no number of the metrics JSON."""


@dataclass(frozen=True, slots=True)
class Metric:
    """One number read from a run's metrics: ``key``, ``key[index]`` or ``count(key)``."""

    text: str
    key: str
    index: int | None = None
    count: bool = False

    @property
    def bounds(self) -> tuple[float, float]:
        """The range every value of this expression lies in."""
        if self.count:
            return (0.0, INF)
        if self.index is not None:
            return (0.0, INF)
        return NUMBERS[self.key]

    def value(self, metrics: Mapping[str, Any]) -> float | None:
        """The number in one run's ``metrics``; None where it is undefined (no switch)."""
        raw = metrics.get(self.key)
        if self.count:
            return float(len(raw or ()))
        if self.index is not None:
            items = raw or ()
            return float(items[self.index]) if self.index < len(items) else None
        return None if raw is None else float(raw)


def parse_metric(text: str) -> Metric:
    """Read a metric expression.

    Raises
    ------
    ExpressionError
        With a one-line message naming what is allowed.
    """
    s = text.strip()
    if m := _COUNT.match(s):
        key = m.group(1)
        if key not in LISTS:
            raise ExpressionError(f"count({key}): count() takes a list metric, one of "
                                  f"{', '.join(LISTS)}")
        return Metric(s, key, count=True)
    if m := _INDEX.match(s):
        key, index = m.group(1), int(m.group(2))
        if key not in LISTS:
            raise ExpressionError(f"{s}: only a list metric takes [i] ({', '.join(LISTS)})"
                                  + suggest(key, LISTS))
        return Metric(s, key, index=index)
    if s in LISTS:
        raise ExpressionError(f"{s} is a list: use {s}[0] (an element) or count({s})")
    if s in MACHINE:
        raise ExpressionError(f"{s} measures the machine, not the run (it differs from run to "
                              "run of the same parameters); tune for a metric of the run")
    if s in OTHER:
        raise ExpressionError(f"{s} is not a number (use the constraint 'not_diverged' for "
                              "divergence)")
    if s not in NUMBERS:
        raise ExpressionError(f"{s!r} is not a metric{suggest(s, (*NUMBERS, *LISTS))}; "
                              "allowed: a number of the metrics JSON (docs/contracts.md), "
                              "KEY[i] or count(KEY) of switch_times, switch_back_times")
    return Metric(s, s)
