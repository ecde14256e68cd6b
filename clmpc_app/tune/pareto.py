"""Pareto fronts and hypervolume of a tune's trials (every objective turned into a minimum).

A trial is *feasible* when every constraint holds and every objective is defined; a feasible
trial is *Pareto* when no other feasible trial is at least as good in every objective and
better in one, *dominated* otherwise. The hypervolume is the volume dominated by the Pareto
points up to the reference point (per objective: its ``reference`` in the tune file, else the
worst feasible value plus a tenth of the feasible range).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .objectives import Objective

Point = tuple[float, ...]


def as_minimum(objectives: Sequence[Objective], values: Sequence[float]) -> Point:
    """The values with every maximized objective negated."""
    return tuple(-v if o.direction == "maximize" else v
                 for o, v in zip(objectives, values, strict=True))


def dominates(a: Point, b: Point) -> bool:
    return all(x <= y for x, y in zip(a, b, strict=True)) and a != b


def nondominated(points: Sequence[Point]) -> list[int]:
    """Indices of the points no other point dominates (ties: every copy is kept)."""
    return [i for i, p in enumerate(points)
            if not any(dominates(q, p) for j, q in enumerate(points) if j != i)]


def reference_point(objectives: Sequence[Objective], points: Sequence[Point]) -> Point:
    """The hypervolume's reference point, in minimum form."""
    out = []
    for k, o in enumerate(objectives):
        if o.reference is not None:
            out.append(-o.reference if o.direction == "maximize" else o.reference)
            continue
        xs = [p[k] for p in points]
        if not xs:
            out.append(1.0)
            continue
        hi, lo = max(xs), min(xs)
        out.append(hi + 0.1 * (hi - lo) + 1e-9 * max(1.0, abs(hi)))
    return tuple(out)


def hypervolume(points: Sequence[Point], ref: Point) -> float:
    """The volume the points dominate up to ``ref`` (exact; slices dimension by dimension)."""
    pts = [p for p in points if all(x < r for x, r in zip(p, ref, strict=True))]
    if not pts:
        return 0.0
    if len(ref) == 1:
        return ref[0] - min(p[0] for p in pts)
    if len(ref) == 2:
        total, best = 0.0, ref[1]
        for x, y in sorted(pts):
            if y < best:
                total += (ref[0] - x) * (best - y)
                best = y
        return total
    pts.sort(key=lambda p: p[-1])
    total = 0.0
    for i, p in enumerate(pts):
        upper = pts[i + 1][-1] if i + 1 < len(pts) else ref[-1]
        if upper > p[-1]:
            front = [q[:-1] for q in pts[:i + 1]]
            total += hypervolume(front, ref[:-1]) * (upper - p[-1])
    return total


def history(points: Sequence[Point | None], ref: Point) -> list[float]:
    """Hypervolume after each trial, in trial order (None: an infeasible trial)."""
    out, seen = [], []
    current = 0.0
    for p in points:
        if p is not None and all(math.isfinite(x) for x in p):
            seen.append(p)
            current = hypervolume(seen, ref)
        out.append(current)
    return out
