"""The dashboard's uPlot charts, drawn from the :class:`~clmpc_app.dashboard.history.RunHistory`.

Three fast charts (roll angle, roll rate, input) and two slow ones (weights, learning). Every
chart shades the MPC phases (each switch is the edge of a shaded band) and draws a vertical
mark at full rank and at each plant change. Compared runs add a series per controller to the
fast charts, in the controller's colour (:data:`COMPARE_COLORS`). In MPC mode the latest plan
(:class:`~clmpc_app.dashboard.plan_view.PlanOverlay`) continues φ and p dashed over the
horizon, with the planned ν_avail and its eq. 14 bounds on the input chart's right axis;
samples where a constraint is active in the plan are dots.

What the charts show is a :class:`View`: the last ``span`` seconds or the whole run, ending at
the newest sample or at the time slider's time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
import viser.uplot as up

from ..analysis.aircraft import COMPARE_COLORS
from ..core.params import Params, weight_labels
from ..core.plant_model import PlantModel, subscript
from .history import RunHistory, column_index
from .retire import Retired

if TYPE_CHECKING:
    from .plan_view import PlanOverlay

MAIN_COLOR = "#1f77b4"
_W_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf",
             "#7f7f7f", "#bcbd22", "#ff7f0e")
_MPC_FILL = "rgba(255, 140, 0, 0.16)"
_PLAN_COLOR = "#e8590c"
_MARK_SERIES = (("mark_rank", "full rank", "#2b8a3e"), ("mark_plant", "plant change", "#ae3ec9"))


@dataclass(frozen=True, slots=True)
class View:
    """What the charts show.

    Attributes
    ----------
    span
        Seconds shown, or None for the whole run.
    t_end
        Last time shown, s, or None for the newest sample (live).
    """

    span: float | None = 20.0
    t_end: float | None = None

    @property
    def live(self) -> bool:
        return self.t_end is None


@dataclass(slots=True)
class _Chart:
    handle: viser.GuiUplotHandle
    columns: tuple[str, ...]
    plan: tuple[str, ...] = ()     # plan columns appended after the history's columns
    order: float = 0.0
    spec: tuple = field(default=())
    #: scale -> indices (into the data tuple) of its series, for the scales set from here
    ranged: dict[str, tuple[int, ...]] = field(default_factory=dict)
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)


def _line(label: str, color: str, dash: Sequence[float] | None = None,
          scale: str = "y", width: float = 1.5) -> up.Series:
    s: up.Series = {"label": label, "stroke": color, "width": width, "scale": scale,
                    "points": {"show": False}}
    if dash:
        s["dash"] = tuple(dash)
    return s


def _dots(label: str, color: str, scale: str = "y") -> up.Series:
    return {"label": label, "stroke": color, "width": 0, "scale": scale,
            "points": {"show": True, "size": 7, "stroke": color, "fill": color}}


def _mpc_band() -> up.Series:
    return {"label": "MPC", "scale": "mode", "stroke": "rgba(0,0,0,0)", "fill": _MPC_FILL,
            "width": 0, "points": {"show": False}}


def _marks() -> tuple[up.Series, ...]:
    return tuple(_line(label, color, (2, 2), scale="mode", width=1.5)
                 for _, label, color in _MARK_SERIES)


_MARK_COLUMNS = tuple(col for col, _, _ in _MARK_SERIES)
_SCALES: dict[str, up.Scale] = {"x": {"time": False}, "mode": {"range": (0.0, 1.0)}}
_X: up.Series = {"label": "t [s]"}


#: Least pixels between two y ticks: uPlot's default (30) left a 150 px chart with the tick
#: "0" only for ±800 (issue 22, item 7).
_TICK_SPACE = 14
#: Width of the right axis: the Input chart's ν axis; the two charts above it get an
#: unlabelled one of the same width, so that the three time axes line up.
_RIGHT_SIZE = 50
_RIGHT: up.Axis = {"scale": "y", "side": 1, "grid": {"show": False}, "size": _RIGHT_SIZE,
                   "space": _TICK_SPACE, "label": " "}   # a label's room, as the ν axis has


def _y_axis(label: str) -> up.Axis:
    return {"label": label, "size": 50, "space": _TICK_SPACE}


def _fast_specs(main: str, compared: Sequence[str], plant: PlantModel) -> list[tuple]:
    """(title, columns, series, scales, axes, plan columns) of the three fast charts, labelled
    with the plant's states and units."""
    tag = f" · {main}" if compared else ""
    s1, s2 = plant.states
    x1, x2 = s1.symbol, s2.symbol

    def cmp(quantity: str, symbol: str) -> tuple[tuple[str, ...], tuple[up.Series, ...]]:
        cols = tuple(f"{quantity}.{c}" for c in compared)
        return cols, tuple(_line(f"{symbol} · {c}", COMPARE_COLORS[c]) for c in compared)

    phi_c, phi_s = cmp("phi", x1)
    p_c, p_s = cmp("p", x2)
    d_c, d_s = cmp("delta", "δ")
    deg = ({}, _y_axis(s1.unit), _RIGHT)
    nu_scales: dict[str, up.Scale] = {**_SCALES, "nu": {}}
    return [
        (s1.label.capitalize(), ("phi", "phi_rm", "r", *phi_c, "mpc", *_MARK_COLUMNS), (
            _line(f"{x1}{tag}", MAIN_COLOR, width=2), _line(f"{x1}_rm", "#2ca02c", (6, 3)),
            _line("r", "#ff7f0e"), *phi_s, _mpc_band(), *_marks(),
            _line(f"{x1} plan", _PLAN_COLOR, (5, 3), width=2)), _SCALES, deg, ("plan_phi",)),
        (s2.label.capitalize(), ("p", "p_rm", "p_max", "-p_max", *p_c, "mpc", *_MARK_COLUMNS), (
            _line(f"{x2}{tag}", MAIN_COLOR, width=2), _line(f"{x2}_rm", "#2ca02c", (6, 3)),
            _line("+p_max", "#d62728", (3, 3), width=1),
            _line("−p_max", "#d62728", (3, 3), width=1), *p_s, _mpc_band(), *_marks(),
            _line(f"{x2} plan", _PLAN_COLOR, (5, 3), width=2),
            _dots(f"{x2} bound active", "#c92a2a")),
            _SCALES, ({}, _y_axis(s2.unit), _RIGHT), ("plan_p", "plan_p_active")),
        ("Input δ", ("delta", "delta_cmd", "delta_min", "delta_max", *d_c, "mpc",
                     *_MARK_COLUMNS), (
            _line(f"δ{tag}", MAIN_COLOR, width=2), _line("δ_cmd", "#17becf", (2, 2), width=1),
            _line("δ_min", "#d62728", (3, 3), width=1),
            _line("δ_max", "#d62728", (3, 3), width=1), *d_s, _mpc_band(), *_marks(),
            _line("ν_avail plan", _PLAN_COLOR, (5, 3), scale="nu", width=2),
            _line("ν_min (14)", "#fa5252", (1, 3), scale="nu", width=1),
            _line("ν_max (14)", "#fa5252", (1, 3), scale="nu", width=1),
            _dots("ν bound active", "#c92a2a", scale="nu")),
            nu_scales,
            ({}, _y_axis(f"deg/{plant.time_unit}²"),
             {"label": f"ν plan [deg/{plant.time_unit}²]", "scale": "nu", "side": 1,
              "grid": {"show": False}, "size": _RIGHT_SIZE, "space": _TICK_SPACE}),
            ("plan_nu", "plan_nu_lo", "plan_nu_hi", "plan_nu_active")),
    ]


