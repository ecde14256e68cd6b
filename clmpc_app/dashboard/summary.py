"""The learning summary of the side panel: what the history stack, the weights and the switch
test say about the run so far, as numbers a user can check (issue 12).

:class:`LearningSummary` is fed every :class:`~clmpc_app.core.records.StepRecord` on the
runner's thread (:meth:`LearningSummary.push`, O(1): it keeps the latest record and looks at
the record's events) and read on the UI thread (:meth:`LearningSummary.text`, markdown). It
knows nothing of viser, so it is tested on its own.

What it shows, in the paper's terms:

- full rank of the history stack Z (the ``full_rank`` event's time), else ``rank r/m``;
- ‖W − W*‖ now, and at the last switch to MPC (the learning the switch test accepted);
- σ_min(Z) of the stack (eq. 8's excitation);
- the switch residual against ε_tol (eq. 11), and in MPC against ε_back;
- the switch times of this run (to MPC / back to adaptive).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..core.records import MODE_MPC, StepRecord

#: Switches listed in the summary (the earlier ones are counted).
MAX_SWITCHES = 6


@dataclass(frozen=True, slots=True)
class Switch:
    """One switch of the run.

    Attributes
    ----------
    t
        Simulation time, s.
    to_mpc
        True for a switch to MPC, False for a switch back to adaptive control.
    w_err
        ‖W − W*‖ at that sample (native weight units).
    """

    t: float
    to_mpc: bool
    w_err: float


@dataclass(frozen=True, slots=True)
class LearningState:
    """What the summary knows, read atomically (:meth:`LearningSummary.state`).

    Attributes
    ----------
    t
        Time of the latest sample, s (None before the first).
    rank, m
        Rank of the history stack and its full rank (number of basis functions).
    full_rank_t
        Time of the ``full_rank`` event, s, or None.
    w_err
        ‖W − W*‖ at the latest sample, or None.
    sigma_min
        σ_min of the stack at the latest sample, or None.
    residual
        RMS switch residual at the latest sample, rad/s² (NaN while its window fills).
    mode
        Supervisor mode of the latest sample.
    switches
        The last :data:`MAX_SWITCHES` switches, oldest first.
    earlier
        Switches before those.
    """

    t: float | None
    rank: int
    m: int
    full_rank_t: float | None
    w_err: float | None
    sigma_min: float | None
    residual: float
    mode: int
    switches: tuple[Switch, ...]
    earlier: int

    @property
    def last_to_mpc(self) -> Switch | None:
        """The latest switch to MPC among :attr:`switches`, or None."""
        return next((s for s in reversed(self.switches) if s.to_mpc), None)


def w_error(rec: StepRecord) -> float:
    """‖W − W*‖ of a record (native weight units)."""
    return math.dist(rec.W, rec.W_true)


class LearningSummary:
    """The run's learning state, kept from the records of one run.

    Parameters
    ----------
    params
        Parameters of the run (thresholds ε_tol, ε_back; whether the switch is on).
    """

    def __init__(self, params: Mapping[str, Any]) -> None:
        self._lock = threading.Lock()
        self._switches: deque[Switch] = deque(maxlen=MAX_SWITCHES)
        self.clear(params)

    # ------------------------------------------------------------------ feeding
    def clear(self, params: Mapping[str, Any] | None = None) -> None:
        """Forget the run (a new run starts: Reset, preset load); optionally new thresholds."""
        with self._lock:
            self._latest: StepRecord | None = None
            self._full_rank_t: float | None = None
            self._switches.clear()
            self._count = 0
            if params is not None:
                self._set_thresholds(params)

    def set_thresholds(self, params: Mapping[str, Any]) -> None:
        """Take ε_tol, ε_back and the switch settings of ``params`` (a live change)."""
        with self._lock:
            self._set_thresholds(params)

    def _set_thresholds(self, params: Mapping[str, Any]) -> None:
        self._eps_tol = float(params["switch.eps_tol"])
        self._eps_back = float(params["switch.eps_back"])
        self._back_on = bool(params["switch.switch_back"])
        self._controller = str(params["controller"])
        self._switch_on = bool(params["switch.enabled"]) and self._controller == "clmpc"

    def push(self, rec: StepRecord) -> None:
        """Take the next record of the run (runner thread; O(1))."""
        with self._lock:
            self._latest = rec
            for event in rec.events:
                if event.kind == "full_rank" and self._full_rank_t is None:
                    self._full_rank_t = event.t
                elif event.kind in ("switch_to_mpc", "switch_back"):
                    self._switches.append(Switch(event.t, event.kind == "switch_to_mpc",
                                                 w_error(rec)))
                    self._count += 1

    # ------------------------------------------------------------------ reading
    def state(self) -> LearningState:
        """The summary's numbers now."""
        with self._lock:
            rec = self._latest
            switches = tuple(self._switches)
            earlier = self._count - len(switches)
            if rec is None:
                return LearningState(None, 0, 0, self._full_rank_t, None, None, math.nan, 0,
                                     switches, earlier)
            return LearningState(rec.t, int(rec.rank), len(rec.W), self._full_rank_t,
                                 w_error(rec), float(rec.sigma_min), float(rec.residual),
                                 int(rec.mode), switches, earlier)

    def text(self) -> str:
        """The summary as markdown, a few short lines (UI thread)."""
        s = self.state()
        with self._lock:
            eps_tol, eps_back, back_on = self._eps_tol, self._eps_back, self._back_on
            switch_on, controller = self._switch_on, self._controller
        if s.t is None:
            return "**Learning:** no samples yet in this run"
        if s.full_rank_t is not None:
            stack = f"full rank at {s.full_rank_t:.2f} s"
            if s.rank < s.m:
                stack += f" (rank now {s.rank}/{s.m})"
        else:
            stack = f"rank {s.rank}/{s.m}, not yet full"
        lines = [f"**Learning:** {stack} · σ\\_min(Z) {s.sigma_min:.3g}"]
        w_line = f"‖W − W\\*‖ {s.w_err:.2f} now"
        last = s.last_to_mpc
        if last is not None:
            w_line = (f"‖W − W\\*‖ {last.w_err:.2f} at the switch ({last.t:.2f} s) → "
                      f"{s.w_err:.2f} now")
        lines.append(w_line)
        if not switch_on:
            lines.append(f"no switch to MPC (controller {controller})" if controller != "clmpc"
                         else "switch to MPC disabled")
        else:
            lines.append(residual_text(s.residual, eps_tol, eps_back,
                                       s.mode == MODE_MPC and back_on))
            lines.append(switches_text(s.switches, s.earlier))
        return "  \n".join(lines)


def _compare(a: float, b: float) -> str:
    return "<" if a < b else ("=" if a == b else ">")


def residual_text(residual: float, eps_tol: float, eps_back: float, in_mpc: bool) -> str:
    """``"residual 0.021 < ε_tol 0.030 rad/s²"``; in MPC also against ε_back."""
    if not math.isfinite(residual):
        return f"residual — (its window is filling) · ε\\_tol {eps_tol:.3f} rad/s²"
    text = f"residual {residual:.3f} {_compare(residual, eps_tol)} ε\\_tol {eps_tol:.3f}"
    if in_mpc:
        text += f" · {_compare(residual, eps_back)} ε\\_back {eps_back:.3g}"
    return text + " rad/s²"


def switches_text(switches: tuple[Switch, ...], earlier: int) -> str:
    """``"switches: to MPC 22.78 s · back 44.29 s"``, or that there was none yet."""
    if not switches:
        return "switches: none yet"
    parts = [f"{'to MPC' if s.to_mpc else 'back'} {s.t:.2f} s" for s in switches]
    head = f"switches ({earlier} earlier): " if earlier else "switches: "
    return head + " · ".join(parts)
