"""What the simulation emits: one :class:`StepRecord` per sample, events, MPC plans.

These types are the contract between the numerical core and its consumers (metrics, export,
the rerun recorder and the dashboard). Every value is in the user's units (DESIGN.md
section 1): angles deg, rates deg/s, δ, δ_cmd and ν_ad deg/s²; weights in native units;
the switch residual in rad/s².
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

#: Export columns (DESIGN.md section 3), in order; ``W*`` and ``Wtrue*`` are 6 columns each.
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


class Prediction:
    """The MPC's plan at one solve on the ideal system (17); read-only.

    Built from its four arrays, or with :meth:`deferred` from a function that computes them on
    first access: a run with no consumer of plans (headless, recording off) never pays for
    them.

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

    __slots__ = ("_arrays", "_compute")

    def __init__(self, t: np.ndarray, phi: np.ndarray, p: np.ndarray,
                 nu_avail: np.ndarray) -> None:
        self._arrays: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = (
            t, phi, p, nu_avail)
        self._compute: Callable[[], tuple[np.ndarray, ...]] | None = None

    @classmethod
    def deferred(cls, compute: Callable[[], tuple[np.ndarray, ...]]) -> Prediction:
        """A plan whose (t, phi, p, nu_avail) ``compute()`` returns when first read."""
        plan = cls(_EMPTY, _EMPTY, _EMPTY, _EMPTY)
        plan._arrays, plan._compute = None, compute
        return plan

    def _get(self) -> tuple[np.ndarray, ...]:
        arrays = self._arrays
        if arrays is None:
            assert self._compute is not None
            arrays = self._arrays = self._compute()  # type: ignore[assignment]
        return arrays  # type: ignore[return-value]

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

    def row(self) -> tuple[float, ...]:
        """Values in :data:`COLUMNS` order."""
        return (
            self.t, self.phi, self.p, self.phi_meas, self.p_meas, self.phi_rm, self.p_rm,
            self.r, self.delta, self.delta_cmd, self.nu_ad, *self.W,
            *self.W_true, float(self.mode), float(self.rank), self.sigma_min,
            self.residual, self.qp_us,
        )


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
