"""The whole run, kept decimated in memory for the charts, the time slider and the 3D view.

:class:`RunHistory` receives every :class:`~clmpc_app.core.records.StepRecord` of the main run
(and of the compared runs) on the runner thread and keeps one row every ``spacing`` seconds of
simulated time in a preallocated array. When the array is full, every other row is dropped and
the spacing doubles, so a run of any length fits in ``capacity`` rows (a 60 s run keeps a row
every 20 ms). Rows where something happens are *pinned* and never dropped: the samples on both
sides of a mode change (so that a switch stays a sharp edge at any zoom), and two rows at each
full-rank and plant-change event (the two ends of the vertical mark the charts draw there).

The UI thread asks for :meth:`RunHistory.view`: the rows of a time span (the last 20 s, or
the whole run), ending at the newest sample or at a chosen time (the time slider), decimated
to about as many rows as a chart is wide, pinned rows always included.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from ..core.params import CONTROLLERS, Params
from ..core.records import MODE_MPC, StepRecord

#: Per-run columns of a row, then per controller the compared-run columns; the plant's m
#: weights W and W* follow them (:func:`column_index`).
MAIN_FIELDS: tuple[str, ...] = (
    "t", "phi", "phi_rm", "r", "p", "p_rm", "p_max", "delta", "delta_cmd", "delta_min",
    "delta_max", "mpc", "rank",
    "sigma_min", "residual", "eps_tol", "eps_back", "w_err", "mark_rank", "mark_plant",
)
#: What each compared run contributes to a row (``phi.clmrac``, …).
COMPARED_FIELDS: tuple[str, ...] = ("phi", "p", "delta")
FIELDS: tuple[str, ...] = MAIN_FIELDS + tuple(
    f"{name}.{ctrl}" for ctrl in CONTROLLERS for name in COMPARED_FIELDS)
COL: dict[str, int] = {name: i for i, name in enumerate(FIELDS)}
_N_MAIN = len(MAIN_FIELDS)
_MARKS = {"full_rank": COL["mark_rank"], "plant_change": COL["mark_plant"]}
_CMP = {ctrl: COL[f"phi.{ctrl}"] for ctrl in CONTROLLERS}


def column_index(name: str, width: int) -> int:
    """Column of ``name`` in a row of ``width`` values: :data:`COL`, or ``W<i>`` / ``Wt<i>``
    among the m weights after :data:`FIELDS` (m = (width − len(FIELDS)) / 2)."""
    if name in COL:
        return COL[name]
    m = (width - len(FIELDS)) // 2
    if name.startswith("Wt"):
        return len(FIELDS) + m + int(name[2:])
    return len(FIELDS) + int(name[1:])


@dataclass(frozen=True, slots=True)
class Mark:
    """A moment the charts mark: a switch, full rank or a plant change (s, kind)."""

    t: float
    kind: str


#: Event kinds that become :class:`Mark` s.
MARK_KINDS = ("switch_to_mpc", "switch_back", "full_rank", "plant_change")


class RunHistory:
    """A thread-safe, decimated record of the whole run.

    Parameters
    ----------
    spacing
        Simulated seconds between kept rows at the start of a run (doubles when full).
    capacity
        Rows kept at most (memory: ``capacity × width × 8`` bytes).
    """

    def __init__(self, spacing: float = 0.02, capacity: int = 8192) -> None:
        if capacity < 64:
            raise ValueError(f"capacity must be at least 64 rows, got {capacity}")
        self.base_spacing = spacing
        self.capacity = capacity
        self.m = len(Params.defaults()["plant.W"])
        self._buf = np.full((capacity, self.width), np.nan)
        self._pinned = np.zeros(capacity, dtype=bool)
        self._lock = threading.Lock()
        self._eps = (0.03, 0.5)
        self.version = 0
        self.latest: StepRecord | None = None
        self._reset_state()

    def _reset_state(self) -> None:
        self._n = 0
        self.spacing = self.base_spacing
        self._last_t = -math.inf
        self._last_mode = -1
        self._head: np.ndarray | None = None
        self._head_rows: list[int] = []    # rows written for the newest main sample
        self._head_k = -1
        self._prev: np.ndarray | None = None   # the last main sample, kept or not
        self._prev_kept = False
        self.marks: list[Mark] = []
        self.duration = 0.0

    def __len__(self) -> int:
        """Rows kept (at most :attr:`capacity`)."""
        with self._lock:
            return self._n

    # ------------------------------------------------------------------ writing
    def set_thresholds(self, params: Params) -> None:
        """Keep ε_tol and ε_back for the rows to come."""
        self._eps = (params["switch.eps_tol"], params["switch.eps_back"])

    def clear(self, params: Params | None = None) -> None:
        """Forget the run; with ``params``, show the initial state at t = 0 until the first
        record arrives (the charts never get empty data, which uPlot cannot recover from)."""
        with self._lock:
            self._reset_state()
            if params is not None and len(params["plant.W"]) != self.m:
                self.m = len(params["plant.W"])       # another plant: another row width
                self._buf = np.full((self.capacity, self.width), np.nan)
            self._buf[:] = np.nan
            self._pinned[:] = False
            if params is not None:
                self._head = self._initial_row(params)
                self.duration = float(params["sim.duration"])
            self.latest = None
            self.version += 1

    def _initial_row(self, v: Params) -> np.ndarray:
        phi0, p0 = v["sim.x0"]
        w0, wt = v["adaptive.w0"], v["plant.W"]
        row = np.full(self.width, np.nan)
        row[:_N_MAIN] = (
            0.0, phi0, phi0, 0.0, p0, p0, v["limits.p_max"], 0.0, 0.0, v["limits.delta_min"],
            v["limits.delta_max"], 0.0, 0.0, 0.0, 0.0, *self._eps,
            math.dist(w0, wt), np.nan, np.nan)
        row[len(FIELDS):] = (*w0, *wt)
        return row

    @property
    def width(self) -> int:
        """Values in a row: :data:`FIELDS` and the plant's 2m weights."""
        return len(FIELDS) + 2 * self.m

    def push(self, rec: StepRecord) -> None:
        """Runner subscriber (main run): keep ``rec`` as the latest and, when due, as a row."""
        self.latest = rec
        resid = rec.residual if math.isfinite(rec.residual) else 0.0
        row = np.full(self.width, np.nan)
        row[:_N_MAIN - 2] = (
            rec.t, rec.phi, rec.phi_rm, rec.r, rec.p, rec.p_rm, rec.p_max, rec.delta,
            rec.delta_cmd, rec.delta_min, rec.delta_max,
            float(rec.mode == MODE_MPC), float(rec.rank), rec.sigma_min, resid, *self._eps,
            math.dist(rec.W, rec.W_true))
        if len(rec.W) == self.m:
            row[len(FIELDS):] = (*rec.W, *rec.W_true)
        marked = [e for e in rec.events if e.kind in MARK_KINDS]
        with self._lock:
            self._head, self._head_k, self._head_rows = row, rec.step, []
            switched = rec.mode != self._last_mode and self._last_mode != -1
            if switched and self._prev is not None and not self._prev_kept:
                self._append(self._prev, pinned=True)      # the sample before the edge
            elif switched and self._n:
                self._pinned[self._n - 1] = True
            due = rec.t - self._last_t >= self.spacing - 1e-9
            if due or switched or self._last_mode == -1:
                self._head_rows.append(self._append(row, pinned=switched))
            for event in marked:
                self.marks.append(Mark(event.t, event.kind))
                col = _MARKS.get(event.kind)
                if col is not None:  # two rows at the same t: the ends of a vertical mark
                    for level in (0.0, 1.0):
                        mark = row.copy()
                        mark[col] = level
                        self._head_rows.append(self._append(mark, pinned=True))
            self._prev, self._prev_kept = row, bool(self._head_rows)
            if self._head_rows:
                self._last_t = rec.t
            self._last_mode = rec.mode
            self.version += 1

    def push_compared(self, controller: str, rec: StepRecord) -> None:
        """Runner subscriber (compared runs): add ``rec`` to the row of the same sample."""
        col = _CMP.get(controller)
        if col is None:
            return
        values = (rec.phi, rec.p, rec.delta)
        with self._lock:
            if rec.step != self._head_k or self._head is None:
                return
            self._head[col:col + 3] = values
            for i in self._head_rows:
                self._buf[i, col:col + 3] = values
            self.version += 1

    def _append(self, row: np.ndarray, pinned: bool) -> int:
        if self._n == self.capacity:
            self._thin()
        i = self._n
        self._buf[i] = row
        self._pinned[i] = pinned
        self._n = i + 1
        return i

    def _thin(self) -> None:
        """Drop every other unpinned row and double the spacing (the array is full)."""
        n = self._n
        unpinned = np.flatnonzero(~self._pinned[:n])
        keep = np.ones(n, dtype=bool)
        keep[unpinned[1::2]] = False
        if keep.all():   # only pinned rows: drop the oldest half instead
            keep[: n // 2] = False
        idx = np.flatnonzero(keep)
        m = len(idx)
        self._buf[:m] = self._buf[idx]
        self._pinned[:m] = self._pinned[idx]
        self._buf[m:n] = np.nan
        self._pinned[m:n] = False
        remap = np.full(n, -1)
        remap[idx] = np.arange(m)
        self._head_rows = [int(remap[i]) for i in self._head_rows if remap[i] >= 0]
        self._n = m
        self.spacing *= 2.0

    # ------------------------------------------------------------------ reading
    @property
    def t_last(self) -> float:
        """Time of the newest sample, s (0 before the first)."""
        head = self._head
        return float(head[0]) if head is not None else 0.0

    def view(self, t_end: float | None = None, span: float | None = 20.0,
             points: int = 400) -> np.ndarray:
        """Rows for a chart, shape (n, :attr:`width`).

        Parameters
        ----------
        t_end
            The last time shown, s; None for the newest sample.
        span
            Seconds shown before ``t_end``; None for the whole run.
        points
            About how many rows to return: the rows in range are thinned to this by a stride;
            pinned rows (switch edges, marks) are always included.
        """
        with self._lock:
            n = self._n
            t = self._buf[:n, 0]
            head = self._head
            live = t_end is None
            end = (float(head[0]) if head is not None else 0.0) if live else float(t_end)
            hi = int(np.searchsorted(t, end + 1e-9, side="right"))
            lo = 0 if span is None else int(np.searchsorted(t, end - span - 1e-9, side="left"))
            count = hi - lo
            stride = max(1, math.ceil(count / max(points, 1)))
            take = np.zeros(count, dtype=bool)
            take[::stride] = True
            if count:
                take[-1] = True
            take |= self._pinned[lo:hi]
            rows = self._buf[lo:hi][take]
            if live and head is not None and (not len(rows) or head[0] > rows[-1, 0]):
                rows = np.vstack([rows, head])
        if not len(rows):
            if head is None:
                return np.zeros((0, self.width))
            rows = head[None, :].copy()
        main = rows[:, :_N_MAIN - 2]
        rows[:, :_N_MAIN - 2] = np.nan_to_num(main, nan=0.0, posinf=1e9, neginf=-1e9)
        weights = rows[:, len(FIELDS):]
        rows[:, len(FIELDS):] = np.nan_to_num(weights, nan=0.0, posinf=1e9, neginf=-1e9)
        return rows

    def row_at(self, t: float) -> np.ndarray | None:
        """The kept row at or just before time ``t`` (s); None before any row."""
        with self._lock:
            n = self._n
            if n == 0:
                return None if self._head is None else self._head.copy()
            i = int(np.searchsorted(self._buf[:n, 0], t + 1e-9, side="right")) - 1
            head = self._head
            if head is not None and t >= head[0]:
                return head.copy()
            return self._buf[max(i, 0)].copy()

    def marks_until(self, t: float | None = None) -> list[Mark]:
        """The marks so far (up to time ``t``, s)."""
        with self._lock:
            marks = list(self.marks)
        return marks if t is None else [m for m in marks if m.t <= t + 1e-9]
