"""The history-stack inspector in the dashboard: phase plane, stored points, convergence rates.

:class:`InspectorView` adds three elements to the current GUI container:

- a markdown line: rank r/6, σ_min(Z), whether σ-modification is on (rank < 6 and κ > 0),
  the stored points n/capacity, and the convergence rates of :mod:`clmpc_app.analysis.inspector`:
  predicted Γ λ_min(Σ_j φ(x_j) φ(x_j)ᵀ)/p and observed −d/dt ln‖W − W*‖, 1/s;
- the phase plane (φ deg on x, p deg/s on y): the recent trajectory (dots, decimated), the
  current state, the stored points, the newest stored point (ring), the point the last
  replacement evicted (hollow), and the roll-rate bounds ±p_max (from the records, so a
  live change moves them);
- the rates over a sliding window of simulated time, decimated.

How the phase plane is drawn. viser 1.1.1 sends uPlot mode-1 data: one x array, ascending,
shared by every series, as Float64Array (uPlot's mode 2 takes ``[xs, ys]`` pairs per series,
which viser's data format cannot express). So x is the sorted union of every marker's φ, each
point series carries NaN except at its own points and is drawn with ``width: 0`` (no line,
points only: the trajectory is not a function of φ, a line in x order would be wrong). uPlot
computes an auto y range as NaN when a series starts with NaN (the chart stays blank), so
the y ranges are set from here (``scales``, symmetric for the phase plane, sent only when
they change) and x spans two anchor samples at ±X, where only the bound lines have values.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections import deque
from collections.abc import Iterable
from typing import Any

import numpy as np
import viser
import viser.uplot as up

from ..analysis.inspector import ObservedRate, predicted_rate
from ..core.adaptive_law import STACK_CONTROLLERS
from ..core.params import Params
from ..core.records import StackView, StepRecord
from .retire import Retired

#: Phase-plane point series, in drawing order (later ones on top); indices into the arrays.
PHASE_SERIES = ("trajectory", "stored", "newest", "evicted", "now")
_TRAJ, _STORED, _NEWEST, _EVICTED, _NOW = range(len(PHASE_SERIES))

#: Chart padding (top, right, bottom, left), px: room for the top tick label under the title.
_PADDING = (10, 24, 0, 0)

_NICE = (1.0, 1.5, 2.0, 3.0, 5.0, 7.5, 10.0)


def nice_ceil(value: float) -> float:
    """The smallest of 1, 1.5, 2, 3, 5, 7.5 × 10^k that is ≥ ``value`` (> 0)."""
    if not value > 0.0 or not math.isfinite(value):
        return 1.0
    scale = 10.0 ** math.floor(math.log10(value))
    for m in _NICE:
        if m * scale >= value * (1.0 - 1e-12):
            return m * scale
    return 10.0 * scale  # pragma: no cover - rounding guard


def _points(label: str, color: str, size: float, fill: str | None = None,
            width: float = 1.0) -> up.Series:
    """A series drawn as points only (``width: 0`` draws no line)."""
    return {"label": label, "stroke": color, "width": 0,
            "points": {"show": True, "size": size, "stroke": color, "width": width,
                       "fill": color if fill is None else fill}}


def _line(label: str, color: str, dash: tuple[float, ...] | None = None,
          width: float = 1.5) -> up.Series:
    s: up.Series = {"label": label, "stroke": color, "width": width,
                    "points": {"show": False}}
    if dash:
        s["dash"] = dash
    return s


def inspector_text(controller: str, rank: int, sigma_min: float, sigma_mod: bool,
                   kappa: float, stored: int, capacity: int, predicted: float,
                   observed: float | None, m: int | None = None) -> str:
    """The markdown line next to the charts.

    Parameters
    ----------
    controller
        The controller's kind; one without a history stack gets "no history stack (…)".
    rank, sigma_min
        Rank of the stack and σ_min(Z) (of the judged columns).
    sigma_mod
        True while σ-modification acts (rank < m and κ > 0).
    kappa
        κ of σ-modification.
    stored, capacity
        Stored points and the stack's capacity.
    predicted, observed
        Rates in 1/s; ``observed`` None while its fit window fills.
    m
        The plant's basis length (full rank); None: the default plant's.
    """
    if m is None:
        m = len(Params.defaults()["plant.W"])
    if controller not in STACK_CONTROLLERS:
        return f"**History stack** · no history stack ({controller})"
    if sigma_mod:
        smod = f"σ-mod on (κ = {kappa:g})"
    else:
        smod = "σ-mod off" + (" (κ = 0)" if kappa == 0.0 else "")
    obs = "—" if observed is None or not math.isfinite(observed) else f"{observed:.3g}"
    return (f"**History stack** · rank {rank}/{m} · σ_min(Z) = {sigma_min:.3g} · "
            f"{smod} · stored {stored}/{capacity}  \n"
            f"Rate Γλ_min/p: predicted **{predicted:.3g}** 1/s · observed −d/dt ln‖W − W*‖ "
            f"**{obs}** 1/s")


class InspectorView:
    """The history-stack inspector (see the module docstring).

    :meth:`push` runs on the runner thread (O(1) per record, except on the records where the
    stack changed: O(capacity)); :meth:`update` on the UI thread sends what changed.
    Memory is bounded however long the run: fixed-length deques, decimated rows.

    Parameters
    ----------
    gui
        Where to add the elements (a tab or folder context should be active).
    params
        The run's parameters (controller, stack size, Γ values, κ, dt, p_max, x0).
    height
        Height of each chart, pixels.
    trajectory_s, trajectory_points
        The phase plane shows the last ``trajectory_s`` seconds, ``trajectory_points`` dots.
    rate_window_s, rate_points
        The rate chart shows the last ``rate_window_s`` seconds, ``rate_points`` rows.
    fit_s
        Length of the observed-rate fit (least-squares slope of ln‖W − W*‖), s.
    container
        The tab or folder the view is in (where a chart whose range changes is replaced;
        None: the GUI's root).
    """

    def __init__(self, gui: viser.GuiApi, params: Params, *, height: int = 260,
                 trajectory_s: float = 6.0, trajectory_points: int = 120,
                 rate_window_s: float = 20.0, rate_points: int = 200,
                 fit_s: float = 1.0, container: Any = None) -> None:
        self._gui, self._container = gui, container
        self._retired = Retired()
        self._runs = 0
        self.trajectory_s = trajectory_s
        self.rate_window_s = rate_window_s
        self.fit_s = fit_s
        self._traj_spacing = trajectory_s / trajectory_points
        self._rate_spacing = rate_window_s / rate_points
        self._traj: deque[tuple[float, float, float]] = deque(maxlen=trajectory_points + 2)
        self._rates: deque[tuple[float, float, float]] = deque(maxlen=rate_points + 2)
        self._lock = threading.Lock()
        self.bytes_sent = 0
        self._reset(params)

        cursor: up.Cursor = {"drag": {"x": False, "y": False}}
        self._cursor, self._height = cursor, height
        self.markdown = gui.add_markdown(self._status())
        phase_series: tuple[up.Series, ...] = (
            {"label": "φ [deg]"},
            _points("trajectory", "#6baed6", 4),
            _points("stored", "#2ca02c", 9),
            _points("newest", "#ff7f0e", 17, fill="rgba(0,0,0,0)", width=2.5),
            _points("evicted", "#9467bd", 10, fill="rgba(0,0,0,0)", width=2),
            _points("now", "#1f77b4", 9),
            _line("+p_max", "#d62728", (3, 3), 1),
            _line("−p_max", "#d62728", (3, 3), 1),
        )
        data, y_half = self._phase_data()
        self._phase_y = y_half
        self.phase = gui.add_uplot(
            data, phase_series, title="Phase plane: trajectory and stored points",
            scales={"x": {"time": False}, "y": {"range": (-y_half, y_half)}},
            axes=({"label": "φ [deg]"}, {"label": "p [deg/s]", "size": 50}),
            height=height, cursor=cursor, padding=_PADDING)
        rate_data, rate_y = self._rate_data()
        self._rate_y = rate_y
        self._rate_run = self._runs
        self.rate = self._rate_chart(rate_data, rate_y, None, enter=False)
        self._text = self.markdown.content
        self._sent_phase, self._sent_rate, self._sent_text = (
            self._v_phase, self._v_rate, self._v_text)

    def _rate_chart(self, data: tuple[np.ndarray, ...], y_range: tuple[float, float],
                    order: float | None, enter: bool = True) -> viser.GuiUplotHandle:
        """The rate chart, created with ``data`` and the y range (``enter``: in
        :attr:`_container`; not while the caller is in it already)."""
        inside = self._container is not None and enter
        with self._container if inside else contextlib.nullcontext():
            return self._gui.add_uplot(
                data, ({"label": "t [s]"}, _line("predicted Γλ_min/p", "#2ca02c", width=2),
                       _line("observed −d/dt ln‖W−W*‖", "#1f77b4")),
                title="Convergence rate: predicted vs observed",
                scales={"x": {"time": False}, "y": {"range": y_range}},
                axes=({}, {"label": "1/s", "size": 50}), height=self._height,
                cursor=self._cursor, padding=_PADDING, order=order)

    def _replace_rate(self, data: tuple[np.ndarray, ...],
                      y_range: tuple[float, float]) -> None:
        """A new rate chart for a new y range or a new run (UI thread).

        Not a ``scales`` update: viser 1.1.1's browser recreates a chart whose scales change
        and keeps its x range "relative" to the data it had, so after a Reset the chart
        showed 138–177 s at t = 10 s with no curve (issue 22, item 2). The old chart is
        hidden and removed a few updates later, when no update sent to it can still be on
        its way (issue 22, item 8; :mod:`.retire`)."""
        old = self.rate
        self.rate = self._rate_chart(data, y_range, old.order)
        self._retired.add(old)

    # ------------------------------------------------------------------ runner thread
    def _reset(self, params: Params) -> None:
        """Forget the run; adopt ``params`` (call with the lock held or before threads)."""
        self._runs = getattr(self, "_runs", 0) + 1
        self.controller: str = params["controller"]
        self.has_stack = self.controller in STACK_CONTROLLERS
        self.capacity: int = params["adaptive.stack_size"]
        self.m: int = len(params["plant.W"])      # full rank is rank m
        self._params = params
        self._kappa: float = params["adaptive.kappa"]
        self._observed = ObservedRate(max(2, int(round(self.fit_s / params["sim.dt"]))))
        self._traj.clear()
        self._rates.clear()
        self._traj_t = self._rate_t = -math.inf
        self._view: StackView | None = None
        self._evicted: tuple[float, float] | None = None
        self._mode = -1
        self._predicted_stale = True
        self.predicted = 0.0
        self.observed: float | None = None
        self._rank = 0
        self._sigma_min = 0.0
        self._stored = 0
        self._p_max: float = params["limits.p_max"]
        phi0, p0 = params["sim.x0"]
        self._now: tuple[float, float] | None = (phi0, p0) if self.has_stack else None
        self._t = -math.inf
        self._rate_head: tuple[float, float, float] | None = None
        # versions: bumped by whatever the chart or the text shows
        self._v_phase = getattr(self, "_v_phase", 0) + 1
        self._v_rate = getattr(self, "_v_rate", 0) + 1
        self._v_text = getattr(self, "_v_text", 0) + 1

    def clear(self, params: Params) -> None:
        """A new run (Reset, preset load, rebuild): empty everything, new bounds."""
        with self._lock:
            self._reset(params)

    def set_params(self, params: Params) -> None:
        """A live parameter change: Γ values, κ and ``adaptive.stack_average`` take effect
        from the next record (a rebuild-only change comes through :meth:`clear`)."""
        with self._lock:
            self._params = params
            self._kappa = params["adaptive.kappa"]
            self._predicted_stale = True
            self._v_text += 1

    def push(self, rec: StepRecord) -> None:
        """Runner subscriber: take ``rec`` into the view (cheap, thread-safe)."""
        with self._lock:
            if not self.has_stack:
                return
            if rec.t < self._t - 1e-9:       # time ran backwards without a clear
                self._traj.clear()
                self._rates.clear()
                self._traj_t = self._rate_t = -math.inf
                self._observed.reset()
            self._t = rec.t
            if rec.stack is not None:
                self._take_stack(rec.stack)
            if self._predicted_stale or rec.mode != self._mode:
                self._mode = rec.mode
                self.predicted = (predicted_rate(self._view, self._params, rec.mode)
                                  if self._view is not None else 0.0)
                self._predicted_stale = False
            if any(e.kind == "plant_change" for e in rec.events):
                self._observed.reset()
            w, wt = rec.W, rec.W_true
            err = math.sqrt(sum((a - b) * (a - b) for a, b in zip(w, wt, strict=True)))
            self.observed = self._observed.push(rec.t, err)
            self._rank, self._sigma_min, self._stored = rec.rank, rec.sigma_min, rec.stack_points
            if rec.p_max != self._p_max:
                self._p_max = rec.p_max
                self._v_phase += 1
            if math.isfinite(rec.phi) and math.isfinite(rec.p):
                self._now = (rec.phi, rec.p)
                if rec.t - self._traj_t >= self._traj_spacing - 1e-9:
                    self._traj.append((rec.t, rec.phi, rec.p))
                    self._traj_t = rec.t
                self._v_phase += 1
            obs = math.nan if self.observed is None else self.observed
            if rec.t - self._rate_t >= self._rate_spacing - 1e-9:
                self._rates.append((rec.t, self.predicted, obs))
                self._rate_t = rec.t
            self._rate_head = (rec.t, self.predicted, obs)
            self._v_rate += 1
            self._v_text += 1

    def _take_stack(self, view: StackView) -> None:
        """A record where the stack changed: its points, the newest, the evicted one."""
        prev = self._view
        if not view.phi:
            self._evicted = None                      # purge: the data described another plant
        elif view.replaced and prev is not None and 0 <= view.newest < len(prev.phi):
            self._evicted = (prev.phi[view.newest], prev.p[view.newest])
        self._view = view
        self._predicted_stale = True
        self._v_phase += 1

    # ------------------------------------------------------------------ UI thread
    def _status(self) -> str:
        return inspector_text(self.controller, self._rank, self._sigma_min,
                              self._rank < self.m and self._kappa > 0.0, self._kappa,
                              self._stored, self.capacity, self.predicted, self.observed,
                              self.m)

    def _phase_data(self) -> tuple[tuple[np.ndarray, ...], float]:
        """The phase-plane arrays (lock held) and the half height of its y range."""
        groups: list[tuple[int, list[float], list[float]]] = []
        view = self._view
        if self.has_stack:
            t_end = self._traj[-1][0] if self._traj else -math.inf
            traj = [r for r in self._traj if r[0] >= t_end - self.trajectory_s]
            groups.append((_TRAJ, [r[1] for r in traj], [r[2] for r in traj]))
            if view is not None and view.phi:
                groups.append((_STORED, list(view.phi), list(view.p)))
                if 0 <= view.newest < len(view.phi):
                    groups.append((_NEWEST, [view.phi[view.newest]], [view.p[view.newest]]))
            if self._evicted is not None:
                groups.append((_EVICTED, [self._evicted[0]], [self._evicted[1]]))
            if self._now is not None:
                groups.append((_NOW, [self._now[0]], [self._now[1]]))
        p_max = self._p_max if math.isfinite(self._p_max) else 0.0
        x_half = nice_ceil(1.1 * max(10.0, _absmax(x for g in groups for x in g[1])))
        y_half = nice_ceil(1.1 * max(p_max, 10.0, _absmax(y for g in groups for y in g[2])))
        xs = [-x_half, x_half] + [x for g in groups for x in g[1]]
        n = len(xs)
        ys = np.full((len(PHASE_SERIES), n), np.nan)
        at = 2
        for series, gx, gy in groups:
            ys[series, at:at + len(gx)] = gy
            at += len(gx)
        order = np.argsort(np.asarray(xs), kind="stable")
        x = np.asarray(xs)[order]
        bound = np.full(n, p_max)
        return (x, *(ys[i][order] for i in range(len(PHASE_SERIES))), bound, -bound), y_half

    def _rate_data(self) -> tuple[tuple[np.ndarray, ...], tuple[float, float]]:
        """The rate-chart arrays (lock held) and its y range."""
        rows = list(self._rates)
        head = self._rate_head
        if head is not None and (not rows or head[0] > rows[-1][0]):
            rows.append(head)
        if rows:
            rows = [r for r in rows if r[0] >= rows[-1][0] - self.rate_window_s]
        if len(rows) < 2:          # two samples at least: the frame of an empty chart
            first = rows[0] if rows else (0.0, math.nan, math.nan)
            rows = [first, (first[0] + self.rate_window_s, math.nan, math.nan)]
        data = np.asarray(rows, dtype=np.float64)
        values = data[:, 1:]
        finite = values[np.isfinite(values)]
        lo = float(finite.min()) if finite.size else 0.0
        hi = float(finite.max()) if finite.size else 0.0
        y = (-nice_ceil(-lo) if lo < 0.0 else 0.0, nice_ceil(hi) if hi > 0.0 else 0.1)
        return (data[:, 0].copy(), data[:, 1].copy(), data[:, 2].copy()), y

    def update(self) -> bool:
        """Send what changed since the last call; True if anything was sent."""
        self._retired.tick()
        with self._lock:
            runs = self._runs
            v_phase, v_rate, v_text = self._v_phase, self._v_rate, self._v_text
            phase = self._phase_data() if v_phase != self._sent_phase else None
            rate = self._rate_data() if v_rate != self._sent_rate else None
            text = self._status() if v_text != self._sent_text else None
        sent = False
        if phase is not None:
            data, y_half = phase
            if y_half != self._phase_y:
                self._phase_y = y_half
                self.phase.scales = {"x": {"time": False}, "y": {"range": (-y_half, y_half)}}
            self.phase.data = data
            self.bytes_sent += sum(a.nbytes for a in data)
            self._sent_phase = v_phase
            sent = True
        if rate is not None:
            data, y_range = rate
            if y_range != self._rate_y or runs != self._rate_run:
                self._rate_y, self._rate_run = y_range, runs
                self._replace_rate(data, y_range)       # created with the data
            else:
                self.rate.data = data
            self.bytes_sent += sum(a.nbytes for a in data)
            self._sent_rate = v_rate
            sent = True
        if text is not None:
            self._sent_text = v_text
            if text != self._text:
                self._text = text
                self.markdown.content = text
                self.bytes_sent += len(text.encode())
                sent = True
        return sent

    @property
    def text(self) -> str:
        """The markdown line as last sent."""
        return self._text

    def close(self) -> None:
        """Remove the elements from the GUI."""
        for handle in (self.markdown, self.phase, self.rate):
            handle.remove()
        self._retired.remove_all()


def _absmax(values: Iterable[float]) -> float:
    return max((abs(v) for v in values if math.isfinite(v)), default=0.0)
