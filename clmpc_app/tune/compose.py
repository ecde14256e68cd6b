"""A tune file composed from a few choices (the dashboard's Tune folder; docs/tuning.md).

The dashboard lets a user choose the keys to tune, the objectives, the constraints and a
budget; :func:`compose` turns those :class:`Choices` into the document of a tune file, which
:func:`~clmpc_app.tune.spec.from_document` validates like any file and :func:`to_toml` writes
so that ``clmpc tune FILE`` runs (and resumes) exactly that tune. Nothing here reads or
writes files.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ..core.text import toml
from .spec import Range, TuneError

#: Constraints the dashboard offers first (the issue's examples).
DEFAULT_CONSTRAINTS = ("p_excess_max_mpc <= 0.8", "no_switch_back", "qp_failures == 0")
#: Most trials, seeds and Pareto points a dashboard tune may ask for.
MAX_TRIALS = 2000
MAX_SEEDS = 50
#: The largest relative uncertainty of W* (a share: 0.5 is ±50 %).
MAX_UNCERTAINTY = 0.9
_SPLIT = re.compile(r"[;\n]")
_BARE = re.compile(r"[A-Za-z0-9_-]+")


@dataclass(frozen=True, slots=True)
class Choices:
    """What a user chose for a tune.

    Attributes
    ----------
    params
        The keys to tune and their search spaces (in the order chosen).
    objectives
        ``(metric expression, direction)`` pairs, one or more.
    aggregate
        How every objective aggregates over the robustness set (``mean``, ``worst``,
        ``cvar``).
    constraints
        Constraint expressions (``"p_excess_max_mpc <= 0.8"``, ``"no_switch_back"``, …).
    trials, batch, sampler, seed
        The budget, the trials asked at once, the Optuna sampler and its seed.
    seeds
        Runs per trial: ``sim.seed`` 0 … seeds − 1.
    uncertainty
        W* drawn as W* × U(1 − u, 1 + u) for every run (0: the base's W*).
    duration
        ``sim.duration`` of the trials' runs (None: the base's).
    points
        Pareto points validated on the held-out set.
    """

    params: Mapping[str, Range]
    objectives: tuple[tuple[str, str], ...]
    aggregate: str = "mean"
    constraints: tuple[str, ...] = DEFAULT_CONSTRAINTS
    trials: int = 24
    batch: int = 4
    sampler: str = "tpe"
    seed: int = 0
    seeds: int = 2
    uncertainty: float = 0.1
    duration: float | None = None
    points: int = 4


def split_constraints(text: str) -> tuple[str, ...]:
    """The constraints of a text box: one per line or separated by ``;`` (blanks ignored)."""
    return tuple(part.strip() for part in _SPLIT.split(str(text)) if part.strip())


def _space(r: Range) -> dict[str, Any]:
    if r.values is not None:
        return {"values": list(r.values)}
    assert r.low is not None and r.high is not None
    low, high = (int(r.low), int(r.high)) if r.kind == "int" else (r.low, r.high)
    return {"low": low, "high": high, "log": r.log}


def compose(choices: Choices, name: str, base: str, description: str = "") -> dict[str, Any]:
    """The tune document of ``choices`` on base preset ``base`` (a name or a .toml path).

    Raises
    ------
    TuneError
        For what the document cannot even hold (no key, no objective, a budget out of its
        bounds); everything else is left to :func:`~clmpc_app.tune.spec.from_document`.
    """
    if not choices.params:
        raise TuneError("choose at least one key to tune (Key, then Add key)")
    if not choices.objectives:
        raise TuneError("choose at least one objective")
    metrics = [m for m, _ in choices.objectives]
    if len(set(metrics)) != len(metrics):
        raise TuneError(f"the objectives repeat {metrics[0]}: choose two different metrics")
    _bounded("trials", choices.trials, 1, MAX_TRIALS)
    _bounded("runs per trial", choices.seeds, 1, MAX_SEEDS)
    if not 0.0 <= choices.uncertainty <= MAX_UNCERTAINTY:
        raise TuneError(f"W* uncertainty {choices.uncertainty:g}: allowed 0 … "
                        f"{MAX_UNCERTAINTY:g} (a share of W*)")
    doc: dict[str, Any] = {
        "name": name, "description": description, "base": base, "seed": choices.seed,
        "trials": choices.trials, "batch": choices.batch, "sampler": choices.sampler,
        "constraints": list(choices.constraints),
        "set": {} if choices.duration is None else {"sim.duration": float(choices.duration)},
        "params": {k: _space(r) for k, r in choices.params.items()},
        "objectives": {m: {"direction": d, "aggregate": choices.aggregate}
                       for m, d in choices.objectives},
        "robust": {"seeds": choices.seeds},
        "holdout": {"points": choices.points},
    }
    if choices.uncertainty > 0:
        u = float(choices.uncertainty)
        doc["robust"].update(draws=1, seed=1, random={
            "plant.W": {"dist": "scale", "low": 1.0 - u, "high": 1.0 + u}})
        doc["holdout"].update(seed=2)
    return doc


def _bounded(what: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise TuneError(f"{what} {value!r}: allowed {lo} … {hi}")


def _key(key: str) -> str:
    return key if _BARE.fullmatch(key) else toml(key)


def _inline(table: Mapping[str, Any]) -> str:
    return "{ " + ", ".join(f"{_key(k)} = {_value(v)}" for k, v in table.items()) + " }"


def _value(value: Any) -> str:
    if isinstance(value, Mapping):
        return _inline(value)
    if isinstance(value, list | tuple) and value and isinstance(value[0], Mapping):
        return "[" + ", ".join(_inline(v) for v in value) + "]"
    return toml(value)


def to_toml(doc: Mapping[str, Any]) -> str:
    """``doc`` (a tune document) as a tune file that :func:`tomllib.loads` reads back equal."""
    lines = [f"{k} = {_value(v)}" for k, v in doc.items() if not isinstance(v, Mapping)]
    for section, table in doc.items():
        if isinstance(table, Mapping):
            lines += ["", f"[{section}]", *(f"{_key(k)} = {_value(v)}"
                                            for k, v in table.items())]
    return "\n".join(lines) + "\n"


def describe(choices: Choices) -> Sequence[str]:
    """One line per chosen key: ``switch.eps_tol in 0.005 … 0.2 (log)``."""
    return [r.describe() for r in choices.params.values()]
