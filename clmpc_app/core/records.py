"""What the simulation emits: one :class:`StepRecord` per sample, events, MPC plans.

These types are the contract between the numerical core and its consumers (metrics, export,
the rerun recorder and the dashboard). Every value is in the user's units
(docs/paper-reading.md): angles deg, rates deg/s, δ, δ_cmd and ν_ad deg/s²; weights in
native units; the switch residual in rad/s².
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

#: Export columns (docs/contracts.md), in order; ``W*`` and ``Wtrue*`` are 6 columns each.
COLUMNS: tuple[str, ...] = (
    "t", "phi", "p", "phi_meas", "p_meas", "phi_rm", "p_rm", "r", "delta", "delta_cmd",
    "nu_ad", *(f"W{i}" for i in range(6)), *(f"Wtrue{i}" for i in range(6)),
    "mode", "rank", "sigma_min", "residual", "qp_us",
)

_EMPTY = np.zeros(0)

MODE_ADAPTIVE = 0
MODE_MPC = 1
MODE_NAMES = {MODE_ADAPTIVE: "adaptive", MODE_MPC: "MPC"}

EventKind = Literal[
    "switch_to_mpc", "switch_back", "plant_change", "preset_load", "param_change",
    "qp_failure", "divergence", "error", "info",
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
    pays for them, and :func:`materialize` computes a batch of them in one product.

    Attributes
    ----------
    t
        Absolute times of the predicted samples, s (N_p values, first is t + Δt_MPC).
    phi
        Predicted roll angle, deg.
    p
        Predicted roll rate, deg/s.
    nu_avail
        Planned available pseudo-control, deg (the command-like input of (17)).
    """

    __slots__ = ("_arrays", "_source")

    def __init__(self, t: np.ndarray, phi: np.ndarray, p: np.ndarray,
                 nu_avail: np.ndarray) -> None:
        self._arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = (
            t, phi, p, nu_avail)
        self._source: tuple[Planner, float, tuple[float, float], np.ndarray] | None = None

    @classmethod
    def deferred(cls, planner: Planner, t: float, x: tuple[float, float],
                 nu_plan: np.ndarray) -> Prediction:
        """The plan ``planner`` makes of a solve at time ``t`` (s) from state ``x`` (rad,
        rad/s) with planned inputs ``nu_plan`` (rad), computed when first read."""
        plan = cls(_EMPTY, _EMPTY, _EMPTY, _EMPTY)
        plan._arrays, plan._source = None, (planner, t, x, nu_plan)
        return plan

    def _get(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if self._arrays is None:
            materialize([self])
        assert self._arrays is not None
        return self._arrays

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


def materialize(plans: Sequence[Prediction]) -> None:
    """Compute every deferred plan among ``plans``: one batch per planner."""
    groups: dict[int, list[Prediction]] = {}
    for plan in plans:
        if plan._arrays is None and plan._source is not None:
            groups.setdefault(id(plan._source[0]), []).append(plan)
    for group in groups.values():
        sources = [plan._source for plan in group]
        planner = sources[0][0]  # type: ignore[index]
        t = np.array([s[1] for s in sources])  # type: ignore[index]
        x = np.array([s[2] for s in sources])  # type: ignore[index]
        nu = np.array([s[3] for s in sources])  # type: ignore[index]
        tt, phi, p, nu_avail = planner.plans(t, x, nu)
        for i, plan in enumerate(group):
            plan._arrays = (tt[i], phi[i], p[i], nu_avail[i])
            plan._source = None


@dataclass(slots=True)
class StepRecord:
    """State of the closed loop at one sample ``t = step · dt``.

    The input fields (``delta``, ``delta_cmd``, ``nu_ad``) are the ones applied over
    ``[t, t + dt)``. Field names equal the export columns; ``W`` and ``W_true`` (6 floats
    each, native units) expand to ``W0..W5`` and ``Wtrue0..Wtrue5``.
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


@dataclass(slots=True)
class Trace:
    """Columns of a run: a growing list of rows turned into arrays on demand."""

    rows: list[tuple[float, ...]] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)

    def append(self, record: StepRecord) -> None:
        self.rows.append(record.row())
        self.events.extend(record.events)

    def __len__(self) -> int:
        return len(self.rows)

    def columns(self) -> dict[str, np.ndarray]:
        """One float64 array per name of :data:`COLUMNS`."""
        data = np.asarray(self.rows, dtype=np.float64).reshape(-1, len(COLUMNS))
        return {name: data[:, i].copy() for i, name in enumerate(COLUMNS)}
