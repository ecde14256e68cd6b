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

import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field

from ..core.closed_loop import RunResult, Simulation
from ..core.params import ParamError, Params
from ..core.records import StepRecord, Trace
from . import presets
from .lesson_schema import (
    LESSON_KEYS,
    MAX_STEPS,
    MAX_TEXT,
    MAX_TITLE,
    STEP_KEYS,
    UNTIL_EVENTS,
    Lesson,
    Step,
    Until,
    parse,
    parse_until,
)
from .locate import builtin_names, locate

__all__ = [
    "LESSON_KEYS", "MAX_STEPS", "MAX_TEXT", "MAX_TITLE", "STEP_KEYS", "UNTIL_EVENTS",
    "Checkpoint", "HeadlessRunner", "Lesson", "LessonRun", "Step", "Until", "builtin_lessons",
    "describe_run", "final_params", "from_toml", "load", "parse", "parse_until", "run",
    "sample_count", "step_note", "summary",
]


# ---------------------------------------------------------------------- loading
def from_toml(text: str, source: str = "lesson") -> Lesson | None:
    """The lesson of a preset document, or None if it has no ``[lesson]`` table."""
    params = presets.from_toml(text, source)   # validates the preset and its lesson table
    table = tomllib.loads(text).get("lesson")
    return None if table is None else parse(table, params, source)


def load(name_or_path: str) -> Lesson | None:
    """The lesson named ``name_or_path`` (built-in, user preset or file), or None if that
    preset has no ``[lesson]`` table.

    Raises
    ------
    ParamError
        If the preset does not exist or is invalid (the same messages as ``presets.load``).
    """
    params = presets.load(name_or_path)
    found = locate(name_or_path)
    if found is None:
        return None
    table = tomllib.loads(found.path.read_text(encoding="utf-8")).get("lesson")
    return None if table is None else parse(table, params, found.source)


def builtin_lessons() -> list[str]:
    """Names of the built-in lessons (``lesson_…``), in file order."""
    return [n for n in builtin_names() if n.startswith("lesson_")]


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
