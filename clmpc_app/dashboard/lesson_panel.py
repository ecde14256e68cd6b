"""The dashboard's Lesson panel: a lesson's steps played on the shared runner.

:class:`LessonPlayer` holds the lesson state of the server (one for every browser, so a
classroom projector and the students' laptops show the same step) and drives the
:class:`~clmpc_app.runner.Runner` through its public commands: it enters a step the way
:func:`clmpc_app.config.lessons.run` does (a rebuild with :meth:`Runner.load` for a step that resets
or sets a value applied on Reset, else :meth:`Runner.set_params` of its live values), watches
the ``records`` topic for the step's checkpoint and pauses the run on that very sample. So
the dashboard shows the samples of the headless run.

- **Next** enters the next step and plays it.
- **Back** returns to the start of the previous step: the run of that step is rebuilt at
  t = 0 and fast-forwarded (as fast as possible, every earlier step of that run applied at
  its checkpoint) to where the step begins, then plays at the speed set before.

:class:`LessonPanel` shows the state in a folder under the transport buttons: the title,
"Step k of n" with what the step waits for, the step's markdown, and Back / Next.
A lesson opens when the dashboard starts on one (``clmpc serve lesson_…``) or when one is
chosen in the Preset dropdown; any other preset closes it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import viser

from ..config import lessons, presets
from ..config.lessons import Lesson, Step
from ..core.params import ParamError, Params
from ..core.records import StepRecord
from ..runner import SPEED_FASTEST, ParamsChanged, Rebuilt, Runner
from . import safe_text

#: Source of the parameter changes a lesson makes (the runner's ``param_changes``).
SOURCE = "lesson"

#: Display order of the Lesson folder when built alone (the dashboard puts it under the
#: transport buttons).
ORDER = -1000.0

_UNTIL = {
    "full_rank": "the history stack reaches full rank",
    "switch_to_mpc": "the switch to MPC",
    "switch_back": "the switch back to adaptive",
    "plant_change": "the plant change",
}
#: Where a step paused, after "paused at" (a noun, so that the line reads as a sentence).
_AT = {
    "full_rank": "full rank of the history stack",
    "switch_to_mpc": "the switch to MPC",
    "switch_back": "the switch back to adaptive",
    "plant_change": "the plant change",
}


@dataclass(frozen=True, slots=True)
class LessonView:
    """What the panel shows, read atomically.

    Attributes
    ----------
    lesson
        The open lesson, or None.
    number
        1-based number of the current step.
    status
        ``playing`` (towards the checkpoint), ``reached`` (paused at it), ``ended`` (the run
        ended or diverged first), ``seeking`` (Back: fast-forward to the step's start) or
        ``closed``.
    t_reached
        Time of the checkpoint sample, s (status ``reached``).
    """

    lesson: Lesson | None
    number: int
    status: str
    t_reached: float | None = None

    @property
    def step(self) -> Step | None:
        return None if self.lesson is None else self.lesson.steps[self.number - 1]

    @property
    def n(self) -> int:
        return 0 if self.lesson is None else len(self.lesson.steps)


def until_text(step: Step) -> str:
    """What a step plays until, in words."""
    if step.until is None:
        return "the end of the run"
    if step.until.kind == "time":
        return f"t = {step.until.t:.2f} s"
    return _UNTIL[step.until.kind]


def progress_text(view: LessonView) -> str:
    """The line under the title, e.g. ``"Step 2 of 5 · plays until the switch to MPC"``."""
    step = view.step
    if step is None:
        return ""
    head = f"**Step {view.number} of {view.n}**"
    if view.status == "reached":
        timed = step.until is None or step.until.kind == "time"
        where = f" (t = {view.t_reached:.2f} s)" if view.t_reached is not None and not \
            timed else ""
        at = until_text(step) if timed or step.until is None else _AT[step.until.kind]
        last = view.number == view.n
        then = "end of the lesson" if last else "press **Next** for the next step"
        return f"{head} · paused at {at}{where}: {then}"
    if view.status == "ended":
        return f"{head} · the run ended before {until_text(step)}; Back replays the step"
    if view.status == "seeking":
        return f"{head} · fast-forward to the start of this step …"
    return f"{head} · plays until {until_text(step)}"


def _samples(params: Params) -> int:
    return int(round(params["sim.duration"] / params["sim.dt"])) + 1


def _segment_start(lesson: Lesson, index: int) -> int:
    """0-based index of the step that began the run step ``index`` plays in."""
    return max(i for i in range(index + 1) if lesson.steps[i].rebuild)


class LessonPlayer:
    """The server's lesson state and its commands to the runner (thread-safe).

    Parameters
    ----------
    runner
        The shared simulation.
    """

    def __init__(self, runner: Runner) -> None:
        self.runner = runner
        self._lock = threading.RLock()
        self._view = LessonView(None, 0, "closed")
        self._target: int | None = None      # seeking: 0-based index of the step to reach
        self._speed: float | None = None     # the speed to restore after seeking
        self._wait_gen = 0                   # records count only from this generation on
        self._gen = runner.snapshot().generation
        self._listeners: list[Callable[[LessonView], None]] = []
        self._unsubscribe = (runner.rebuilds.subscribe(self._on_rebuild),
                             runner.records.subscribe(self._on_record),
                             runner.param_changes.subscribe(self._on_params))

    # ------------------------------------------------------------------ state
    @property
    def view(self) -> LessonView:
        return self._view

    def listen(self, fn: Callable[[LessonView], None]) -> None:
        """Call ``fn(view)`` now and after every change of the lesson state."""
        self._listeners.append(fn)
        fn(self._view)

    def _set(self, view: LessonView) -> None:
        self._view = view
        for fn in tuple(self._listeners):
            fn(view)

    def close(self) -> None:
        """Close the lesson (the run goes on as a plain preset)."""
        with self._lock:
            self._target = None
            self._set(LessonView(None, 0, "closed"))

    def stop(self) -> None:
        """Unsubscribe from the runner."""
        for unsubscribe in self._unsubscribe:
            unsubscribe()

    # ------------------------------------------------------------------ commands
    def open(self, lesson: Lesson) -> None:
        """Start ``lesson`` at step 1 (t = 0), keeping the play state."""
        with self._lock:
            self._target = None
            self._load(lesson, 0)
            self._set(LessonView(lesson, 1, "playing"))

    def next(self) -> bool:
        """Enter the next step and play; False if there is none (or a fast-forward runs)."""
        with self._lock:
            view = self._view
            lesson = view.lesson
            if lesson is None or view.number >= view.n or view.status == "seeking":
                return False
            index = view.number          # 0-based index of the next step
            step = lesson.steps[index]
            if step.rebuild:
                self._load(lesson, index)
            else:
                if step.set:
                    self.runner.set_params(dict(step.set), source=f"{SOURCE} step {step.number}")
                self.runner.note(lessons.step_note(step, view.n))
            self._set(LessonView(lesson, index + 1, "playing"))
            self.runner.play()
            return True

    def back(self) -> bool:
        """Return to the start of the previous step and play it; False at step 1."""
        with self._lock:
            view = self._view
            if view.lesson is None or view.number <= 1:
                return False
            self.goto(view.number - 1)
            return True

    def goto(self, number: int) -> None:
        """Replay from the start of step ``number`` (1-based): rebuild its run at t = 0 and
        fast-forward through the earlier steps of that run."""
        with self._lock:
            lesson = self._view.lesson
            if lesson is None or not 1 <= number <= len(lesson.steps):
                raise ValueError(f"no step {number} in the open lesson")
            index = number - 1
            start = _segment_start(lesson, index)
            self._load(lesson, start)
            if start == index:
                self._target = None
                self._restore_speed()
                self._set(LessonView(lesson, number, "playing"))
            else:
                self._target = index
                if self._speed is None:
                    self._speed = self.runner.snapshot().speed
                self.runner.set_speed(SPEED_FASTEST)
                self._set(LessonView(lesson, start + 1, "seeking"))
            self.runner.play()

    # ------------------------------------------------------------------ internals
    def _load(self, lesson: Lesson, index: int) -> None:
        """Rebuild the run at t = 0 with step ``index``'s parameters."""
        step = lesson.steps[index]
        self._wait_gen = self.runner.snapshot().generation + 1
        self.runner.load(step.params, reason=f"lesson '{lesson.name}' step {step.number}",
                         source=SOURCE)
        self.runner.note(lessons.step_note(step, len(lesson.steps)))

    def _restore_speed(self) -> None:
        if self._speed is not None:
            self.runner.set_speed(self._speed)
            self._speed = None

    def _on_rebuild(self, rebuilt: Rebuilt) -> None:
        """A new run at t = 0. After a Reset at a checkpoint (or after the run ended) the
        step plays again: Play pauses at its checkpoint once more (issue 22, item 4). The
        lesson's own rebuilds set the step they enter right after this."""
        # Called with the runner's lock held: no lock of ours here.
        self._gen = rebuilt.generation
        view = self._view
        if view.lesson is not None and view.status in ("reached", "ended"):
            self._set(LessonView(view.lesson, view.number, "playing"))

    def _on_record(self, rec: StepRecord) -> None:
        if self._gen < self._wait_gen or self._view.status not in ("playing", "seeking"):
            return
        with self._lock:
            view = self._view
            step = view.step
            if step is None or view.status not in ("playing", "seeking"):
                return
            last = rec.step >= _samples(step.params) - 1
            reached = step.until.reached(rec) if step.until is not None else last
            if not reached:
                if last or any(e.kind == "divergence" for e in rec.events):
                    self._end(view)
                return
            if view.status == "seeking":
                self._advance_seek(view)
                return
            self.runner.pause()
            self._set(LessonView(view.lesson, view.number, "reached", rec.t))

    def _end(self, view: LessonView) -> None:
        self._target = None
        self._restore_speed()
        self._set(LessonView(view.lesson, view.number, "ended"))

    def _advance_seek(self, view: LessonView) -> None:
        """A checkpoint on the way to the target step: enter the next step at once."""
        lesson = view.lesson
        assert lesson is not None and self._target is not None
        nxt = lesson.steps[view.number]      # the step after view.number (1-based)
        if nxt.set:
            self.runner.set_params(dict(nxt.set), source=f"{SOURCE} step {nxt.number}")
        self.runner.note(lessons.step_note(nxt, len(lesson.steps)))
        if nxt.number - 1 >= self._target:
            self._target = None
            self._restore_speed()
            self._set(LessonView(lesson, nxt.number, "playing"))
        else:
            self._set(LessonView(lesson, nxt.number, "seeking"))

    def _on_params(self, change: ParamsChanged) -> None:
        """A preset chosen in the dropdown: open it if it is a lesson, else close."""
        if change.source != "preset":
            return
        lesson = lesson_named(str(change.params["name"]))
        if lesson is not None:
            self.open(lesson)
        elif self._view.lesson is not None:
            self.close()


def lesson_named(name: str) -> Lesson | None:
    """The built-in or saved user lesson ``name`` (never a path), or None."""
    if name not in presets.builtin_names() + presets.user_names():
        return None
    try:
        return lessons.load(name)
    except (ParamError, OSError):
        return None


class LessonPanel:
    """The Lesson folder under the transport buttons (hidden while no lesson is open).

    Parameters
    ----------
    gui
        The side panel's GUI API.
    player
        The lesson state it shows and commands.
    """

    def __init__(self, gui: viser.GuiApi, player: LessonPlayer, order: float = ORDER) -> None:
        self.player = player
        self.folder = gui.add_folder("Lesson", order=order, visible=False)
        with self.folder:
            self.title = gui.add_markdown("")
            self.progress = gui.add_markdown("")
            self.text = gui.add_markdown("")
            self.back = gui.add_button("Back", icon=viser.Icon.PLAYER_TRACK_PREV,
                                       hint="Replay the previous step from its start.")
            self.next = gui.add_button("Next", icon=viser.Icon.PLAYER_TRACK_NEXT,
                                       hint="Go on to the next step (every browser follows).")
        self._shown: dict[str, Any] = {}
        self.back.on_click(lambda _e: player.back())
        self.next.on_click(lambda _e: player.next())
        player.listen(self._show)

    def _show(self, view: LessonView) -> None:
        shown = self._shown

        def put(key: str, handle: Any, attr: str, value: Any) -> None:
            if shown.get(key) != value:
                shown[key] = value
                setattr(handle, attr, value)

        lesson, step = view.lesson, view.step
        put("visible", self.folder, "visible", lesson is not None)
        if lesson is None or step is None:
            return
        title = f"### {safe_text.plain(lesson.title)}"
        put("title", self.title, "content",
            f"{title}\n\n{safe_text.markdown(lesson.summary)}" if view.number == 1 else title)
        put("progress", self.progress, "content", progress_text(view))
        put("text", self.text, "content", step_markdown(step))
        put("back", self.back, "disabled", view.number <= 1)
        put("next", self.next, "disabled", view.number >= view.n or view.status == "seeking")


def step_markdown(step: Step) -> str:
    """A step's markdown for the panel: its headings one level down, under the title; no
    raw HTML and no unsafe link (:func:`~clmpc_app.dashboard.safe_text.markdown`)."""
    return safe_text.markdown("\n".join("#" + line if line.startswith("#") else line
                                        for line in step.text.strip("\n").splitlines()))


def open_lesson_if_named(player: LessonPlayer, params: Params) -> None:
    """Open the lesson the dashboard starts with, if its preset is a listed lesson."""
    lesson = lesson_named(str(params["name"]))
    if lesson is not None:
        player.open(lesson)
