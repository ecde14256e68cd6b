"""The charts' view controls: live window or whole run, and the time slider that scrubs back
through the run while paused.

Moving the slider pauses the run and shows the chosen time in the charts, the 3D view and the
line under the slider; Play (or "Now") returns to the newest sample. The slider's marks are the
run's switches, full rank and plant changes.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np
import viser
from viser import _messages

from ..core.records import MODE_NAMES
from .history import COL, Mark, RunHistory
from .plots import View

VIEWS = ("Last 20 s", "Whole run")


def view_label(span: float | None) -> str:
    """The View buttons' label, naming the view shown (viser's button group marks none)."""
    return "View: whole" if span is None else f"View: {span:g} s"
_MARK_LABELS = {"switch_to_mpc": "MPC", "switch_back": "back", "full_rank": "rank",
                "plant_change": "W*"}


def view_text(row: np.ndarray | None, t_view: float | None, t_now: float) -> str:
    """The line under the slider: what the charts show at the viewed time."""
    if row is None:
        return ""
    t = float(row[COL["t"]])
    mode = MODE_NAMES.get(int(row[COL["mpc"]]), "?")
    head = (f"**t = {t:.2f} s** (viewing; the run is at {t_now:.2f} s: Play or Now returns)"
            if t_view is not None else f"t = {t:.2f} s (live)")
    return (f"{head} · {mode} · φ {row[COL['phi']]:.1f}° · p {row[COL['p']]:.1f}°/s · "
            f"δ {row[COL['delta']]:.0f}°/s² · ‖W − W*‖ {row[COL['w_err']]:.3f}")


def set_slider_marks(slider: viser.GuiSliderHandle,
                     marks: tuple[tuple[float, str | None], ...] | None) -> None:
    """Show ``marks`` ((value, label) pairs; None: viser's min and max labels) under
    ``slider``, in every browser.

    viser 1.1.1 takes a slider's marks only as a constructor argument: its handle has no
    ``marks`` property (assigning one sets a plain attribute and sends nothing). The marks
    are the private ``_marks`` prop of the slider, which viser's own prop machinery sends
    as an update like any other prop; this is the one place the dashboard sets it
    (docs/dashboard-polish.md).
    """
    value = None if not marks else tuple(
        _messages.GuiSliderMark(value=float(v), label=label) for v, label in marks)
    slider._marks = value  # viser has no public setter (see the docstring)


def mark_labels(marks: tuple[Mark, ...],
                t_max: float) -> tuple[tuple[float, str | None], ...]:
    """The time slider's marks: 0 and the end of the run, then the run's last 12 switches,
    full rank and plant changes (a label within 2 % of the range of the previous one is
    left out, so that labels do not overlap; the tick of an event stays)."""
    out: list[tuple[float, str | None]] = [(0.0, "0"), (round(t_max, 2), f"{t_max:g}")]
    gap = 0.02 * max(t_max, 1e-9)
    for m in marks[-12:]:
        t = round(m.t, 2)
        label = _MARK_LABELS.get(m.kind, m.kind)
        crowded = any(abs(t - other) < gap and text for other, text in out)
        out.append((t, None if crowded else label))
    return tuple(sorted(out, key=lambda mark: mark[0]))


class Timeline:
    """View selector, time slider and "Now" button in the current GUI container.

    Parameters
    ----------
    gui
        Where to add the widgets.
    history
        The run shown.
    pause
        Called when a user moves the slider (the run pauses while scrubbing).
    duration
        Length of the run, s (the slider's range).
    """

    def __init__(self, gui: viser.GuiApi, history: RunHistory, pause: Callable[[], None],
                 duration: float, *, order: float = 110.0) -> None:
        self.history = history
        self._pause = pause
        self._lock = threading.Lock()
        self._span: float | None = 20.0
        self._window = 20.0
        self._t_view: float | None = None
        self._marks: tuple[Mark, ...] = ()
        self._calls = 0
        self.live_every = 5
        self.mode = gui.add_button_group(view_label(self._span), VIEWS, order=order,
                                         hint="Last 20 s follows the run; Whole run shows it "
                                              "all, decimated to the chart's width.")
        self.slider = gui.add_slider("Time [s]", min=0.0, max=max(duration, 0.01), step=0.01,
                                     initial_value=0.0, order=order + 0.1,
                                     hint="Drag to look back: the run pauses and the charts, "
                                          "3D view and the line below show that moment.")
        self.now = gui.add_button("Now", order=order + 0.2,
                                  hint="Back to the newest sample (the live view).")
        self.line = gui.add_markdown("", order=order + 0.3)
        self._shown = ""
        self.mode.on_click(lambda e: self.set_span(None if e.target.value == VIEWS[1]
                                                   else 20.0))
        self.now.on_click(lambda e: self.follow())

        @self.slider.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None:
                self.scrub(float(self.slider.value))

    # ------------------------------------------------------------------ commands
    def set_span(self, span: float | None) -> None:
        """Show the last ``span`` seconds, or the whole run (None)."""
        with self._lock:
            self._span = span
            if span is not None:
                self._window = span
        self._show_span()

    def _show_span(self) -> None:
        label = view_label(self._span)
        if self.mode.label != label:
            self.mode.label = label

    def toggle_span(self) -> float | None:
        """Whole run, or back to the live window (the W command); returns the new span."""
        with self._lock:
            self._span = None if self._span is not None else self._window
            span = self._span
        self._show_span()
        return span

    def scrub(self, t: float) -> None:
        """Pause and show time ``t`` (s; clipped to the samples so far)."""
        self._pause()
        with self._lock:
            self._t_view = min(max(0.0, t), self.history.t_last)

    def follow(self) -> None:
        """Show the newest sample again."""
        with self._lock:
            self._t_view = None

    @property
    def view(self) -> View:
        with self._lock:
            return View(self._span, self._t_view)

    def new_run(self, duration: float) -> None:
        """A new run (UI thread): back to live, slider range and marks reset."""
        self.follow()
        self.slider.max = max(duration, 0.01)
        self.slider.value = 0.0
        self._marks = ()
        set_slider_marks(self.slider, None)

    # ------------------------------------------------------------------ UI thread
    def update(self, playing: bool) -> View:
        """Follow the run while it plays; refresh slider, marks and the line. Returns the view.

        While the run plays live, the slider and the line follow at ``live_every``-th calls
        only (the status line already shows the time), which saves two messages per chart
        update to every browser.
        """
        if playing and self._t_view is not None:
            self.follow()
        view = self.view
        self._calls += 1
        if playing and view.t_end is None and self._calls % self.live_every:
            return view
        t_now = self.history.t_last
        shown = t_now if view.t_end is None else view.t_end
        if view.t_end is None and not math.isclose(self.slider.value, shown, abs_tol=5e-3):
            self.slider.value = round(min(shown, self.slider.max), 2)
        marks = tuple(self.history.marks_until())
        if marks != self._marks:
            self._marks = marks
            set_slider_marks(self.slider, mark_labels(marks, self.slider.max))
        text = view_text(self.history.row_at(shown), view.t_end, t_now)
        if text != self._shown:
            self.line.content = self._shown = text
        return view
