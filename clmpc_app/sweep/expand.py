"""Expand a sweep into its runs: grid × samples, random draws from one seeded generator.

Run ``i`` is grid point ``i // S`` (points in ``itertools.product`` order of the ``[grid]``
keys, the first key varying slowest) and sample ``i % S`` (``S`` = ``samples``, or 1 without
``[random]``). The draws come from ``numpy.random.default_rng(seed)`` in a fixed order, all
before anything runs: sample by sample, and within a sample key by key in file order. With
``paired = true`` (the default) every grid point gets the same ``S`` draws (common random
numbers: the grid's effect is not mixed with the draws' spread); with ``paired = false``
every run draws afresh, run by run. The same file therefore gives the same runs on any
machine and any backend.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.params import ParamError, Params, check_consistency, coerce
from ..core.text import show
from .spec import Distribution, Sweep, SweepError, scaled


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One run of a sweep: its index and the values of the swept keys (canonical)."""

    run: int
    values: Mapping[str, Any]


def _draw(d: Distribution, rng: np.random.Generator, start: Any) -> Any:
    a = d.args
    vector = isinstance(start, tuple)
    size = len(start) if vector else None
    if d.dist == "uniform":
        x = rng.uniform(a["low"], a["high"], size=size)
    elif d.dist == "normal":
        x = rng.normal(a["mean"], a["std"], size=size)
    elif d.dist == "integers":
        return int(rng.integers(a["low"], a["high"]))
    elif d.dist == "choice":
        return a["values"][int(rng.integers(len(a["values"])))]
    else:  # scale
        shared = vector and not a.get("per_element", True)
        f = np.asarray(rng.uniform(a["low"], a["high"], size=None if shared else size))
        return scaled(start, float(f) if f.ndim == 0 else tuple(float(v) for v in f))
    return tuple(float(v) for v in x) if vector else float(x)


def _draws(sweep: Sweep, rng: np.random.Generator) -> dict[str, Any]:
    """One sample's draws, key by key in file order, validated by the spec."""
    out = {}
    for key, d in sweep.random.items():
        value = _draw(d, rng, sweep.start[key])
        try:
            out[key] = coerce(key, value)
        except ParamError as exc:
            raise SweepError(f"{sweep.source}: [random] {key} (dist = '{d.dist}') drew a value "
                             f"outside the spec: {exc}; narrow the distribution") from None
    return out


def iter_runs(sweep: Sweep) -> Iterator[RunSpec]:
    """The runs in index order (values validated one key at a time)."""
    rng = np.random.default_rng(sweep.seed)
    s = sweep.samples_per_point
    paired = [_draws(sweep, rng) for _ in range(s)] if sweep.paired else None
    keys = tuple(sweep.grid)
    run = 0
    for point in itertools.product(*sweep.grid.values()):
        for k in range(s):
            drawn = paired[k] if paired is not None else _draws(sweep, rng)
            yield RunSpec(run, {**dict(zip(keys, point, strict=True)), **drawn})
            run += 1


def expand(sweep: Sweep) -> list[RunSpec]:
    """Every run of ``sweep``, each checked against the cross-field rules of the spec.

    Raises
    ------
    SweepError
        Naming the first run whose parameter set is not valid, and why.
    """
    start = sweep.start.as_dict()
    runs = []
    for spec in iter_runs(sweep):
        try:
            check_consistency({**start, **spec.values}, sweep.start.plant)
        except ParamError as exc:
            raise SweepError(f"{sweep.source}: run {spec.run} ({describe(spec.values)}): "
                             f"{exc}") from None
        runs.append(spec)
    return runs


def params_of(sweep: Sweep, spec: RunSpec) -> Params:
    """The full parameter set of one run."""
    return sweep.start.replace(spec.values)


def run_spec(sweep: Sweep, run: int) -> RunSpec:
    """Run ``run`` of ``sweep`` (drawing everything before it, as the sweep did)."""
    if not 0 <= run < sweep.n_runs:
        raise SweepError(f"run {run} is not in this sweep; runs are 0 … {sweep.n_runs - 1}")
    return next(itertools.islice(iter_runs(sweep), run, None))


def describe(values: Mapping[str, Any]) -> str:
    """``key = value, ...`` in the user's notation."""
    return ", ".join(f"{k} = {show(v, quote=True)}" for k, v in values.items())