def _w_color(i: int) -> str:
    return _W_COLORS[i % len(_W_COLORS)]


def _slow_specs(plant: PlantModel) -> list[tuple]:
    """The weights chart (one series per weight of the plant, named by its basis term) and
    the learning chart."""
    m = plant.m
    labels = weight_labels(plant) if m <= 8 else tuple(f"W{subscript(i)}" for i in range(m))
    w_series = tuple(_line(label, _w_color(i)) for i, label in enumerate(labels)) + tuple(
        _line(f"W*{subscript(i)}", _w_color(i), (2, 3), width=1) for i in range(m))
    diag_scales: dict[str, up.Scale] = {
        **_SCALES, "res": {"distr": 4, "asinh": 0.001}, "rank": {"range": (0.0, m + 0.5)}}
    return [
        ("Weights W vs W* (dotted)",
         (*(f"W{i}" for i in range(m)), *(f"Wt{i}" for i in range(m)), "mpc", *_MARK_COLUMNS),
         (*w_series, _mpc_band(), *_marks()), _SCALES, ({}, {"label": "W", "size": 50}), ()),
        ("Learning: residual vs ε_tol, σ_min, ‖W − W*‖, rank",
         ("residual", "eps_tol", "eps_back", "sigma_min", "w_err", "rank", "mpc",
          *_MARK_COLUMNS), (
             _line("residual", "#9467bd", scale="res", width=2),
             _line("ε_tol", "#000000", (4, 3), scale="res", width=1),
             _line("ε_back", "#7f7f7f", (4, 3), scale="res", width=1),
             _line("σ_min", "#17becf", scale="res"),
             _line("‖W − W*‖", "#e8590c", scale="res"),
             _line("rank", "#8c564b", scale="rank"), _mpc_band(), *_marks()),
         diag_scales,
         ({}, {"label": "rad/s², σ, ‖W−W*‖", "scale": "res", "size": 50},
          {"label": "rank", "scale": "rank", "side": 1, "grid": {"show": False}, "size": 30}),
         ()),
    ]


