"""Live uPlot charts over a sliding, decimated window of the run.

:class:`Trace` subscribes to the runner and keeps one row every ``window / points`` seconds of
simulated time (plus every sample where the mode changes, so that switches stay sharp), so
the data sent per update is bounded however long the run lasts. :class:`Charts` turns the
window into the five charts; the MPC phases are shaded in every chart, so each switch shows
as the edge of a shaded band.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import viser
import viser.uplot as up

from ..core.params import Params
from ..core.records import MODE_MPC, StepRecord

#: Row layout of :class:`Trace`.
FIELDS: tuple[str, ...] = (
    "t", "phi", "phi_rm", "r", "p", "p_rm", "p_max", "delta", "delta_cmd", "delta_min",
    "delta_max", *(f"W{i}" for i in range(6)), *(f"Wt{i}" for i in range(6)), "mpc", "rank",
    "sigma_min", "residual", "eps_tol", "eps_back",
)
_COL = {name: i for i, name in enumerate(FIELDS)}

_W_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2")
_MPC_FILL = "rgba(255, 140, 0, 0.16)"
_SUB = "₀₁₂₃₄₅"


class Trace:
    """A thread-safe, decimated sliding window of step records.

    The newest record always ends the window, so the charts reach the current time.

    Parameters
    ----------
    window_s
        Length of the window in simulated seconds.
    points
        Rows kept per window (decimation: one row every ``window_s / points`` s).
    """

    def __init__(self, window_s: float = 20.0, points: int = 250) -> None:
        self.window_s = window_s
        self.spacing = window_s / points
        self._rows: deque[tuple[float, ...]] = deque(maxlen=points + 64)
        self._lock = threading.Lock()
        self._last_t = -math.inf
        self._last_mode = -1
        self._eps = (0.03, 0.5)
        self._head: tuple[float, ...] | None = None
        self.version = 0
        self.latest: StepRecord | None = None

    def __len__(self) -> int:
        """Rows kept (bounded by ``points + 64``)."""
        with self._lock:
            return len(self._rows)

    def set_thresholds(self, params: Params) -> None:
        """Keep ε_tol and ε_back for the rows to come."""
        self._eps = (params["switch.eps_tol"], params["switch.eps_back"])

    def clear(self, params: Params | None = None) -> None:
        """Forget every row; with ``params``, show the initial state at t = 0 until the first
        record arrives (the charts never get empty data, which uPlot cannot recover from)."""
        with self._lock:
            self._rows.clear()
            self._last_t = -math.inf
            self._last_mode = -1
            self._head = None if params is None else self._initial_row(params)
            self.latest = None
            self.version += 1

    def _initial_row(self, v: Params) -> tuple[float, ...]:
        phi0, p0 = v["sim.x0"]
        return (0.0, phi0, phi0, 0.0, p0, p0, v["limits.p_max"], 0.0, 0.0,
                v["limits.delta_min"], v["limits.delta_max"], *v["adaptive.w0"], *v["plant.W"],
                0.0, 0.0, 0.0, 0.0, *self._eps)

    def push(self, rec: StepRecord) -> None:
        """Runner subscriber: keep ``rec`` as the latest and, when due, as a row."""
        self.latest = rec
        resid = rec.residual if math.isfinite(rec.residual) else 0.0
        row = (rec.t, rec.phi, rec.phi_rm, rec.r, rec.p, rec.p_rm, rec.p_max, rec.delta,
               rec.delta_cmd, rec.delta_min, rec.delta_max, *rec.W,
               *rec.W_true, float(rec.mode == MODE_MPC), float(rec.rank),
               rec.sigma_min, resid, *self._eps)
        keep = rec.t - self._last_t >= self.spacing - 1e-9 or rec.mode != self._last_mode
        with self._lock:
            self._head = row
            if keep:
                self._rows.append(row)
                self._last_t = rec.t
                self._last_mode = rec.mode
            self.version += 1

    def window(self) -> np.ndarray:
        """Rows of the last ``window_s`` seconds, shape (n, len(FIELDS))."""
        with self._lock:
            rows = list(self._rows)
            head = self._head
        if head is not None and (not rows or head[0] > rows[-1][0]):
            rows.append(head)
        if not rows:
            return np.zeros((0, len(FIELDS)))  # only before the first reset or record
        data = np.asarray(rows, dtype=np.float64)
        data = np.nan_to_num(data, nan=0.0, posinf=1e9, neginf=-1e9)  # a diverged run
        return data[data[:, 0] >= data[-1, 0] - self.window_s]


@dataclass(frozen=True, slots=True)
class _Chart:
    handle: viser.GuiUplotHandle
    columns: tuple[str, ...]


def _line(label: str, color: str, dash: Sequence[float] | None = None,
          scale: str = "y", width: float = 1.5) -> up.Series:
    s: up.Series = {"label": label, "stroke": color, "width": width, "scale": scale,
                    "points": {"show": False}}
    if dash:
        s["dash"] = tuple(dash)
    return s


def _mpc_band() -> up.Series:
    return {"label": "MPC", "scale": "mode", "stroke": "rgba(0,0,0,0)", "fill": _MPC_FILL,
            "width": 0, "points": {"show": False}}


class Charts:
    """The five charts of the dashboard, in the current GUI container.

    Parameters
    ----------
    gui
        Where to add the charts (a tab or folder context should be active).
    trace
        Source of the data.
    height
        Height of each chart in pixels.
    """

    def __init__(self, gui: viser.GuiApi, trace: Trace, height: int = 190) -> None:
        self.trace = trace
        self._fast_version = -1
        self._slow_version = -1
        self._tick = 0
        self.bytes_sent = 0
        scales: dict[str, up.Scale] = {"x": {"time": False}, "mode": {"range": (0.0, 1.0)}}
        x: up.Series = {"label": "t [s]"}
        deg: tuple[up.Axis, ...] = ({}, {"label": "deg", "size": 50})

        def add(title: str, columns: tuple[str, ...], series: tuple[up.Series, ...],
                scl: dict[str, up.Scale] = scales,
                axes: tuple[up.Axis, ...] = deg) -> _Chart:
            empty = tuple(np.zeros(0) for _ in range(len(columns) + 1))
            handle = gui.add_uplot(empty, (x, *series), title=title, scales=scl, axes=axes,
                                   height=height, cursor={"drag": {"x": False, "y": False}})
            return _Chart(handle, columns)

        self.fast = (
            add("Roll angle", ("phi", "phi_rm", "r", "mpc"), (
                _line("φ", "#1f77b4", width=2), _line("φ_rm", "#2ca02c", (6, 3)),
                _line("r", "#ff7f0e"), _mpc_band())),
            add("Roll rate", ("p", "p_rm", "p_max", "-p_max", "mpc"), (
                _line("p", "#1f77b4", width=2), _line("p_rm", "#2ca02c", (6, 3)),
                _line("+p_max", "#d62728", (3, 3), width=1),
                _line("−p_max", "#d62728", (3, 3), width=1), _mpc_band()),
                axes=({}, {"label": "deg/s", "size": 50})),
            add("Input δ", ("delta", "delta_cmd", "delta_min", "delta_max", "mpc"), (
                _line("δ", "#1f77b4", width=2), _line("δ_cmd", "#17becf", (2, 2), width=1),
                _line("δ_min", "#d62728", (3, 3), width=1),
                _line("δ_max", "#d62728", (3, 3), width=1), _mpc_band()),
                axes=({}, {"label": "deg/s²", "size": 50})),
        )
        w_series = tuple(_line(f"W{_SUB[i]}", _W_COLORS[i]) for i in range(6)) + tuple(
            _line(f"W*{_SUB[i]}", _W_COLORS[i], (2, 3), width=1) for i in range(6))
        diag_scales: dict[str, up.Scale] = {
            **scales, "res": {"distr": 4, "asinh": 0.001}, "rank": {"range": (0.0, 6.5)}}
        self.slow = (
            add("Weights W vs W* (dotted)",
                (*(f"W{i}" for i in range(6)), *(f"Wt{i}" for i in range(6)), "mpc"),
                (*w_series, _mpc_band()), axes=({}, {"label": "W", "size": 50})),
            add("Learning: residual vs ε_tol, σ_min, rank",
                ("residual", "eps_tol", "eps_back", "sigma_min", "rank", "mpc"), (
                    _line("residual", "#9467bd", scale="res", width=2),
                    _line("ε_tol", "#000000", (4, 3), scale="res", width=1),
                    _line("ε_back", "#7f7f7f", (4, 3), scale="res", width=1),
                    _line("σ_min", "#17becf", scale="res"),
                    _line("rank", "#8c564b", scale="rank"), _mpc_band()),
                scl=diag_scales,
                axes=({}, {"label": "rad/s², σ", "scale": "res", "size": 50},
                      {"label": "rank", "scale": "rank", "side": 1, "grid": {"show": False},
                       "size": 30})),
        )

    def update(self, slow_every: int = 4) -> bool:
        """Send the current window to the charts whose data changed.

        The fast charts (angle, rate, input) get every new window, the slow ones (weights,
        learning) every ``slow_every`` calls, or at once when the run stands still.

        Returns
        -------
        bool
            True if anything was sent.
        """
        version = self.trace.version
        self._tick += 1
        fast = version != self._fast_version
        slow = version != self._slow_version and (self._tick % slow_every == 0 or not fast)
        if not (fast or slow):
            return False
        data = self.trace.window()
        if not len(data):
            return False
        charts = (self.fast if fast else ()) + (self.slow if slow else ())
        if fast:
            self._fast_version = version
        if slow:
            self._slow_version = version
        sent = 0
        for chart in charts:
            arrays = (data[:, 0].copy(), *(self._column(data, c) for c in chart.columns))
            chart.handle.data = arrays
            sent += sum(a.nbytes for a in arrays)
        self.bytes_sent += sent
        return True

    @staticmethod
    def _column(data: np.ndarray, name: str) -> np.ndarray:
        if name.startswith("-"):
            return -data[:, _COL[name[1:]]]
        return data[:, _COL[name]].copy()
