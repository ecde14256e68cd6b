"""Tune files: parse, validate and normalize a ``TUNE.toml`` (docs/tuning.md).

A tune file names a base preset, fixed overrides (``[set]``), the keys to tune with their
ranges (``[params]``; default: the spec's slider range and log flag), the objectives
(``[objectives]``: metric expressions, each minimized or maximized, aggregated over the
robustness set), hard ``constraints``, the robustness set (``[robust]``: seeds × draws of
uncertain keys, drawn like a sweep's ``[random]``) and the held-out set that validates the
Pareto points (``[holdout]``). Everything is checked against the parameter spec here, before
anything runs; a mistake is a :class:`TuneError` with one line.
"""

from __future__ import annotations

import importlib.util
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config.locate import NAME_RE, parse_toml, read_toml
from ..core.params import ParamError, Params, check_consistency, coerce, get_spec, suggest
from ..core.text import show
from ..sweep import spec as sweep_spec
from ..sweep.expand import expand
from ..sweep.spec import (
    SweepError,
    digest,
    integer_field,
    jsonable,
    load_base,
    text_field,
)
from .metrics import ExpressionError, parse_metric
from .objectives import (
    AGGREGATES,
    DIRECTIONS,
    IMPLICIT,
    Constraint,
    Objective,
    check_satisfiable,
    parse_constraint,
)

TOP_KEYS = ("name", "description", "base", "seed", "trials", "batch", "sampler", "constraints",
            "set", "params", "objectives", "robust", "holdout")
SAMPLERS = ("tpe", "nsga2", "gp", "random")
ROBUST_KEYS = ("seeds", "draws", "seed", "paired", "random")
HOLDOUT_KEYS = ("seeds", "draws", "seed", "points")
OBJECTIVE_KEYS = ("direction", "aggregate", "alpha", "reference")
#: Most trials, runs per trial and runs of one robustness set.
MAX_TRIALS = 100_000
MAX_SET = 10_000
#: Version of the normalized form (part of the hash).
FORMAT = 1
#: The folder of the built-in tune files, beside the sweeps in presets/.
TUNES = "tunes"


class TuneError(SweepError):
    """A tune file or tune folder is not acceptable; the message is one readable line."""


@dataclass(frozen=True, slots=True)
class Range:
    """The search space of one tuned key: ``low … high`` (``log``), or ``values``."""

    key: str
    kind: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    values: tuple[Any, ...] | None = None

    def as_json(self) -> dict[str, Any]:
        if self.values is not None:
            return {"values": list(self.values)}
        return {"low": self.low, "high": self.high, "log": self.log}

    def describe(self) -> str:
        if self.values is not None:
            return f"{self.key} in {show(list(self.values))}"
        return f"{self.key} in {show(self.low)} … {show(self.high)}{' (log)' if self.log else ''}"


@dataclass(frozen=True, slots=True)
class RunSet:
    """A robustness or held-out set: the values each of its runs puts over a trial's."""

    runs: tuple[Mapping[str, Any], ...]
    normalized: Mapping[str, Any]


@dataclass(frozen=True, slots=True)
class Tune:
    """A validated tune file (see the module docstring)."""

    name: str
    description: str
    base_label: str
    base: Params
    start: Params
    seed: int
    trials: int
    batch: int
    sampler: str
    set: Mapping[str, Any]
    params: Mapping[str, Range]
    objectives: tuple[Objective, ...]
    constraints: tuple[Constraint, ...]
    robust: RunSet
    holdout: RunSet
    points: int
    source: str

    def normalized(self) -> dict[str, Any]:
        """What decides the trials (hashed by :meth:`digest`); ``name``, ``description``
        and ``trials`` are left out: a study may be continued to more trials."""
        return {
            "format": FORMAT,
            "base": jsonable(self.base.as_dict()),
            "seed": self.seed,
            "batch": self.batch,
            "sampler": self.sampler,
            "set": {k: jsonable(self.set[k]) for k in sorted(self.set)},
            "params": {k: r.as_json() for k, r in self.params.items()},
            "objectives": {o.name: o.as_json() for o in self.objectives},
            "constraints": [c.text for c in self.constraints],
            "robust": dict(self.robust.normalized),
            "holdout": {**self.holdout.normalized, "points": self.points},
        }

    def digest(self) -> str:
        return digest(self.normalized())

    def trial_params(self, values: Mapping[str, Any]) -> Params:
        """The full parameter set of a trial's values (no robustness draw)."""
        return self.start.replace(values)