class Charts:
    """The five charts of the dashboard, in one GUI container.

    Parameters
    ----------
    gui
        The GUI API.
    container
        Where the charts go (a tab); the fast charts are rebuilt there when the compared
        controllers change.
    history
        Source of the data.
    main
        The main run's controller (for the legend when comparing).
    height
        Height of a fast chart in pixels (three fit on a 768-pixel-high screen at 150).
    points
        About how many rows a chart gets per update.
    """

    def __init__(self, gui: viser.GuiApi, container: viser.GuiTabHandle, history: RunHistory,
                 main: str = "clmpc", *, height: int = 150, slow_height: int = 170,
                 points: int = 250, plant: PlantModel | None = None) -> None:
        self.gui, self.container, self.history = gui, container, history
        self.height, self.slow_height, self.points = height, slow_height, points
        self._fast_key: tuple | None = None
        self._slow_key: tuple | None = None
        self._tick = 0
        self.bytes_sent = 0
        self.compared: tuple[str, ...] = ()
        self.main = main
        self.plant = plant if plant is not None else Params.defaults().plant
        self.plan: PlanOverlay | None = None
        self._plan_version = 0
        self._fresh = True
        self._retired = Retired()
        with container:
            self.fast = [self._add(spec, self.height, order=100.0 + i, ranged=True)
                         for i, spec in enumerate(_fast_specs(main, (), self.plant))]
            self.slow = [self._add(spec, self.slow_height, order=120.0 + i)
                         for i, spec in enumerate(_slow_specs(self.plant))]

    def _add(self, spec: tuple, height: int, order: float, ranged: bool = False,
             ranges: dict[str, tuple[float, float]] | None = None,
             data: tuple[np.ndarray, ...] | None = None) -> _Chart:
        """One chart, holding ``data`` (default: none yet). ``ranged``: its auto scales get
        fixed ranges from here (``ranges``, or ±1 until the first data; see
        :meth:`_fit_ranges`), because its series have gaps."""
        title, columns, series, scales, axes, plan = spec
        empty = data if data is not None else \
            tuple(np.zeros(0) for _ in range(len(columns) + len(plan) + 1))
        members: dict[str, tuple[int, ...]] = {}
        if ranged:
            for i, ser in enumerate(series, start=1):
                name = ser.get("scale", "y")
                if "range" not in scales.get(name, {}):
                    members[name] = (*members.get(name, ()), i)
            ranges = {n: (ranges or {}).get(n, (-1.0, 1.0)) for n in members}
            scales = _ranged_scales(scales, ranges)
        handle = self.gui.add_uplot(empty, (_X, *series), title=title, scales=scales,
                                    axes=axes, height=height, order=order,
                                    legend={"live": False}, padding=(14, 8, 0, 0),
                                    cursor={"drag": {"x": False, "y": False}})
        return _Chart(handle, columns, plan, order, spec, members, dict(ranges or {}))

    def _rebuild(self, i: int, ranges: dict[str, tuple[float, float]],
                 data: tuple[np.ndarray, ...]) -> _Chart:
        """Replace fast chart ``i`` by one with the scale ``ranges``, created with ``data``
        (UI thread). The old chart is retired, not removed at once (:meth:`_retire`).

        A new chart, not a ``scales`` update of the old one: viser 1.1.1's browser recreates
        a chart whose scales change and then keeps its x range "relative" to the previous
        data, which drew a time axis of −103 … −101 s with no curve (issue 22, item 2)."""
        old = self.fast[i]
        with self.container:
            new = self._add(old.spec, self.height, old.order, ranged=True, ranges=ranges,
                            data=data)
        self._retire([old])
        self.fast[i] = new
        return new

    def _retire(self, charts: Sequence[_Chart]) -> None:
        """Hide ``charts`` now and remove them a few updates later (:mod:`.retire`)."""
        for chart in charts:
            self._retired.add(chart.handle)

    def new_run(self) -> None:
        """A new run: the fast charts' ranges are fitted again from its data."""
        self._fresh = True

    def set_compared(self, main: str, compared: Sequence[str]) -> None:
        """Show ``compared`` runs' series (UI thread): rebuilds the fast charts if changed."""
        compared = tuple(compared)
        if (main, compared) == (self.main, self.compared):
            return
        self.main, self.compared = main, compared
        self._rebuild_fast()

    def _rebuild_fast(self) -> None:
        old = self.fast
        with self.container:
            self.fast = [self._add(spec, self.height, order=chart.order, ranged=True)
                         for spec, chart in zip(_fast_specs(self.main, self.compared,
                                                            self.plant), old, strict=True)]
        self._retire(old)
        self._fast_key = None

    def set_plant(self, plant: PlantModel) -> None:
        """Label the charts for ``plant`` and give the weights chart its m series; rebuilds
        them if the plant changed."""
        if plant is self.plant:
            return
        self.plant = plant
        self._rebuild_fast()
        old = self.slow
        with self.container:
            self.slow = [self._add(spec, self.slow_height, order=chart.order)
                         for spec, chart in zip(_slow_specs(plant), old, strict=True)]
        self._retire(old)
        self._slow_key = None

    def set_plan(self, plan: PlanOverlay | None) -> None:
        """The MPC plan to draw ahead of the newest sample (None: none)."""
        if plan is not self.plan:
            self.plan = plan
            self._plan_version += 1

    def update(self, view: View = View(), slow_every: int = 4) -> bool:
        """Send what ``view`` shows to the charts whose data changed.

        The fast charts (angle, rate, input) get every new view, the slow ones (weights,
        learning) every ``slow_every`` calls, or at once when the run stands still.

        Returns
        -------
        bool
            True if anything was sent.
        """
        key = (self.history.version, view, self._plan_version)
        self._tick += 1
        self._retired.tick()
        fast = key != self._fast_key
        slow = key != self._slow_key and (self._tick % slow_every == 0 or not fast)
        if not (fast or slow):
            return False
        data = self.history.view(view.t_end, view.span, self.points)
        if not len(data):
            return False
        plan = self.plan if view.live else None
        sent = 0
        if fast:
            self._fast_key = key
            fresh, self._fresh = self._fresh, False
            for i in range(len(self.fast)):
                sent += self._send(i, data, plan, fresh)
        if slow:
            self._slow_key = key
            for chart in self.slow:
                sent += self._send_slow(chart, data)
        self.bytes_sent += sent
        return True

    def _send(self, i: int, data: np.ndarray, plan: PlanOverlay | None, fresh: bool) -> int:
        """Send fast chart ``i`` its view of ``data`` and the plan ahead of it."""
        chart = self.fast[i]
        t = data[:, 0]
        cols = [_column(data, c) for c in chart.columns]
        extra = _plan_columns(plan, t[-1] if len(t) else 0.0)
        ahead = len(extra["t"])
        if ahead:
            t = np.concatenate([t, extra["t"]])
            cols = [np.concatenate([c, np.full(ahead, c[-1] if name == "mpc" else np.nan)])
                    for name, c in zip(chart.columns, cols, strict=True)]
        for name in chart.plan:
            past = np.full(len(data), np.nan)
            if name in ("plan_phi", "plan_p") and plan is not None and ahead:
                col = column_index("phi" if name == "plan_phi" else "p", data.shape[1])
                past[-1] = data[-1, col]
            cols.append(np.concatenate([past, extra[name]]) if ahead else past)
        arrays = (t.copy(), *cols)
        ranges = _fit_ranges(chart, arrays, grow=not fresh)
        if ranges != chart.ranges:
            self._rebuild(i, ranges, arrays)         # created with the data
        else:
            chart.handle.data = arrays
        return sum(a.nbytes for a in arrays)

    @staticmethod
    def _send_slow(chart: _Chart, data: np.ndarray) -> int:
        arrays = (data[:, 0].copy(), *(_column(data, c) for c in chart.columns))
        chart.handle.data = arrays
        return sum(a.nbytes for a in arrays)


