"""Lessons: presets with a ``[lesson]`` table, and their headless run.

A lesson is a preset (docs/lessons/index.md) whose ``[lesson]`` table holds a ``title``, a
``summary`` and an ordered list of ``[[lesson.steps]]``. Each step has

- ``text``: markdown shown while the step plays (what to look at, what the paper says, a
  question to the class);
- ``set``: parameter values applied when the step starts, validated against the parameter
  spec like any preset (``set = { "switch.eps_tol" = 0.02 }``);
- ``reset``: start the simulation again at t = 0 (with the values set so far);
- ``until``: the checkpoint where the simulation pauses and the next step is offered, one of
  :data:`UNTIL_EVENTS` or ``"t >= SECONDS"``. A step without ``until`` plays to the end of
  the run.

Entering a step rebuilds the simulation (t = 0) if it is the first step, asks for ``reset``
or sets a value that cannot change while running (``ParamSpec.live`` is false); otherwise its
values are applied live at the next sample, as the dashboard's sliders would.

:func:`run` plays a lesson headless with every step applied at its checkpoint, so a lesson is
reproducible: the dashboard's Lesson panel and ``clmpc run LESSON`` see the same samples.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from .core.closed_loop import RunResult, Simulation
from .core.params import SECTIONS, SPEC_BY_KEY, ParamError, Params, _suggest, coerce
from .core.plant import N_BASIS
from .core.records import StepRecord, Trace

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

        ``full_rank`` is the first sample whose history stack has rank 6 (rank(Z) = m of
        Theorem 1); the events are the supervisor's switches (eq. 11 and the switch back)
        and true-plant changes.
        """
        if self.kind == "time":
            assert self.t is not None
            return rec.t >= self.t - 1e-9
        if self.kind == "full_rank":
            return rec.rank >= N_BASIS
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
            raise _err(source, f"{where}.set: unknown key '{key}'{_suggest(key, SPEC_BY_KEY)}")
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
                       f"{_suggest(text, UNTIL_EVENTS)}")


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
            raise _err(source, f"unknown key 'lesson.{key}'{_suggest(key, LESSON_KEYS)}; "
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
            raise _err(source, f"{where}: unknown key '{key}'{_suggest(key, STEP_KEYS)}; "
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


# ---------------------------------------------------------------------- loading
def from_toml(text: str, source: str = "lesson") -> Lesson | None:
    """The lesson of a preset document, or None if it has no ``[lesson]`` table."""
    from . import presets

    params = presets.from_toml(text, source)   # validates the preset and its lesson table
    table = tomllib.loads(text).get("lesson")
    return None if table is None else parse(table, params, source)


def _locate(name_or_path: str) -> tuple[Path, str] | None:
    """The file ``presets.load`` reads for ``name_or_path`` (same order), and its source."""
    from . import presets

    candidate = Path(name_or_path)
    if name_or_path.endswith(".toml") or os.sep in name_or_path or candidate.is_file():
        return candidate, str(candidate)
    if not presets.NAME_RE.match(name_or_path):
        return None
    builtin = presets._builtin_root() / f"{name_or_path}.toml"
    if builtin.is_file():
        return builtin, f"preset '{name_or_path}'"
    user = presets.user_dir() / f"{name_or_path}.toml"
    return (user, str(user)) if user.is_file() else None


def load(name_or_path: str) -> Lesson | None:
    """The lesson named ``name_or_path`` (built-in, user preset or file), or None if that
    preset has no ``[lesson]`` table.

    Raises
    ------
    ParamError
        If the preset does not exist or is invalid (the same messages as ``presets.load``).
    """
    from . import presets

    params = presets.load(name_or_path)
    found = _locate(name_or_path)
    if found is None:
        return None
    path, source = found
    table = tomllib.loads(path.read_text(encoding="utf-8")).get("lesson")
    return None if table is None else parse(table, params, source)


def builtin_lessons() -> list[str]:
    """Names of the built-in lessons (``lesson_…``), in file order."""
    from . import presets

    return [n for n in presets.builtin_names() if n.startswith("lesson_")]


# ---------------------------------------------------------------------- headless run
@dataclass(frozen=True, slots=True)
class Checkpoint:
    """Where a step of a headless run ended.

    Attributes
    ----------
    step
        1-based step number.
    until
        The checkpoint as written, or ``"end"`` for a step that plays to the end.
    reached
        False if the run ended (or diverged) before the checkpoint.
    t
        Time of the last sample of the step, s (None if the step emitted no sample).
    segment
        Index into :attr:`LessonRun.segments` of the run the step played in.
    index
        Row of that segment's columns at the last sample of the step (None if none).
    record
        That last sample itself (None if none).
    """

    step: int
    until: str
    reached: bool
    t: float | None
    segment: int
    index: int | None
    record: StepRecord | None = field(default=None, repr=False, compare=False)


@dataclass(slots=True)
class LessonRun:
    """A lesson played headless: one :class:`RunResult` per run (each rebuild starts one)."""

    lesson: Lesson
    segments: list[RunResult]
    checkpoints: list[Checkpoint]
    interrupted: bool = False

    @property
    def result(self) -> RunResult:
        """The last run: what ``--metrics`` and ``--export`` describe."""
        return self.segments[-1]

    @property
    def complete(self) -> bool:
        """Every checkpoint reached and nothing diverged or interrupted."""
        return (not self.interrupted and all(c.reached for c in self.checkpoints)
                and not any(s.diverged for s in self.segments))

    def columns_at(self, step: int) -> dict[str, float]:
        """Every export column at the checkpoint of ``step`` (1-based)."""
        cp = self.checkpoints[step - 1]
        if cp.index is None:
            raise ValueError(f"step {step} emitted no sample")
        cols = self.segments[cp.segment].columns
        return {k: float(v[cp.index]) for k, v in cols.items()}


RecordCallback = Callable[[StepRecord], None]


class _Segment:
    """The run being played: its simulation and what a :class:`RunResult` needs."""

    def __init__(self, params: Params, trace: Trace) -> None:
        self.sim = Simulation(params)
        self.trace = trace
        self.samples = 0
        self.qp_us: list[float] = []

    def step(self) -> StepRecord:
        rec = self.sim.step()
        self.trace.append(rec)
        self.samples += 1
        if self.trace.keep and rec.qp_us > 0.0:
            self.qp_us.append(rec.qp_us)
        return rec

    def result(self, interrupted: bool = False) -> RunResult:
        s = self.sim
        self.trace.flush()
        return RunResult(s.params, self.trace, s.diverged, s.wall_s, s.qp_solves,
                         s.qp_failures, self.qp_us, interrupted)


def step_note(step: Step, n: int) -> str:
    """The event text that marks the start of a step on the timeline."""
    first = step.text.strip().splitlines()[0].lstrip("#* ").strip()
    return f"lesson step {step.number} of {n}: {first[:80]}"


def sample_count(lesson: Lesson) -> int:
    """Samples a headless run of ``lesson`` emits at most: every run it builds, in full."""
    return sum(int(round(s.params["sim.duration"] / s.params["sim.dt"])) + 1
               for s in lesson.steps if s.rebuild)


def final_params(lesson: Lesson) -> Params:
    """Parameters in force at the end of the lesson (what the last run's outputs describe)."""
    return lesson.steps[-1].params


def run(lesson: Lesson, on_record: RecordCallback | None = None,
        on_new_run: Callable[[Params], None] | None = None,
        progress: Callable[[int, int], None] | None = None,
        stop_on_interrupt: bool = False, trace: Trace | None = None,
        max_samples: int | None = None) -> LessonRun:
    """Play ``lesson`` headless: each step's values applied at the previous checkpoint.

    Parameters
    ----------
    lesson
        A validated lesson.
    on_record
        Called with every record (e.g. a recorder).
    on_new_run
        Called with the parameters of every run after the first (a ``reset`` or a rebuild),
        before its first record (e.g. ``Recorder.new_run``).
    progress
        Called as ``progress(k, 1000)``, k growing with the steps done.
    stop_on_interrupt
        If True, KeyboardInterrupt ends the run early with ``interrupted = True``.
    trace
        Trace of the last run (the one ``--metrics`` and ``--export`` describe), e.g. a
        streaming one; earlier runs then stream to nowhere (their events are kept). By
        default every run keeps its columns.
    max_samples
        Refuse a lesson whose runs add up to more samples than this (:func:`sample_count`).

    Raises
    ------
    ParamError
        If the lesson is over ``max_samples``.
    """
    total = sample_count(lesson)
    if max_samples is not None and total > max_samples:
        raise ParamError(f"lesson '{lesson.name}' has {total:,} samples over all its runs, "
                         f"more than the sample budget of {max_samples:,}; raise sim.dt or "
                         "shorten sim.duration")
    last_build = max(s.number for s in lesson.steps if s.rebuild)
    segments: list[RunResult] = []
    checkpoints: list[Checkpoint] = []
    seg: _Segment | None = None
    n = len(lesson.steps)
    interrupted = False
    try:
        for step in lesson.steps:
            if step.rebuild:
                if seg is not None:
                    segments.append(seg.result())
                    if on_new_run is not None:
                        on_new_run(step.params)
                mine = trace if step.number == last_build and trace is not None else \
                    Trace(keep=trace is None)
                seg = _Segment(step.params, mine)
            elif step.set:
                assert seg is not None
                seg.sim.set_params(dict(step.set), source=f"lesson step {step.number}")
            assert seg is not None
            seg.sim.note(step_note(step, n))
            checkpoints.append(_play(seg, step, len(segments), on_record))
            if progress is not None:
                progress(int(1000 * step.number / n), 1000)
    except KeyboardInterrupt:
        if not stop_on_interrupt:
            raise
        interrupted = True
    if seg is not None:
        segments.append(seg.result(interrupted))
    return LessonRun(lesson, segments, checkpoints, interrupted)


class HeadlessRunner:
    """:func:`clmpc_app.core.closed_loop.run`'s signature for a lesson (``clmpc run LESSON``).

    Calling it plays the lesson with :func:`run` (the ``params`` argument is ignored: the
    lesson carries its own) and returns the last run's result, the one ``--metrics`` and
    ``--export`` describe; the whole :class:`LessonRun` is kept in :attr:`played`.

    Parameters
    ----------
    lesson
        The lesson, with any ``--set`` / ``--duration`` already applied (``with_params``).
    on_new_run
        Called with the parameters of each run after the first (e.g. ``Recorder.new_run``).
    """

    def __init__(self, lesson: Lesson,
                 on_new_run: Callable[[Params], None] | None = None) -> None:
        self.lesson = lesson
        self.on_new_run = on_new_run
        self.played: LessonRun | None = None

    def __call__(self, params: Params | None = None, on_record: RecordCallback | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 stop_on_interrupt: bool = False, trace: Trace | None = None,
                 max_samples: int | None = None) -> RunResult:
        self.played = run(self.lesson, on_record, self.on_new_run, progress, stop_on_interrupt,
                          trace, max_samples)
        return self.played.result


def _play(seg: _Segment, step: Step, segment: int,
          on_record: RecordCallback | None) -> Checkpoint:
    """Advance until the step's checkpoint (or the end of the run)."""
    last: StepRecord | None = None
    reached = False
    until = step.until
    while not seg.sim.done:
        last = seg.step()
        if on_record is not None:
            on_record(last)
        if until is not None and until.reached(last):
            reached = True
            break
    if until is None:
        reached = last is not None and not seg.sim.diverged
    index = seg.samples - 1 if last is not None else None
    return Checkpoint(step.number, until.text if until else "end", reached,
                      last.t if last is not None else None, segment, index, last)


def describe_run(run_: LessonRun) -> str:
    """Lines for ``clmpc run LESSON``: where each checkpoint was reached."""
    lines = [f"lesson: {run_.lesson.title} ({len(run_.lesson.steps)} steps, "
             f"{len(run_.segments)} run{'s' if len(run_.segments) != 1 else ''})"]
    for cp in run_.checkpoints:
        where = "—" if cp.t is None else f"t = {cp.t:.2f} s"
        state = "reached" if cp.reached else "NOT reached (the run ended first)"
        lines.append(f"  step {cp.step}: until {cp.until}: {state} at {where}"
                     + (f" (run {cp.segment + 1})" if len(run_.segments) > 1 else ""))
    return "\n".join(lines)


def summary(runner: HeadlessRunner, run_summary: str) -> str:
    """``clmpc run LESSON``'s summary: the checkpoints, then the last run's summary."""
    if runner.played is None:
        return run_summary
    return f"{describe_run(runner.played)}\nlast run: {run_summary}"
