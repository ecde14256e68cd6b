"""The ``[lesson]`` table of a preset: its schema and validation (no file access).

A lesson is a preset whose ``[lesson]`` table holds a ``title``, a ``summary`` and an ordered
list of ``[[lesson.steps]]`` (``text``, ``set``, ``reset``, ``until``: :mod:`.lessons`).
:func:`parse` checks a parsed table against the parameter spec; :mod:`.presets` calls it for
every preset that has one, :mod:`.lessons` loads and plays lessons.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from ..core.params import SECTIONS, SPEC_BY_KEY, ParamError, Params, coerce, suggest
from ..core.records import StepRecord

#: Checkpoints that wait for something the closed loop does (``until = "..."``).
UNTIL_EVENTS = ("full_rank", "switch_to_mpc", "switch_back", "plant_change")
#: Keys of the ``[lesson]`` table and of one step.
LESSON_KEYS = ("title", "summary", "steps")
STEP_KEYS = ("text", "set", "reset", "until")
MAX_STEPS = 50
MAX_TEXT = 20_000
MAX_TITLE = 200

_TIME_RE = re.compile(r"^\s*t\s*>=\s*([0-9]+(?:\.[0-9]*)?(?:[eE][+-]?[0-9]+)?)\s*(?:s)?\s*$")


@dataclass(frozen=True, slots=True)
class Until:
    """A step's checkpoint.

    Attributes
    ----------
    kind
        One of :data:`UNTIL_EVENTS`, or ``"time"``.
    t
        For ``"time"``: the checkpoint is the first sample with t ≥ this, s.
    text
        As written in the lesson file.
    """

    kind: str
    t: float | None
    text: str

    def reached(self, rec: StepRecord) -> bool:
        """True if ``rec`` (a sample of the step) is the checkpoint.

        ``full_rank`` is the first sample whose history stack has rank m (rank(Z) = m of
        Theorem 1); the events are the supervisor's switches (eq. 11 and the switch back)
        and true-plant changes.
        """
        if self.kind == "time":
            assert self.t is not None
            return rec.t >= self.t - 1e-9
        if self.kind == "full_rank":
            return rec.rank >= len(rec.W)   # rank m, the basis length
        return any(e.kind == self.kind for e in rec.events)


@dataclass(frozen=True, slots=True)
class Step:
    """One step of a lesson, with what entering it does.

    Attributes
    ----------
    number
        1-based position in the lesson.
    text
        Markdown.
    set
        Validated values applied when the step starts (dotted keys).
    reset
        As written in the file.
    until
        The checkpoint, or None (the step plays to the end of the run).
    params
        Parameters in force during the step (the lesson's preset plus every ``set`` so far).
    rebuild
        True if entering the step builds a new simulation at t = 0 (first step, ``reset``
        or a value that is not live-tunable).
    """

    number: int
    text: str
    set: Mapping[str, Any]
    reset: bool
    until: Until | None
    params: Params
    rebuild: bool


@dataclass(frozen=True, slots=True)
class Lesson:
    """A validated lesson: its preset and its steps."""

    name: str
    title: str
    summary: str = field(repr=False)
    params: Params = field(repr=False)
    steps: tuple[Step, ...] = field(repr=False)
    table: Mapping[str, Any] = field(repr=False, compare=False, default_factory=dict)

    def with_params(self, params: Params, source: str | None = None) -> Lesson:
        """The same steps on other base parameters (``--set`` / ``--duration``), revalidated."""
        return parse(self.table, params, source or f"lesson '{self.name}'")


def _err(source: str, what: str) -> ParamError:
    return ParamError(f"{source}: {what}")


def _flat_set(raw: Any, where: str, source: str) -> dict[str, Any]:
    """A step's ``set`` table as dotted keys (``{ switch = { eps_tol = .. } }`` accepted too)."""
    if not isinstance(raw, Mapping):
        raise _err(source, f"{where}.set must be a table of KEY = VALUE, e.g. "
                           '{ "switch.eps_tol" = 0.02 }')
    flat: dict[str, Any] = {}
    for key, value in raw.items():
        if isinstance(value, Mapping) and key in SECTIONS:
            for sub, v in value.items():
                flat[f"{key}.{sub}"] = v
        else:
            flat[key] = value
    for key, value in flat.items():
        if key not in SPEC_BY_KEY:
            raise _err(source, f"{where}.set: unknown key '{key}'{suggest(key, SPEC_BY_KEY)}")
        try:
            flat[key] = coerce(key, value)
        except ParamError as exc:
            raise _err(source, f"{where}.set: {exc}") from None
    return flat


def parse_until(raw: Any, where: str, source: str) -> Until:
    """Parse ``until``: an event name of :data:`UNTIL_EVENTS` or ``"t >= SECONDS"``."""
    allowed = ", ".join(UNTIL_EVENTS) + ' or "t >= SECONDS"'
    if not isinstance(raw, str):
        raise _err(source, f"{where}.until: expected a string, got {raw!r}; allowed: {allowed}")
    text = raw.strip()
    if text in UNTIL_EVENTS:
        return Until(text, None, text)
    m = _TIME_RE.match(text)
    if m:
        t = float(m.group(1))
        if not math.isfinite(t):
            raise _err(source, f"{where}.until = {raw!r}: the time must be finite")
        return Until("time", t, text)
    raise _err(source, f"{where}.until = {raw!r} is not allowed; allowed: {allowed}"
                       f"{suggest(text, UNTIL_EVENTS)}")


def _text(table: Mapping[str, Any], key: str, where: str, source: str, limit: int,
          required: bool = True) -> str:
    value = table.get(key)
    if value is None and not required:
        return ""
    if not isinstance(value, str) or not value.strip():
        raise _err(source, f"{where}.{key}: expected a non-empty string"
                           + ("" if value is None else f", got {type(value).__name__}"))
    if len(value) > limit:
        raise _err(source, f"{where}.{key} has {len(value)} characters; at most {limit}")
    return value


def parse(table: Any, params: Params, source: str = "lesson") -> Lesson:
    """Validate a ``[lesson]`` table against the preset's ``params``.

    Every ``set`` is checked against the spec and, applied in order, against the cross-key
    rules; a ``t >= SECONDS`` checkpoint must lie inside the run and after the previous one of
    the same run; a step after one that plays to the end must start a new run.

    Raises
    ------
    ParamError
        One line naming the file, the step and the key.
    """
    if not isinstance(table, Mapping):
        raise _err(source, "'lesson' must be a table [lesson] with title, summary and "
                           "[[lesson.steps]]")
    for key in table:
        if key not in LESSON_KEYS:
            raise _err(source, f"unknown key 'lesson.{key}'{suggest(key, LESSON_KEYS)}; "
                               f"allowed: {', '.join(LESSON_KEYS)}")
    title = _text(table, "title", "lesson", source, MAX_TITLE)
    summary = _text(table, "summary", "lesson", source, MAX_TEXT)
    raw_steps = table.get("steps")
    if not isinstance(raw_steps, list) or not raw_steps:
        raise _err(source, "lesson.steps: a lesson needs at least one [[lesson.steps]]")
    if len(raw_steps) > MAX_STEPS:
        raise _err(source, f"lesson.steps: {len(raw_steps)} steps; at most {MAX_STEPS}")
    steps: list[Step] = []
    for i, raw in enumerate(raw_steps, start=1):
        prev = steps[-1] if steps else None
        steps.append(_parse_step(raw, i, len(raw_steps), prev, params, source))
    _check_times(steps, source)
    return Lesson(params["name"], title.strip(), summary.strip(), params, tuple(steps),
                  table)


def _parse_step(raw: Any, i: int, n: int, prev: Step | None, base: Params,
                source: str) -> Step:
    where = f"lesson step {i} of {n}"
    if not isinstance(raw, Mapping):
        raise _err(source, f"{where}: expected a table [[lesson.steps]]")
    for key in raw:
        if key not in STEP_KEYS:
            raise _err(source, f"{where}: unknown key '{key}'{suggest(key, STEP_KEYS)}; "
                               f"allowed: {', '.join(STEP_KEYS)}")
    text = _text(raw, "text", where, source, MAX_TEXT)
    updates = _flat_set(raw.get("set", {}), where, source)
    reset = raw.get("reset", False)
    if not isinstance(reset, bool):
        raise _err(source, f"{where}.reset: expected true or false, got {reset!r}")
    until = parse_until(raw["until"], where, source) if "until" in raw else None
    current = base if prev is None else prev.params
    try:
        current = current.replace(updates) if updates else current
    except ParamError as exc:
        raise _err(source, f"{where}.set: {exc}") from None
    rebuild = prev is None or reset or any(not SPEC_BY_KEY[k].live for k in updates)
    if prev is not None and prev.until is None and not rebuild:
        raise _err(source, f"{where}: the previous step has no 'until', so it plays to the "
                           "end of the run; this step must start a new run (reset = true)")
    if until is not None and until.t is not None and until.t > current["sim.duration"]:
        raise _err(source, f"{where}.until = '{until.text}' is after the end of the run "
                           f"(sim.duration = {current['sim.duration']:g} s)")
    return Step(i, text, MappingProxyType(dict(updates)), reset, until, current, rebuild)


def _check_times(steps: list[Step], source: str) -> None:
    """Within one run, each ``t >= X`` checkpoint must come after the previous one."""
    last: float | None = None
    for step in steps:
        if step.rebuild:
            last = None
        t = step.until.t if step.until is not None else None
        if t is None:
            continue
        if last is not None and t <= last:
            raise _err(source, f"lesson step {step.number} of {len(steps)}.until = "
                               f"'{step.until.text}' is not after the previous checkpoint "
                               f"(t >= {last:g}) of the same run")
        last = t