def _ranged_scales(scales: dict[str, Any],
                   ranges: dict[str, tuple[float, float]]) -> dict[str, Any]:
    """``scales`` with the fixed ``ranges`` of the auto-ranged ones."""
    return {**scales, **{n: {**scales.get(n, {}), "range": r} for n, r in ranges.items()}}


def _fit_ranges(chart: _Chart, arrays: tuple[np.ndarray, ...],
                grow: bool) -> dict[str, tuple[float, float]]:
    """The fixed ranges the auto scales of a fast chart need for ``arrays``.

    The fast charts' series have gaps (NaN: the plan before now, the history after it, a
    compared run that stopped, the marks). uPlot skips NaN when it draws, but one NaN in an
    auto-ranged scale's series makes its range NaN and nothing is drawn; viser sends chart
    data as float64, so NaN cannot become uPlot's null, and a chart whose scales change
    is redrawn by the browser anyway. So those scales get fixed ranges, chosen here on a
    1-2-5 grid: with ``grow`` (during a run) a range only widens, so a chart is redrawn a
    few times per run at most; otherwise (a new run) it fits the data again.
    """
    out = dict(chart.ranges)
    for name, idx in chart.ranged.items():
        values = np.concatenate([arrays[i] for i in idx])
        values = values[np.isfinite(values)]
        if not len(values):
            continue
        lo, hi = float(values.min()), float(values.max())
        old = chart.ranges.get(name)
        if grow and old is not None and old != (-1.0, 1.0):
            if old[0] <= lo and hi <= old[1]:
                continue
            lo, hi = min(lo, old[0]), max(hi, old[1])
        out[name] = nice_range(lo, hi)
    return out


