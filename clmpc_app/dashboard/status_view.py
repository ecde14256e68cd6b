"""The top of the side panel: status line, mode badge, info line and learning summary
(docs/contracts.md, "Dashboard"), and the pure functions that write their texts.
"""

from __future__ import annotations

import html
import math
import time
from collections.abc import Callable
from typing import Any

import viser

from ..core.records import MODE_NAMES
from ..runner import SEEK_KINDS, Runner, Snapshot
from .glossary import GLOSSARY_FOLDER, glossary_markdown
from .session import Session
from .summary import LearningSummary

#: Seconds between refreshes of the info and learning lines while the run plays.
SLOW_TEXT_S = 0.5
#: What "Run to next event" stops at, in words (the runner's ``SEEK_KINDS``).
SEEK_WORDS = {"switch_to_mpc": "switch to MPC", "switch_back": "switch back to adaptive",
              "full_rank": "full rank of the history stack"}
#: The info line while no browser is connected yet (``clmpc serve``).
WAITING = "waiting for a browser: the run starts when the first browser connects"
_MODE_COLORS = {0: "#1c7ed6", 1: "#e8590c"}


def speed_label(speed: float) -> str:
    """``"1×"``, ``"0.25×"`` or ``"max"``."""
    return "max" if math.isinf(speed) else f"{speed:g}×"


def mode_name(mode: int) -> str:
    """``"adaptive"`` or ``"MPC"``."""
    return MODE_NAMES.get(mode, str(mode))


def status_text(snap: Snapshot) -> str:
    """The status line (docs/contracts.md, "Dashboard"), e.g. ``"t = 27.74 s · MPC"``.

    The time is the next sample's, and at the end of a run its last sample's: a 60 s run
    ends at ``t = 60.00 s``.
    """
    return f"t = {shown_time(snap):.2f} s · {mode_name(snap.mode)}"


def shown_time(snap: Snapshot) -> float:
    """The simulated time the status shows, s: never past the run's last sample."""
    return min(snap.t, max(snap.n_samples - 1, 0) * snap.dt)


def mode_badge(mode: int) -> str:
    """HTML of the colored mode indicator."""
    color = _MODE_COLORS.get(mode, "#495057")
    name = html.escape(mode_name(mode))
    return (f'<div style="padding:2px 0 4px 0"><span style="background:{color};color:white;'
            f'border-radius:4px;padding:2px 8px;font-weight:600">● {name}</span></div>')


def info_text(snap: Snapshot, waiting: bool = False, plant: str = "") -> str:
    """Play state, speed, the values waiting for Reset and what Reset does to W*.

    Parameters
    ----------
    waiting
        No browser has connected yet (``clmpc serve`` starts the run on the first one).
    plant
        What the next Reset does to a changed W*, e.g. ``"Reset restores W*"`` ("" if W* is
        the preset's).
    """
    if waiting:
        line = WAITING
    elif snap.seeking:
        line = "seeking the next event… (" + ", ".join(SEEK_WORDS[k] for k in SEEK_KINDS) + ")"
    else:
        state = "playing" if snap.playing else ("finished" if snap.finished else "paused")
        line = f"{state} at {speed_label(snap.speed)}"
        if snap.playing:
            line += f" (measured {snap.measured_speed:.2f}× real time)"
        if snap.finished and not snap.playing:
            line += " · end of the run: Play restarts at t = 0"
    if snap.pending:
        line += " · on Reset: " + ", ".join(snap.pending)
    if plant:
        line += f" · {plant}"
    return line


class StatusView:
    """Status line, mode badge, info line and learning summary: where the run stands.

    Parameters
    ----------
    gui
        Where the four lines are added (the current container).
    runner
        The run shown; the learning summary subscribes to its records, rebuilds and
        parameter changes until :meth:`close`.
    session
        Says whether W* is changed and what Reset does to it (the info line).
    snap
        The run's state when the panel is built (the first texts).
    """

    def __init__(self, gui: viser.GuiApi, runner: Runner, session: Session,
                 snap: Snapshot) -> None:
        self.runner = runner
        self.session = session
        self.status = gui.add_markdown(status_text(snap))
        self.mode = gui.add_html(mode_badge(snap.mode))
        self.info = gui.add_markdown(info_text(snap))
        self.summary = LearningSummary(runner.params)
        self.learning = gui.add_markdown(self.summary.text())
        with gui.add_folder(GLOSSARY_FOLDER, expand_by_default=False):
            self.glossary = gui.add_markdown(glossary_markdown())
        self._waiting = False
        self._shown: dict[str, Any] = {"status": status_text(snap), "mode": snap.mode,
                                       "info": info_text(snap), "playing": snap.playing,
                                       "learning": self.learning.content}
        self._unsubscribe: tuple[Callable[[], None], ...] = (
            runner.records.subscribe(self.summary.push),
            runner.rebuilds.subscribe(lambda rebuilt: self.summary.clear(rebuilt.params)),
            runner.param_changes.subscribe(lambda change: self.summary.set_thresholds(
                change.params)),
        )

    def close(self) -> None:
        """Stop following the run (the dashboard is stopping)."""
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self._unsubscribe = ()

    def set_waiting(self, flag: bool) -> None:
        """Say in the info line that the run waits for the first browser (``clmpc serve``)."""
        self._waiting = bool(flag)
        info = info_text(self.runner.snapshot(), self._waiting, self.plant_note())
        self.info.content = self._shown["info"] = info

    def plant_note(self) -> str:
        """What the next Reset does to a changed W* ("" if W* is the preset's)."""
        if not self.session.plant_changed():
            return ""
        return ("Reset keeps the plant change" if self.session.keep_plant_change
                else "Reset restores W*")

    def update(self, snap: Snapshot) -> None:
        """Refresh the status line, mode badge, info line and learning summary (UI thread)."""
        shown = self._shown
        text = status_text(snap)
        if text != shown["status"]:
            self.status.content = shown["status"] = text
        mode_changed = snap.mode != shown["mode"]
        if mode_changed:
            shown["mode"] = snap.mode
            self.mode.content = mode_badge(snap.mode)
        # While playing, the info and summary lines (their numbers change every sample)
        # refresh at most every SLOW_TEXT_S: every browser re-renders a markdown update.
        now = time.monotonic()
        # A switch refreshes them with the badge: the summary's "switches" line must not
        # lag the badge that says MPC (issue 22, item 15).
        due = not snap.playing or snap.playing != shown["playing"] or mode_changed or \
            now - shown.get("text_at", -math.inf) >= SLOW_TEXT_S
        shown["playing"] = snap.playing
        if due:
            shown["text_at"] = now
            info = info_text(snap, self._waiting, self.plant_note())
            if info != shown["info"]:
                self.info.content = shown["info"] = info
            learning = self.summary.text()
            if learning != shown["learning"]:
                self.learning.content = shown["learning"] = learning
