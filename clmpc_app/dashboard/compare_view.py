"""The Compare folder: a checkbox per other controller and the live comparison table.

Checking a controller asks the :class:`~clmpc_app.runner.Runner` to run it in lockstep with
the main run on the same plant, command, x(0) and noise (a restart at t = 0). The table is the
one of ``clmpc run --compare`` (:mod:`clmpc_app.analysis.compare`), kept online: per
controller, since
the split time t_split (the main run's first switch to MPC; the whole run until then), the
RMS of φ − r, the share of time within 2°, the largest roll-rate excess over p_max and input
excess over [δ_min, δ_max], and ‖W − W*‖ now.
"""

from __future__ import annotations

import html
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import viser

from ..analysis.compare import applies_to
from ..core.params import CONTROLLERS, GROUPS, SPECS, ParamError, Params
from ..core.records import StepRecord
from ..runner import Runner
from .plots import COMPARE_COLORS, MAIN_COLOR


@dataclass(slots=True)
class _Row:
    """Running sums of one controller's run since the split (or since t = 0)."""

    n: int = 0
    sq: float = 0.0
    within: int = 0
    p_excess: float = 0.0
    d_excess: float = 0.0
    w_err: float = math.nan
    diverged: bool = False

    def push(self, rec: StepRecord, p_max: float, d_min: float, d_max: float) -> None:
        err = rec.phi - rec.r
        self.n += 1
        self.sq += err * err
        self.within += abs(err) <= 2.0
        self.p_excess = max(self.p_excess, abs(rec.p) - p_max)
        self.d_excess = max(self.d_excess, rec.delta_cmd - d_max, d_min - rec.delta_cmd)
        self.w_err = math.dist(rec.W, rec.W_true)
        if any(e.kind == "divergence" for e in rec.events):
            self.diverged = True


class CompareTable:
    """The live comparison: fed on the runner thread, read on the UI thread.

    Parameters
    ----------
    main
        The main run's controller.
    limits
        (p_max deg/s, δ_min, δ_max deg/s²) the excesses are measured against.
    """

    def __init__(self, main: str, limits: tuple[float, float, float]) -> None:
        self._lock = threading.Lock()
        self.reset(main, (), limits)

    def reset(self, main: str, compared: tuple[str, ...],
              limits: tuple[float, float, float]) -> None:
        """A new run (Reset, preset load, a new comparison)."""
        with self._lock:
            self.main, self.compared, self.limits = main, compared, limits
            self.t_split: float | None = None
            self._rows: dict[str, _Row] = {c: _Row() for c in (main, *compared)}
            self.version = 0

    def push(self, controller: str, rec: StepRecord) -> None:
        """One sample of ``controller``'s run (the main run's first, then the compared)."""
        with self._lock:
            if controller == self.main and self.t_split is None and any(
                    e.kind == "switch_to_mpc" for e in rec.events):
                self.t_split = rec.t   # the split: every row starts again from here
                self._rows = {c: _Row() for c in self._rows}
            row = self._rows.get(controller)
            if row is None:
                return
            p_max, d_min, d_max = self.limits
            row.push(rec, p_max, d_min, d_max)
            self.version += 1

    def rows(self) -> list[tuple[str, dict[str, float | None]]]:
        """(controller, values) per run: ``rms``, ``within``, ``p_excess``, ``d_excess``,
        ``w_err``, ``diverged``."""
        with self._lock:
            out = []
            for ctrl, r in self._rows.items():
                out.append((ctrl, {
                    "rms": math.sqrt(r.sq / r.n) if r.n else None,
                    "within": r.within / r.n if r.n else None,
                    "p_excess": max(r.p_excess, 0.0) if r.n else None,
                    "d_excess": max(r.d_excess, 0.0) if r.n else None,
                    "w_err": r.w_err if r.n else None, "diverged": float(r.diverged)}))
            return out

    def html(self) -> str:
        """The table as HTML (the main run first, in its colour; narrow enough for the side
        panel, with the units in a note under it)."""
        since = (f"since t_split = {self.t_split:.2f} s (first switch to MPC)"
                 if self.t_split is not None else "since t = 0 (no switch to MPC yet)")
        cell = "text-align:right;padding:0 3px;white-space:nowrap"
        head = "".join(f"<th style='{cell}'>{h}</th>" for h in (
            "RMS φ−r", "≤ 2°", "p exc.", "δ exc.", "‖W−W*‖"))
        body = []
        for ctrl, v in self.rows():
            color = MAIN_COLOR if ctrl == self.main else COMPARE_COLORS.get(ctrl, "#000")
            name = html.escape(ctrl) + ("*" if ctrl == self.main else "")
            if v["diverged"]:
                name += " ✗"
            cells = (_f(v["rms"]), _pct(v["within"]), _f(v["p_excess"], 1),
                     _f(v["d_excess"], 0), _f(v["w_err"], 3))
            body.append(f"<tr><td style='color:{color};font-weight:600'>{name}</td>" + "".join(
                f"<td style='{cell}'>{c}</td>" for c in cells) + "</tr>")
        note = ("* main run · ✗ diverged (stopped) · RMS of φ − r in deg, share of samples "
                "within 2°, largest excess of |p| over p_max in deg/s and of δ_cmd over "
                "[δ_min, δ_max] in deg/s², ‖W − W*‖ now")
        return (f"<div style='font-size:0.8em'><div>{html.escape(since)}</div>"
                f"<table style='border-collapse:collapse;width:100%'><tr><th></th>{head}</tr>"
                + "".join(body) + "</table>"
                f"<div style='color:#868e96;font-size:0.9em'>{html.escape(note)}</div></div>")