def nice_range(lo: float, hi: float) -> tuple[float, float]:
    """A range around [lo, hi] with 8 % margin, its ends on a 1-2-5 grid (for an axis)."""
    if hi - lo < 1.0:   # a flat series (δ = 0 at rest): at least one unit around it
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5, mid + 0.5
    span = hi - lo
    lo, hi = lo - 0.08 * span, hi + 0.08 * span
    step = 10.0 ** math.floor(math.log10((hi - lo) / 4.0))
    for m in (1.0, 2.0, 5.0, 10.0):
        if (hi - lo) / (m * step) <= 8.0:
            step *= m
            break
    return (round(math.floor(lo / step) * step, 10), round(math.ceil(hi / step) * step, 10))


def _column(data: np.ndarray, name: str) -> np.ndarray:
    if name.startswith("-"):
        return -data[:, column_index(name[1:], data.shape[1])]
    i = column_index(name, data.shape[1])
    if i >= data.shape[1]:           # a chart of the last plant for a moment: nothing to draw
        return np.zeros(len(data))
    return data[:, i].copy()


_PLAN_NAMES = ("plan_phi", "plan_p", "plan_p_active", "plan_nu", "plan_nu_lo", "plan_nu_hi",
               "plan_nu_active")


def _plan_columns(plan: PlanOverlay | None, t_now: float) -> dict[str, np.ndarray]:
    """The plan's samples after ``t_now`` (s), as chart columns (empty without a plan)."""
    if plan is None:
        return {"t": np.zeros(0), **{n: np.zeros(0) for n in _PLAN_NAMES}}
    keep = plan.t > t_now + 1e-9
    t = np.asarray(plan.t, dtype=np.float64)[keep]
    p = np.asarray(plan.p, dtype=np.float64)[keep]
    nu = np.asarray(plan.nu_avail, dtype=np.float64)[keep]
    p_act = np.asarray(plan.p_active, dtype=bool)[keep]
    nu_act = np.asarray(plan.nu_active, dtype=bool)[keep]
    return {
        "t": t, "plan_phi": np.asarray(plan.phi, dtype=np.float64)[keep], "plan_p": p,
        "plan_p_active": np.where(p_act, p, np.nan), "plan_nu": nu,
        "plan_nu_lo": np.full(len(t), plan.nu_lo), "plan_nu_hi": np.full(len(t), plan.nu_hi),
        "plan_nu_active": np.where(nu_act, nu, np.nan),
    }