def load(path: str | Path) -> Tune:
    """Read and validate a tune file, or a built-in one by name (``presets/tunes``)."""
    doc, p = read_toml(path, TUNES, "tune", TuneError)
    return from_document(doc, str(path), p.parent)


def parse(text: str, source: str = "tune", folder: Path | None = None) -> Tune:
    """Validate a tune document; ``folder`` resolves a relative ``base`` path."""
    return from_document(parse_toml(text, source, TuneError), source, folder)


def from_document(doc: Mapping[str, Any], source: str, folder: Path | None = None) -> Tune:
    """Validate a parsed tune document."""
    _known(doc, TOP_KEYS, source, "")
    name = text_field(doc, "name", Path(source).stem, source, error=TuneError)
    if not NAME_RE.match(name):
        raise TuneError(f"{source}: name = {name!r}: use 1-64 letters, digits, '-' or '_'")
    label = text_field(doc, "base", "paper", source, error=TuneError)
    base = load_base(label, source, folder, error=TuneError)
    seed = integer_field(doc, "seed", 0, source, 0, 2**32 - 1, error=TuneError)
    trials = integer_field(doc, "trials", 50, source, 1, MAX_TRIALS, error=TuneError)
    batch = integer_field(doc, "batch", 4, source, 1, 1000, error=TuneError)
    sampler = text_field(doc, "sampler", "tpe", source, error=TuneError)
    if sampler not in SAMPLERS:
        raise TuneError(f"{source}: sampler = {sampler!r}{suggest(sampler, SAMPLERS)}; "
                        f"allowed: {', '.join(SAMPLERS)}")
    if sampler == "gp" and importlib.util.find_spec("torch") is None:
        raise TuneError(f"{source}: sampler = \"gp\" needs PyTorch (pip install torch); or "
                        "use sampler = \"tpe\"")
    fixed = {}
    for key, value in _table(doc, "set", source).items():
        fixed[key] = _spec_value(key, value, f"{source}: [set]")
    try:
        start = base.replace(fixed)
    except ParamError as exc:
        raise TuneError(f"{source}: [set]: {exc}") from None
    params = {k: _range(k, v, source) for k, v in _table(doc, "params", source).items()}
    if not params:
        raise TuneError(f"{source}: [params] is empty: name at least one key to tune, e.g. "
                        "\"switch.eps_tol\" = {}")
    for key in params:
        if key in fixed:
            raise TuneError(f"{source}: {key} is in both [set] and [params]; keep one")
    _check_corners(start, params, source)
    objectives = _objectives(doc, source)
    constraints = _constraints(doc, source)
    robust, robust_doc = _run_set(doc.get("robust", {}), "robust", ROBUST_KEYS, start, params,
                                  source)
    holdout_doc = _holdout_doc(doc.get("holdout", {}), robust_doc, source)
    points = holdout_doc.pop("points")
    holdout, _ = _run_set(holdout_doc, "holdout", ROBUST_KEYS, start, params, source)
    description = text_field(doc, "description", "", source, error=TuneError)
    return Tune(name, description, label, base, start, seed, trials, batch, sampler, fixed,
                params, objectives, constraints, robust, holdout, points, source)


# ------------------------------------------------------------------------ small validators
def _known(table: Mapping[str, Any], allowed: Sequence[str], source: str, where: str) -> None:
    for key in table:
        if key not in allowed:
            raise TuneError(f"{source}: {where}unknown key '{key}'{suggest(key, allowed)}; "
                            f"allowed: {', '.join(allowed)}")


def _table(doc: Mapping[str, Any], name: str, source: str, spec_keys: bool = True
           ) -> Mapping[str, Any]:
    table = doc.get(name, {})
    if not isinstance(table, Mapping):
        raise TuneError(f"{source}: '{name}' must be a table [{name}], got {table!r}")
    if spec_keys:
        for key in table:
            try:
                get_spec(key)
            except ParamError as exc:
                raise TuneError(f"{source}: [{name}] {exc}") from None
    return table


def _spec_value(key: str, value: Any, where: str) -> Any:
    try:
        return coerce(key, value)
    except ParamError as exc:
        raise TuneError(f"{where} {exc}") from None


