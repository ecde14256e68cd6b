"""What the simulation emits: one :class:`StepRecord` per sample, events, MPC plans.

These types are the contract between the numerical core and its consumers (metrics, export,
the rerun recorder and the dashboard). Every value is in the user's units
(docs/paper-reading.md): angles deg, rates deg/s, δ, δ_cmd and ν_ad deg/s²; weights in
native units; the switch residual in rad/s².
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

from .wing_rock import PAPER_W


def columns(m: int) -> tuple[str, ...]:
    """Export columns (docs/contracts.md) for a basis of length ``m``, in order: ``W0`` …
    ``W{m-1}`` and ``Wtrue0`` … ``Wtrue{m-1}`` are m columns each."""
    return (
        "t", "phi", "p", "phi_meas", "p_meas", "phi_rm", "p_rm", "r", "delta", "delta_cmd",
        "nu_ad", *(f"W{i}" for i in range(m)), *(f"Wtrue{i}" for i in range(m)),
        "mode", "rank", "sigma_min", "residual", "qp_us",
    )


def basis_length(names: Sequence[str]) -> int:
    """m of a set of export columns: how many ``W<i>`` columns it has."""
    return sum(1 for n in names if n.startswith("W") and n[1:].isdigit())


#: The export columns of the default plant (the paper's wing rock, m = len(PAPER_W)).
COLUMNS: tuple[str, ...] = columns(len(PAPER_W))
#: The member of an ``--export`` ``.npz`` that names the run's ``plant.model`` (beside
#: ``complete``; docs/contracts.md).
PLANT_MEMBER = "plant_model"

_EMPTY = np.zeros(0)

MODE_ADAPTIVE = 0
MODE_MPC = 1
MODE_NAMES = {MODE_ADAPTIVE: "adaptive", MODE_MPC: "MPC"}

EventKind = Literal[
    "switch_to_mpc", "switch_back", "plant_change", "preset_load", "param_change",
    "qp_failure", "divergence", "error", "info", "full_rank",
]


@dataclass(frozen=True, slots=True)
class Event:
    """Something a reviewer must be able to find on the timeline.

    Attributes
    ----------
    t
        Simulation time, s.
    step
        Sample index.
    kind
        Machine-readable kind.
    text
        Human text; switch events contain "switch to MPC" / "switch back to adaptive".
    level
        "INFO", "WARN" or "ERROR" (rerun TextLog levels).
    """

    t: float
    step: int
    kind: EventKind
    text: str
    level: str = "INFO"


class Planner(Protocol):
    """Turns MPC solutions into plans, many at once (the simulation's MPC implements it)."""

    def plans(self, t: np.ndarray, x: np.ndarray, nu_plan: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Plans of m solves at times ``t`` (m,), states ``x`` (m, 2) rad, planned inputs
        ``nu_plan`` (m, N_c) rad: rows of (t, phi, p, nu_avail) in record units."""
        ...


class Prediction:
    """The MPC's plan at one solve on the ideal system (17); read-only.

    Built from its four arrays, or with :meth:`deferred` from the solve's state and inputs,
    computed when first read: a run with no consumer of plans (headless, recording off) never
    pays for them, and :func:`materialize` computes a batch of them in one product. The
    solve's scalars (slack, bounds, time) are plain floats kept as given, never computed.

    Attributes
    ----------
    t
        Absolute times of the predicted samples, s (N_p values, first is t + Δt_MPC).
    phi
        Predicted roll angle, deg.
    p
        Predicted roll rate, deg/s.
    nu_avail
        Planned available pseudo-control, deg (the command-like input of (17)); the N_c
        planned moves, held after the control horizon.
    slack
        The QP's slack s ≥ 0 on the roll-rate rows (eq. 33 softened), deg/s.
    nu_lo, nu_hi
        The bounds of eq. (14) on ν_avail used in this solve (held over the horizon, eqs.
        31–32), deg.
    p_max
        The planning bound on |p| (eq. 33: (1 − back-off) p_max), deg/s.
    solve_us
        Wall time of the QP update and solve, µs.
    """

    __slots__ = ("_arrays", "_info", "_source")

    def __init__(self, t: np.ndarray, phi: np.ndarray, p: np.ndarray,
                 nu_avail: np.ndarray, slack: float = math.nan, nu_lo: float = math.nan,
                 nu_hi: float = math.nan, p_max: float = math.nan,
                 solve_us: float = math.nan) -> None:
        self._arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = (
            t, phi, p, nu_avail)
        self._source: tuple[Planner, float, tuple[float, float], np.ndarray] | None = None
        self._info: tuple[float, float, float, float, float] = (
            slack, nu_lo, nu_hi, p_max, solve_us)

    @classmethod
    def deferred(cls, planner: Planner, t: float, x: tuple[float, float],
                 nu_plan: np.ndarray, slack: float = math.nan, nu_lo: float = math.nan,
                 nu_hi: float = math.nan, p_max: float = math.nan,
                 solve_us: float = math.nan) -> Prediction:
        """The plan ``planner`` makes of a solve at time ``t`` (s) from state ``x`` (rad,
        rad/s) with planned inputs ``nu_plan`` (rad), computed when first read; the scalars
        are in record units (see the class)."""
        plan = cls(_EMPTY, _EMPTY, _EMPTY, _EMPTY, slack, nu_lo, nu_hi, p_max, solve_us)
        plan._arrays, plan._source = None, (planner, t, x, nu_plan)
        return plan

    def _get(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        arrays = self._arrays
        if arrays is None:
            materialize([self])
            arrays = self._arrays
        assert arrays is not None
        return arrays

    @property
    def t(self) -> np.ndarray:
        return self._get()[0]

    @property
    def phi(self) -> np.ndarray:
        return self._get()[1]

    @property
    def p(self) -> np.ndarray:
        return self._get()[2]

    @property
    def nu_avail(self) -> np.ndarray:
        return self._get()[3]

    @property
    def slack(self) -> float:
        return self._info[0]

    @property
    def nu_lo(self) -> float:
        return self._info[1]

    @property
    def nu_hi(self) -> float:
        return self._info[2]

    @property
    def p_max(self) -> float:
        return self._info[3]

    @property
    def solve_us(self) -> float:
        return self._info[4]


def materialize(plans: Sequence[Prediction]) -> None:
    """Compute every deferred plan among ``plans``: one batch per planner.

    Safe against a second thread materializing the same plans meanwhile (the runner's
    recorder and the dashboard both read plans): each source is read once, and a plan's
    arrays are set before its source is dropped.
    """
    groups: dict[int, list[tuple[Prediction, tuple[Planner, float, tuple[float, float],
                                                   np.ndarray]]]] = {}
    for plan in plans:
        source = plan._source
        if plan._arrays is None and source is not None:
            groups.setdefault(id(source[0]), []).append((plan, source))
    for group in groups.values():
        planner = group[0][1][0]
        t = np.array([s[1] for _, s in group])
        x = np.array([s[2] for _, s in group])
        nu = np.array([s[3] for _, s in group])
        tt, phi, p, nu_avail = planner.plans(t, x, nu)
        for i, (plan, _) in enumerate(group):
            plan._arrays = (tt[i], phi[i], p[i], nu_avail[i])
            plan._source = None


@dataclass(frozen=True, slots=True)
class StackView:
    """The history stack right after it changed (a point stored or replaced, or a purge).

    Attributes
    ----------
    phi, p
        Stored states (φ_j deg, p_j deg/s), in slot order.
    newest
        Slot of the point stored last (−1 after a purge).
    replaced
        True if that point replaced an older one (the stack was full).
    lambda_min
        λ_min(Σ_j φ(x_j) φ(x_j)ᵀ) of the stored regressors (0 below full rank).
    """

    phi: tuple[float, ...]
    p: tuple[float, ...]
    newest: int
    replaced: bool
    lambda_min: float


@dataclass(slots=True)
class StepRecord:
    """State of the closed loop at one sample ``t = step · dt``.

    The input fields (``delta``, ``delta_cmd``, ``nu_ad``) are the ones applied over
    ``[t, t + dt)``. Field names equal the export columns; ``W`` and ``W_true`` (m floats
    each, native units) expand to ``W0..W{m-1}`` and ``Wtrue0..Wtrue{m-1}``.
    """

    step: int
    t: float
    phi: float
    p: float
    phi_meas: float
    p_meas: float
    phi_rm: float
    p_rm: float
    r: float
    delta: float
    delta_cmd: float
    nu_ad: float
    W: tuple[float, ...]
    W_true: tuple[float, ...]
    mode: int
    rank: int
    sigma_min: float
    residual: float
    qp_us: float
    delta_min: float
    delta_max: float
    p_max: float
    stack_points: int
    events: tuple[Event, ...] = ()
    prediction: Prediction | None = None
    #: Set on the samples where the history stack changed, else None.
    stack: StackView | None = None
    _row: tuple[float, ...] | None = field(default=None, init=False, repr=False, compare=False)

    def row(self) -> tuple[float, ...]:
        """Values in :data:`COLUMNS` order (built once: the trace and the recorder share it)."""
        row = self._row
        if row is None:
            row = self._row = (
                self.t, self.phi, self.p, self.phi_meas, self.p_meas, self.phi_rm, self.p_rm,
                self.r, self.delta, self.delta_cmd, self.nu_ad, *self.W,
                *self.W_true, float(self.mode), float(self.rank), self.sigma_min,
                self.residual, self.qp_us,
            )
        return row


#: Receives each sealed chunk of a :class:`Trace`: ``{column: array}`` (one float64 array per
#: name of :data:`COLUMNS`, equally long) and the events attached to those samples.
ChunkSink = Callable[[dict[str, np.ndarray], list[Event]], None]

#: Events a streaming trace keeps in :attr:`Trace.events` (its sinks see every one).
MAX_STREAM_EVENTS = 10_000


class Trace:
    """Columns of a run, packed into float64 chunks of ``chunk_rows`` samples.

    With ``keep=True`` the chunks stay in memory (8 bytes per value, 240 bytes per sample)
    and :meth:`columns` joins them. With ``keep=False`` the trace streams: each sealed chunk
    goes to every sink and is dropped, so memory does not grow with the run (only the first
    :data:`MAX_STREAM_EVENTS` events stay in :attr:`events`; the rest are counted in
    ``events_dropped``). Sinks see the chunks in order, the last (partial) one on
    :meth:`flush`.

    Parameters
    ----------
    keep
        Keep the columns for :meth:`columns`.
    sinks
        Called with every chunk (e.g. online metrics, an export writer); an exception raised
        by a sink propagates out of :meth:`append` / :meth:`flush`.
    chunk_rows
        Samples per chunk.
    names
        The column names; None: :data:`COLUMNS`, or the plant's (:func:`columns`) once the
        first record shows its basis length.
    """

    def __init__(self, keep: bool = True, sinks: Sequence[ChunkSink] = (),
                 chunk_rows: int = 8192, names: Sequence[str] | None = None) -> None:
        if chunk_rows < 1:
            raise ValueError("chunk_rows must be at least 1")
        self.names: tuple[str, ...] = COLUMNS if names is None else tuple(names)
        self._fixed = names is not None
        self.keep = keep
        self.sinks: tuple[ChunkSink, ...] = tuple(sinks)
        self.chunk_rows = chunk_rows
        self.events: list[Event] = []
        self.events_dropped = 0
        self._rows: list[tuple[float, ...]] = []
        self._row_events: list[Event] = []
        self._chunks: list[np.ndarray] = []     # (len(COLUMNS), m) each, C order
        self._sealed = 0

    def append(self, record: StepRecord) -> None:
        if not self._fixed:
            self.names = columns(len(record.W))
            self._fixed = True
        self._rows.append(record.row())
        if record.events:
            self._row_events.extend(record.events)
        if len(self._rows) >= self.chunk_rows:
            self._seal()

    def flush(self) -> None:
        """Seal the partial chunk now (hand it to the sinks)."""
        if self._rows or self._row_events:
            self._seal()

    def _seal(self) -> None:
        data = np.ascontiguousarray(
            np.asarray(self._rows, dtype=np.float64).reshape(-1, len(self.names)).T)
        events = self._row_events
        self._rows = []
        self._row_events = []
        self._sealed += data.shape[1]
        if self.keep:
            self._chunks.append(data)
            self.events.extend(events)
        else:
            room = max(MAX_STREAM_EVENTS - len(self.events), 0)
            self.events.extend(events[:room])
            self.events_dropped += max(len(events) - room, 0)
        if self.sinks:
            cols = {name: data[i] for i, name in enumerate(self.names)}
            for sink in self.sinks:
                sink(cols, events)

    def __len__(self) -> int:
        return self._sealed + len(self._rows)

    @property
    def rows(self) -> list[tuple[float, ...]]:
        """The kept samples as row tuples in :attr:`names` order, equal to the records'
        :meth:`StepRecord.row` (a NaN is ``math.nan``, the object the core emits)."""
        data = self.columns()
        table = np.stack([data[c] for c in self.names], axis=1).tolist()
        return [tuple(math.nan if v != v else v for v in row) for row in table]

    def columns(self) -> dict[str, np.ndarray]:
        """One read-only float64 array per name of :attr:`names`.

        Raises
        ------
        ValueError
            If the trace streams (``keep=False``): its columns went to its sinks.
        """
        if not self.keep:
            raise ValueError("this trace streamed its columns to its sinks (keep=False)")
        self.flush()
        if len(self._chunks) != 1:
            joined = (np.concatenate(self._chunks, axis=1) if self._chunks
                      else np.zeros((len(self.names), 0)))
            self._chunks = [joined]
        data = self._chunks[0]
        data.flags.writeable = False
        return {name: data[i] for i, name in enumerate(self.names)}