def scope_text() -> str:
    """Which parameters mean something for which controllers, from the spec and
    :func:`clmpc_app.analysis.compare.applies_to` (markdown, for the Compare folder)."""
    lines = []
    for group in GROUPS:
        specs = [s for s in SPECS if s.group == group and s.kind != "text"]
        owners = {s.key: tuple(c for c in CONTROLLERS if applies_to(s.key, c)) for s in specs}
        partial = [s for s in specs if owners[s.key] != CONTROLLERS]
        if not partial:
            continue
        if len(partial) == len(specs) and len({owners[s.key] for s in specs}) == 1:
            lines.append(f"{group}: {', '.join(owners[specs[0].key])} only")
            continue
        by: dict[tuple[str, ...], list[str]] = {}
        for spec in partial:
            by.setdefault(owners[spec.key], []).append(spec.symbol)
        lines.extend(f"{', '.join(syms)} ({group}): {', '.join(who)} only"
                     for who, syms in by.items())
    return ("Parameters that mean something for some controllers only — " + "; ".join(lines)
            + ". Everything else reaches every run.")


def _f(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100.0 * x:.0f} %"


class ComparePanel:
    """The Compare folder in the current GUI container.

    Parameters
    ----------
    gui
        Where to add it.
    runner
        Runs the comparison.
    message
        Shows a refusal (kind, text, client).
    """

    def __init__(self, gui: viser.GuiApi, runner: Runner,
                 message: Callable[[str, str, viser.ClientHandle | None], None]) -> None:
        self.runner = runner
        self._message = message
        params = runner.params
        self.table = CompareTable(params["controller"], table_limits(params))
        with gui.add_folder("Compare", expand_by_default=False):
            self.intro = gui.add_markdown(
                "Run other controllers in lockstep with this one (same plant, command, x(0) "
                "and noise). Checking one restarts at t = 0.")
            self.boxes: dict[str, viser.GuiCheckboxHandle] = {}
            for ctrl in CONTROLLERS:
                box = gui.add_checkbox(ctrl, initial_value=False,
                                       hint=f"Compare with {ctrl}, drawn in its colour in the "
                                            "plots, as a ghost aircraft and in the table.")
                box.on_update(lambda e, c=ctrl: self._toggled(e, c))
                self.boxes[ctrl] = box
            self.view = gui.add_html("")
            self.scope = gui.add_markdown(scope_text())
        self._shown = ""
        self._version = -1
        self.sync(params["controller"], ())

    def _toggled(self, event: viser.GuiEvent, ctrl: str) -> None:
        if event.client is None:
            return
        wanted = [c for c, b in self.boxes.items() if b.value and not b.disabled]
        try:
            self.runner.set_compared(wanted)
        except ParamError as exc:
            self._message("refused", f"refused: {exc}", event.client)
            self.sync(self.runner.params["controller"], self.runner.compared)

    def sync(self, main: str, compared: tuple[str, ...]) -> None:
        """Show ``compared`` as checked and the main controller as not selectable."""
        for ctrl, box in self.boxes.items():
            box.disabled = ctrl == main
            box.label = f"{ctrl} (main run)" if ctrl == main else ctrl
            box.value = ctrl in compared

    def new_run(self, main: str, compared: tuple[str, ...], params: Params) -> None:
        """A rebuild: empty table for the runs now in effect."""
        self.table.reset(main, compared, table_limits(params))
        self.sync(main, compared)
        self._version = -1

    def update(self) -> None:
        """Refresh the table (UI thread)."""
        if self.table.version == self._version:
            return
        self._version = self.table.version
        text = self.table.html() if self.table.compared else ""
        if text != self._shown:
            self.view.content = self._shown = text


def table_limits(params: Params) -> tuple[float, float, float]:
    """(p_max, δ_min, δ_max) of ``params``: what the table's excesses are measured against."""
    return (params["limits.p_max"], params["limits.delta_min"], params["limits.delta_max"])