def _finite(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise TuneError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


# ------------------------------------------------------------------------------ [params]
def _range(key: str, table: Any, source: str) -> Range:
    where = f"{source}: [params] {key}"
    if not isinstance(table, Mapping):
        raise TuneError(f"{where}: expected a table {{ low = ..., high = ... }} or {{}} for the "
                        f"spec's slider range, got {table!r}")
    _known(table, ("low", "high", "log", "values"), source, f"[params] {key}: ")
    if "values" in table:
        return _values_range(key, table, where)
    return _number_range(key, table, where)


def _values_range(key: str, table: Mapping[str, Any], where: str) -> Range:
    spec = get_spec(key)
    if len(table) > 1:
        raise TuneError(f"{where}: give either values or low/high, not both")
    values = table["values"]
    if not isinstance(values, list) or not values:
        raise TuneError(f"{where}.values: expected a non-empty list, got {values!r}")
    out = tuple(_spec_value(key, v, f"{where}.values:") for v in values)
    if any(isinstance(v, tuple) for v in out):
        raise TuneError(f"{where}: a {spec.kind} value cannot be tuned (numbers, integers, "
                        "booleans and choices can)")
    if len(set(map(repr, out))) != len(out):
        raise TuneError(f"{where}.values: a value appears twice")
    return Range(key, spec.kind, values=out)


def _number_range(key: str, table: Mapping[str, Any], where: str) -> Range:
    spec = get_spec(key)
    if spec.kind not in ("float", "int"):
        raise TuneError(f"{where}: {key} is {spec.allowed()}: give values = [...] to choose "
                        "among some" if spec.kind in ("bool", "choice") else
                        f"{where}: a {spec.kind} value cannot be tuned (numbers, integers, "
                        "booleans and choices can)")
    default = spec.slider or (spec.lo, spec.hi)
    if default[0] is None or default[1] is None:
        default = (None, None)
    low = table.get("low", default[0])
    high = table.get("high", default[1])
    if low is None or high is None:
        raise TuneError(f"{where}: the spec has no slider range for it: give low and high")
    low, high = _finite(low, f"{where}.low"), _finite(high, f"{where}.high")
    log = table.get("log", spec.log if "low" not in table and "high" not in table else False)
    if not isinstance(log, bool):
        raise TuneError(f"{where}.log: expected true or false, got {log!r}")
    if not low < high:
        raise TuneError(f"{where}: the range {show(low)} … {show(high)} is empty (need "
                        "low < high)")
    if spec.kind == "int" and not (low.is_integer() and high.is_integer()):
        raise TuneError(f"{where}: {key} is an integer: low and high must be integers")
    if log and low <= 0:
        raise TuneError(f"{where}: a log range needs low > 0, got {show(low)}")
    for end, v in (("low", low), ("high", high)):
        _spec_value(key, int(v) if spec.kind == "int" else v, f"{where}.{end}:")
    return Range(key, spec.kind, low, high, log)


def default_range(key: str) -> Range:
    """The search space ``"KEY" = {}`` gives: the spec's slider range with its log flag (its
    bounds where it has no slider), or every value of a boolean or a choice.

    Raises
    ------
    TuneError
        If ``key`` is not a key of the spec, or a value of its kind cannot be tuned.
    """
    try:
        spec = get_spec(key)
    except ParamError as exc:
        raise TuneError(f"[params] {exc}") from None
    if spec.kind == "bool":
        return Range(key, spec.kind, values=(True, False))
    if spec.kind == "choice":
        return Range(key, spec.kind, values=tuple(spec.choices or ()))
    return _number_range(key, {}, f"[params] {key}")


def from_range(key: str, table: Mapping[str, Any], source: str = "new tune") -> Range:
    """The search space of ``"KEY" = TABLE`` in a tune file's ``[params]``, checked.

    Raises
    ------
    TuneError
        If ``key`` is not a spec key, cannot be tuned, or ``table`` is not a valid range.
    """
    try:
        get_spec(key)
    except ParamError as exc:
        raise TuneError(f"{source}: [params] {exc}") from None
    return _range(key, table, source)


def _ends(r: Range) -> tuple[Any, ...]:
    if r.values is not None:
        return r.values
    assert r.low is not None and r.high is not None
    if r.kind == "int":
        return (int(r.low), int(r.high))
    return (r.low, r.high)


def _check_corners(start: Params, params: Mapping[str, Range], source: str) -> None:
    """Every corner of the box (up to 10 keys; beyond, all-low and all-high) must pass the
    spec's cross-field rules, so that a trial cannot be refused for its values."""
    base = start.as_dict()
    keys = list(params)
    if len(keys) <= 10:
        corners = itertools.product(*(_ends(params[k]) for k in keys))
    else:
        corners = iter([tuple(_ends(params[k])[0] for k in keys),
                        tuple(_ends(params[k])[-1] for k in keys)])
    for corner in corners:
        values = dict(zip(keys, corner, strict=True))
        try:
            check_consistency({**base, **values}, start.plant)
        except ParamError as exc:
            at = ", ".join(f"{k} = {show(v)}" for k, v in values.items())
            raise TuneError(f"{source}: [params] the corner {at} of the search box is not a "
                            f"valid run: {exc}; narrow the range") from None


# -------------------------------------------------------------- objectives and constraints
def _objectives(doc: Mapping[str, Any], source: str) -> tuple[Objective, ...]:
    table = _table(doc, "objectives", source, spec_keys=False)
    if not table:
        raise TuneError(f"{source}: [objectives] is empty: name at least one metric, e.g. "
                        "\"rms_cmd_post\" = { direction = \"minimize\" }")
    out = []
    for text, entry in table.items():
        where = f"{source}: [objectives] {text}"
        try:
            metric = parse_metric(text)
        except ExpressionError as exc:
            raise TuneError(f"{source}: [objectives] {exc}") from None
        if isinstance(entry, str):
            entry = {"direction": entry}
        if not isinstance(entry, Mapping):
            raise TuneError(f"{where}: expected \"minimize\", \"maximize\" or a table "
                            f"{{ direction = ..., aggregate = ... }}, got {entry!r}")
        _known(entry, OBJECTIVE_KEYS, source, f"[objectives] {text}: ")
        direction = entry.get("direction")
        if direction not in DIRECTIONS:
            raise TuneError(f"{where}: direction = {direction!r}; allowed: "
                            f"{', '.join(DIRECTIONS)}")
        aggregate = entry.get("aggregate", "mean")
        if aggregate not in AGGREGATES:
            raise TuneError(f"{where}: aggregate = {aggregate!r}"
                            f"{suggest(str(aggregate), AGGREGATES)}; allowed: "
                            f"{', '.join(AGGREGATES)}")
        alpha = entry.get("alpha", 0.2)
        if "alpha" in entry and aggregate != "cvar":
            raise TuneError(f"{where}: alpha is the tail share of aggregate = \"cvar\" only")
        alpha = _finite(alpha, f"{where}.alpha")
        if not 0 < alpha <= 1:
            raise TuneError(f"{where}.alpha = {show(alpha)}: the tail share lies in (0, 1]")
        ref = entry.get("reference")
        ref = None if ref is None else _finite(ref, f"{where}.reference")
        out.append(Objective(metric, direction, aggregate, alpha, ref))
    return tuple(out)


def _constraints(doc: Mapping[str, Any], source: str) -> tuple[Constraint, ...]:
    raw = doc.get("constraints", [])
    if not isinstance(raw, list) or not all(isinstance(c, str) for c in raw):
        raise TuneError(f"{source}: constraints must be a list of strings like "
                        f"\"p_excess_max_mpc <= 0.8\", got {raw!r}")
    out: list[Constraint] = []
    for text in raw:
        try:
            c = parse_constraint(text)
        except ExpressionError as exc:
            raise TuneError(f"{source}: constraints: {exc}") from None
        if c.text in (o.text for o in out):
            raise TuneError(f"{source}: constraints: {text!r} appears twice")
        out.append(c)
    try:
        check_satisfiable(out)
    except ExpressionError as exc:
        raise TuneError(f"{source}: constraints: {exc}") from None
    for name in IMPLICIT:
        if name not in (c.text for c in out):
            out.append(Constraint(name))
    return tuple(out)


# --------------------------------------------------------------- robustness and held-out set
def _seeds(value: Any, where: str) -> list[int]:
    if isinstance(value, int) and not isinstance(value, bool):
        if not 1 <= value <= MAX_SET:
            raise TuneError(f"{where}.seeds = {value}: expected 1 … {MAX_SET} (seeds 0 … N-1) "
                            "or a list of seeds")
        return list(range(value))
    if not isinstance(value, list) or not value:
        raise TuneError(f"{where}.seeds: expected a number of seeds or a non-empty list, got "
                        f"{value!r}")
    seeds = [_spec_value("sim.seed", s, f"{where}.seeds:") for s in value]
    if len(set(seeds)) != len(seeds):
        raise TuneError(f"{where}.seeds: a seed appears twice")
    return seeds


def _check_uncertain(random: Any, seeds: Sequence[int], params: Mapping[str, Range],
                     name: str, where: str) -> None:
    if not isinstance(random, Mapping):
        raise TuneError(f"{where} random must be a table [{name}.random], got {random!r}")
    for key in random:
        if key in params:
            raise TuneError(f"{where} random: {key} is tuned in [params]; an uncertain key "
                            "cannot be tuned too")
        if key == "sim.seed" and seeds:
            raise TuneError(f"{where}: sim.seed is both in seeds and in random; keep one")
    if "sim.seed" in params and seeds:
        raise TuneError(f"{where}: seeds vary sim.seed, which is tuned in [params]")


def _run_set(table: Any, name: str, allowed: Sequence[str], start: Params,
             params: Mapping[str, Range], source: str) -> tuple[RunSet, dict[str, Any]]:
    where = f"{source}: [{name}]"
    if not isinstance(table, Mapping):
        raise TuneError(f"{where} must be a table, got {table!r}")
    _known(table, allowed, source, f"[{name}] ")
    seeds = _seeds(table["seeds"], where) if "seeds" in table else []
    random = table.get("random", {})
    _check_uncertain(random, seeds, params, name, where)
    draws = integer_field(table, "draws", 1 if random else 0, where, 0, MAX_SET, error=TuneError)
    if random and draws == 0:
        raise TuneError(f"{where}: draws = 0 but [{name}.random] has keys: draws >= 1")
    if draws and not random:
        raise TuneError(f"{where}: draws = {draws} but [{name}.random] is empty: give the "
                        "uncertain keys to draw")
    rng_seed = integer_field(table, "seed", 0, where, 0, 2**63 - 1, error=TuneError)
    paired = table.get("paired", False)
    if not isinstance(paired, bool):
        raise TuneError(f"{where}.paired: expected true or false, got {paired!r}")
    doc = {"seeds": seeds, "draws": draws, "seed": rng_seed, "paired": paired,
           "random": jsonable(dict(random))}
    if not seeds and not random:
        return RunSet(({},), doc), doc
    sweep_doc = {"name": name, "seed": rng_seed, "samples": draws, "paired": paired,
                 "grid": {"sim.seed": seeds} if seeds else {}, "random": dict(random)}
    if len(seeds or [0]) * max(draws, 1) > MAX_SET:
        raise TuneError(f"{where}: {len(seeds or [0]) * max(draws, 1)} runs per trial; at "
                        f"most {MAX_SET}")
    try:
        sweep = sweep_spec.from_document(sweep_doc, where, base=start)
        runs = tuple(dict(r.values) for r in expand(sweep))
    except SweepError as exc:
        raise TuneError(str(exc)) from None
    return RunSet(runs, {**doc, "random": sweep.normalized()["random"]}), doc


def _holdout_doc(table: Any, robust: Mapping[str, Any], source: str) -> dict[str, Any]:
    """The held-out set: new seeds and new draws of the robustness set's distributions."""
    where = f"{source}: [holdout]"
    if not isinstance(table, Mapping):
        raise TuneError(f"{where} must be a table, got {table!r}")
    _known(table, HOLDOUT_KEYS, source, "[holdout] ")
    points = integer_field(table, "points", 10, where, 0, 1000, error=TuneError)
    r_seeds = robust["seeds"]
    if "seeds" in table:
        seeds = _seeds(table["seeds"], where)
        if isinstance(table["seeds"], int) and r_seeds:   # a count: after the robust seeds
            seeds = [max(r_seeds) + 1 + s for s in seeds]
    else:
        seeds = [max(r_seeds) + 1 + i for i in range(len(r_seeds))] if r_seeds else []
    same = sorted(set(seeds) & set(r_seeds))
    if same:
        raise TuneError(f"{where}.seeds: {show(same)} are in the robustness set too; the "
                        "held-out set takes new seeds")
    draws = table.get("draws", robust["draws"])
    seed = table.get("seed", robust["seed"] + 1)
    if robust["random"] and seed == robust["seed"] and draws:
        raise TuneError(f"{where}.seed = {seed} is the robustness set's: the held-out draws "
                        "would repeat its draws; choose another seed")
    out: dict[str, Any] = {"points": points, "seeds": seeds, "draws": draws, "seed": seed,
                           "paired": robust["paired"], "random": robust["random"]}
    if not seeds:
        del out["seeds"]
    return out


def describe_values(values: Mapping[str, Any]) -> str:
    """``key = value, ...`` for people."""
    return ", ".join(f"{k} = {show(v)}" for k, v in values.items())


def dumps(normalized: Mapping[str, Any]) -> str:
    return json.dumps(normalized, sort_keys=False, separators=(",", ":"), allow_nan=False)
