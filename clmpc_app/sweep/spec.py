"""Sweep files: parse, validate and normalize a ``SWEEP.toml`` (docs/sweeps.md).

A sweep file names a base preset, fixed overrides (``[set]``), a full-factorial grid
(``[grid]``) and random draws per sample (``[random]``). Every key is a key of the parameter
spec (:data:`~clmpc_app.core.params.SPECS`) and every value is validated by it here, before
anything runs; a mistake is a :class:`SweepError` with one line naming the file, the table,
the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..config import presets
from ..config.locate import NAME_RE, SWEEPS, parse_toml, read_toml
from ..core.params import SPEC_BY_KEY, ParamError, Params, ParamSpec, coerce, get_spec, suggest

#: Top-level keys of a sweep file.
TOP_KEYS = ("name", "description", "base", "seed", "samples", "paired", "set", "grid", "random")

#: Distributions of ``[random]``: required arguments, then optional ones.
DISTS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "uniform": (("low", "high"), ()),
    "normal": (("mean", "std"), ()),
    "integers": (("low", "high"), ()),
    "choice": (("values",), ()),
    "scale": (("low", "high"), ("per_element",)),
}

#: Which parameter kinds each distribution may draw.
DIST_KINDS = {
    "uniform": ("float", "vector"),
    "normal": ("float", "vector"),
    "integers": ("int",),
    "choice": ("float", "int", "bool", "choice", "text", "vector", "segments", "changes"),
    "scale": ("float", "vector"),
}

#: Most runs one sweep may hold (bounded memory while expanding and merging).
MAX_RUNS = 100_000

#: Version of the normalized form (part of the hash).
FORMAT = 1


class SweepError(ParamError):
    """A sweep file or sweep folder is not acceptable; the message is one readable line."""


@dataclass(frozen=True, slots=True)
class Distribution:
    """One ``[random]`` entry: draw ``key`` from ``dist`` with canonical ``args``."""

    key: str
    dist: str
    args: Mapping[str, Any]

    def as_json(self) -> dict[str, Any]:
        return {"dist": self.dist, **{k: jsonable(v) for k, v in self.args.items()}}


@dataclass(frozen=True, slots=True)
class Sweep:
    """A validated sweep file.

    Attributes
    ----------
    base
        The base preset's parameters (``[set]`` not applied).
    start
        ``base`` with ``[set]`` applied: what every run starts from and what ``scale``
        multiplies.
    grid
        Swept key → its values (canonical), in file order; the first key varies slowest.
    random
        Drawn key → its distribution, in file order (the order of the draws).
    """

    name: str
    description: str
    base_label: str
    base: Params
    start: Params
    seed: int
    samples: int
    paired: bool
    set: Mapping[str, Any]
    grid: Mapping[str, tuple[Any, ...]]
    random: Mapping[str, Distribution]
    source: str

    @property
    def swept(self) -> tuple[str, ...]:
        """The swept keys, one results column each: grid keys, then random keys."""
        return (*self.grid, *self.random)

    @property
    def samples_per_point(self) -> int:
        return self.samples if self.random else 1

    @property
    def n_points(self) -> int:
        return math.prod(len(v) for v in self.grid.values())

    @property
    def n_runs(self) -> int:
        return self.n_points * self.samples_per_point

    def normalized(self) -> dict[str, Any]:
        """What decides the runs, in canonical JSON form (hashed by :meth:`digest`).

        ``name`` and ``description`` are left out (renaming a sweep changes no run); the base
        preset enters by value, so an edited base file changes the hash too.
        """
        return {
            "format": FORMAT,
            "base": jsonable(self.base.as_dict()),
            "seed": self.seed,
            "samples": self.samples,
            "paired": self.paired,
            "set": {k: jsonable(self.set[k]) for k in sorted(self.set)},
            "grid": {k: [jsonable(v) for v in vs] for k, vs in self.grid.items()},
            "random": {k: d.as_json() for k, d in self.random.items()},
        }

    def digest(self) -> str:
        return digest(self.normalized())


def digest(normalized: Mapping[str, Any]) -> str:
    """SHA-256 of a normalized sweep (keys in their significant order)."""
    text = json.dumps(normalized, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def jsonable(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {k: jsonable(v) for k, v in value.items()}
    return value


def load(path: str | Path) -> Sweep:
    """Read and validate a sweep file, or a built-in sweep by name (``presets/sweeps``)."""
    doc, p = read_toml(path, SWEEPS, "sweep", SweepError)
    return from_document(doc, str(path), p.parent)


def parse(text: str, source: str = "sweep", folder: Path | None = None) -> Sweep:
    """Validate a sweep document; ``folder`` resolves a relative ``base`` path."""
    return from_document(parse_toml(text, source, SweepError), source, folder)


def from_document(doc: Mapping[str, Any], source: str, folder: Path | None = None,
                  base: Params | None = None) -> Sweep:
    """Validate a parsed sweep document (``base`` given: use it instead of loading one)."""
    for key in doc:
        if key not in TOP_KEYS:
            raise SweepError(f"{source}: unknown key '{key}'{suggest(key, TOP_KEYS)}; "
                             f"allowed: {', '.join(TOP_KEYS)}")
    name = text_field(doc, "name", Path(source).stem, source)
    if not NAME_RE.match(name):
        raise SweepError(f"{source}: name = {name!r}: use 1-64 letters, digits, '-' or '_'")
    label = text_field(doc, "base", "paper", source)
    if base is None:
        base = load_base(label, source, folder)
    seed = integer_field(doc, "seed", 0, source, 0, 2**63 - 1)
    samples = integer_field(doc, "samples", 0, source, 0, MAX_RUNS)
    paired = doc.get("paired", True)
    if not isinstance(paired, bool):
        raise SweepError(f"{source}: paired must be true or false, got {paired!r}")
    tables = {t: _table(doc, t, source) for t in ("set", "grid", "random")}
    fixed = {k: _coerce(k, v, f"{source}: [set]") for k, v in tables["set"].items()}
    try:
        start = base.replace(fixed)
    except ParamError as exc:
        raise SweepError(f"{source}: [set]: {exc}") from None
    grid = {k: _grid_values(k, v, source) for k, v in tables["grid"].items()}
    random = {k: _distribution(k, v, start[k], source) for k, v in tables["random"].items()}
    _check_overlap(fixed, grid, random, source)
    if random and samples == 0:
        raise SweepError(f"{source}: [random] needs samples >= 1 (samples = 0 is grid only)")
    if samples and not random:
        raise SweepError(f"{source}: samples = {samples} but [random] is empty: every sample "
                         "would repeat the same run; add [random] keys or set samples = 0")
    if not grid and not random:
        raise SweepError(f"{source}: nothing to sweep: give [grid] values or [random] draws")
    sweep = Sweep(name, text_field(doc, "description", "", source), label, base, start, seed,
                  samples, paired, fixed, grid, random, source)
    if sweep.n_runs > MAX_RUNS:
        raise SweepError(f"{source}: {sweep.n_runs} runs ({sweep.n_points} grid points x "
                         f"{sweep.samples_per_point} samples); at most {MAX_RUNS} per sweep, "
                         "split it into several")
    return sweep


def from_normalized(normalized: Mapping[str, Any], name: str, source: str) -> Sweep:
    """Rebuild a sweep from its normalized form (a sweep folder's manifest)."""
    try:
        base = Params(normalized["base"])
    except ParamError as exc:
        raise SweepError(f"{source}: the stored base preset no longer validates: {exc}") from None
    doc = {"name": name, "seed": normalized["seed"], "samples": normalized["samples"],
           "paired": normalized["paired"], "set": normalized["set"], "grid": normalized["grid"],
           "random": normalized["random"]}
    return from_document(doc, source, base=base)


def load_base(label: str, source: str, folder: Path | None,
              error: type[SweepError] = SweepError) -> Params:
    """The base preset ``label`` of a sweep or tune file (a ``.toml`` path is looked up
    beside the file first); a bad one is ``error`` naming ``source``."""
    candidate = label
    if folder is not None and label.endswith(".toml") and not Path(label).is_absolute():
        beside = folder / label
        if beside.is_file():
            candidate = str(beside)
    try:
        return presets.load(candidate)
    except ParamError as exc:
        raise error(f"{source}: base: {exc}") from None


def text_field(doc: Mapping[str, Any], key: str, default: str, source: str,
               error: type[SweepError] = SweepError) -> str:
    """The string ``doc[key]`` (``default`` if absent)."""
    value = doc.get(key, default)
    if not isinstance(value, str):
        raise error(f"{source}: {key} must be a string, got {value!r}")
    return value


def integer_field(doc: Mapping[str, Any], key: str, default: int, source: str, lo: int,
                  hi: int, error: type[SweepError] = SweepError) -> int:
    """The integer ``doc[key]`` in ``lo`` … ``hi`` (``default`` if absent; not a bool)."""
    value = doc.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise error(f"{source}: {key} = {value!r}: expected an integer in {lo} … {hi}")
    return value


def _table(doc: Mapping[str, Any], name: str, source: str) -> Mapping[str, Any]:
    table = doc.get(name, {})
    if not isinstance(table, Mapping):
        raise SweepError(f"{source}: '{name}' must be a table [{name}] of \"KEY\" = ..., "
                         f"got {table!r}")
    for key in table:
        try:
            get_spec(key)
        except ParamError as exc:
            raise SweepError(f"{source}: [{name}] {exc}") from None
    return table


def _coerce(key: str, value: Any, where: str) -> Any:
    try:
        return coerce(key, value)
    except ParamError as exc:
        raise SweepError(f"{where} {exc}") from None


def _grid_values(key: str, values: Any, source: str) -> tuple[Any, ...]:
    where = f"{source}: [grid]"
    if not isinstance(values, list):
        raise SweepError(f"{where} {key}: expected a list of values, got {values!r}")
    if not values:
        raise SweepError(f"{where} {key}: the list of values is empty (a grid needs at least "
                         "one value per key)")
    out = tuple(_coerce(key, v, where) for v in values)
    if len(set(map(repr, out))) != len(out):
        raise SweepError(f"{where} {key}: a value appears twice")
    return out


def _check_overlap(fixed: Mapping[str, Any], grid: Mapping[str, Any],
                   random: Mapping[str, Distribution], source: str) -> None:
    for key in grid:
        if key in random:
            raise SweepError(f"{source}: {key} is in both [grid] and [random]; keep one")
        if key in fixed:
            raise SweepError(f"{source}: {key} is in both [set] and [grid]; keep one")
    for key, d in random.items():
        if key in fixed and d.dist != "scale":
            raise SweepError(f"{source}: {key} is in both [set] and [random] (only a 'scale' "
                             "draw may build on a [set] value)")


def _distribution(key: str, table: Any, start: Any, source: str) -> Distribution:
    where = f"{source}: [random] {key}"
    if not isinstance(table, Mapping) or "dist" not in table:
        raise SweepError(f"{where}: expected a table {{ dist = ..., ... }}, got {table!r}")
    dist = table["dist"]
    if dist not in DISTS:
        raise SweepError(f"{where}: unknown distribution {dist!r}{suggest(str(dist), DISTS)}; "
                         f"allowed: {', '.join(DISTS)}")
    spec = SPEC_BY_KEY[key]
    if spec.kind == "vector" and isinstance(start, tuple) and len(start) != spec.length:
        spec = dataclasses.replace(spec, length=len(start))   # the plant's basis length
    if spec.kind not in DIST_KINDS[dist]:
        hint = " (use 'integers')" if spec.kind == "int" else ""
        raise SweepError(f"{where}: dist = '{dist}' cannot draw a {spec.kind} value{hint}; "
                         f"{key} is {spec.allowed()}")
    required, optional = DISTS[dist]
    args = {k: v for k, v in table.items() if k != "dist"}
    for arg in args:
        if arg not in required + optional:
            raise SweepError(f"{where}: unknown argument '{arg}' of dist = '{dist}'; "
                             f"allowed: {', '.join(required + optional)}")
    for arg in required:
        if arg not in args:
            raise SweepError(f"{where}: dist = '{dist}' needs {' and '.join(required)}")
    checker = {"uniform": _uniform, "normal": _normal, "integers": _integers,
               "choice": _choice, "scale": _scale}[dist]
    return Distribution(key, dist, checker(spec, args, start, where))


def _numbers(spec: ParamSpec, value: Any, where: str) -> float | tuple[float, ...]:
    """A scalar, or for a vector key a scalar (broadcast) or a list of its length."""
    n = spec.length if spec.kind == "vector" else None
    if isinstance(value, list) and n is not None:
        if len(value) != n:
            raise SweepError(f"{where}: expected {n} numbers, got {value!r}")
        return tuple(_finite(v, where) for v in value)
    x = _finite(value, where)
    return (x,) * n if n is not None else x


def _finite(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SweepError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _pairs(a: Any, b: Any) -> list[tuple[float, float]]:
    return list(zip(a, b, strict=True)) if isinstance(a, tuple) else [(a, b)]


def _uniform(spec: ParamSpec, args: Mapping[str, Any], _start: Any, where: str) -> dict:
    low = _numbers(spec, args["low"], f"{where}.low")
    high = _numbers(spec, args["high"], f"{where}.high")
    if any(lo > hi for lo, hi in _pairs(low, high)):
        raise SweepError(f"{where}: low = {args['low']!r} must not exceed high = "
                         f"{args['high']!r}")
    _coerce(spec.key, low, f"{where}.low:")
    _coerce(spec.key, high, f"{where}.high:")
    return {"low": low, "high": high}


def _normal(spec: ParamSpec, args: Mapping[str, Any], _start: Any, where: str) -> dict:
    mean = _numbers(spec, args["mean"], f"{where}.mean")
    std = _numbers(spec, args["std"], f"{where}.std")
    if any(s < 0 for _, s in _pairs(mean, std)):
        raise SweepError(f"{where}: std = {args['std']!r} must be >= 0")
    _coerce(spec.key, mean, f"{where}.mean:")
    return {"mean": mean, "std": std}


def _integers(spec: ParamSpec, args: Mapping[str, Any], _start: Any, where: str) -> dict:
    low, high = args["low"], args["high"]
    for arg, v in (("low", low), ("high", high)):
        if isinstance(v, bool) or not isinstance(v, int):
            raise SweepError(f"{where}.{arg}: expected an integer, got {v!r}")
    if low >= high:
        raise SweepError(f"{where}: need low < high (draws are low <= n < high), got "
                         f"low = {low}, high = {high}")
    _coerce(spec.key, low, f"{where}.low:")
    _coerce(spec.key, high - 1, f"{where}.high - 1:")
    return {"low": low, "high": high}


def _choice(spec: ParamSpec, args: Mapping[str, Any], _start: Any, where: str) -> dict:
    values = args["values"]
    if not isinstance(values, list) or not values:
        raise SweepError(f"{where}.values: expected a non-empty list, got {values!r}")
    return {"values": tuple(_coerce(spec.key, v, f"{where}.values:") for v in values)}


def _scale(spec: ParamSpec, args: Mapping[str, Any], start: Any, where: str) -> dict:
    per_element = args.get("per_element", True)
    if not isinstance(per_element, bool):
        raise SweepError(f"{where}.per_element: expected true or false, got {per_element!r}")
    if spec.kind == "vector" and not per_element:
        low = _finite(args["low"], f"{where}.low")
        high = _finite(args["high"], f"{where}.high")
    else:
        low = _numbers(spec, args["low"], f"{where}.low")
        high = _numbers(spec, args["high"], f"{where}.high")
    if any(lo > hi for lo, hi in _pairs(low, high)):
        raise SweepError(f"{where}: low = {args['low']!r} must not exceed high = "
                         f"{args['high']!r}")
    for name, factor in (("low", low), ("high", high)):
        _coerce(spec.key, scaled(start, factor), f"{where}.{name} x base value:")
    out: dict[str, Any] = {"low": low, "high": high}
    if spec.kind == "vector":
        out["per_element"] = per_element
    return out


def scaled(start: Any, factor: float | tuple[float, ...]) -> Any:
    """``start`` × ``factor``, elementwise for a vector (a scalar factor broadcasts)."""
    if isinstance(start, tuple):
        factors = factor if isinstance(factor, tuple) else (factor,) * len(start)
        return tuple(b * f for b, f in zip(start, factors, strict=True))
    return start * factor
