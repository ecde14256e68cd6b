"""The switch test of eq. (11) as docs/paper-reading.md reads it, with dwell and switch back.

Over a moving window the supervisor keeps the residuals ε = Wᵀφ(x_j) − Δ̂_j (rad/s²) and the
state norms ‖x_j‖ (deg, deg/s combined). It proposes

- a switch to MPC when the window is full, its RMS residual is ≤ ε_tol, every sample in it has
  ‖x‖ ≥ x_min (excitation gate: at rest the test only checks W₀), the history stack has full
  rank and the dwell time has passed since the last switch;
- a switch back when in MPC the RMS residual exceeds ε_back (no excitation gate) and the
  dwell time has passed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from .params import Params
from .records import MODE_ADAPTIVE, MODE_MPC

Decision = Literal["to_mpc", "back"] | None


@dataclass(frozen=True, slots=True)
class SwitchSettings:
    """Thresholds of the switch test (preset section ``[switch]``), all live-tunable: a
    change replaces :attr:`Supervisor.settings`.

    Attributes
    ----------
    eps_tol, eps_back
        rad/s².
    x_min
        Excitation gate on ‖x‖, deg (and deg/s).
    dwell
        s.
    """

    enabled: bool = True
    eps_tol: float = 0.03
    x_min: float = 5.0
    dwell: float = 2.0
    switch_back: bool = True
    eps_back: float = 0.5

    @classmethod
    def from_params(cls, params: Params) -> SwitchSettings:
        """The ``[switch]`` values; the switch is only enabled for the ``clmpc`` controller."""
        return cls(enabled=params["switch.enabled"] and params["controller"] == "clmpc",
                   eps_tol=params["switch.eps_tol"], x_min=params["switch.x_min"],
                   dwell=params["switch.dwell"], switch_back=params["switch.switch_back"],
                   eps_back=params["switch.eps_back"])


class Supervisor:
    """Window statistics and the mode decision.

    Parameters
    ----------
    window_samples
        Number of residual samples in the window.
    settings
        Thresholds; replace the attribute between steps to retune.
    """

    def __init__(self, window_samples: int, settings: SwitchSettings) -> None:
        self.n = max(2, int(window_samples))
        self.settings = settings
        self.mode = MODE_ADAPTIVE
        self.last_switch_t = -math.inf
        self._res2 = [0.0] * self.n
        self._low = [False] * self.n
        self._i = 0
        self._filled = 0
        self._sum = 0.0
        self._low_count = 0
        #: Window RMS residual, rad/s²; NaN until the window is full.
        self.rms = math.nan

    def push(self, residual: float, x_norm: float) -> None:
        """Add one residual (rad/s²) and the state norm of the same sample (deg)."""
        i = self._i
        r2 = residual * residual
        low = x_norm < self.settings.x_min
        if self._filled == self.n:
            self._sum -= self._res2[i]
            self._low_count -= self._low[i]
        else:
            self._filled += 1
        self._res2[i] = r2
        self._low[i] = low
        self._sum += r2
        self._low_count += low
        i += 1
        if i == self.n:  # refresh the running sum once per window: no drift
            i = 0
            self._sum = math.fsum(self._res2)
        self._i = i
        if self._filled == self.n:
            self.rms = math.sqrt(max(self._sum, 0.0) / self.n)

    @property
    def ready(self) -> bool:
        return self._filled == self.n

    @property
    def excited(self) -> bool:
        """True when every sample in the window passed the excitation gate."""
        return self.ready and self._low_count == 0

    def decide(self, t: float, full_rank: bool) -> Decision:
        """Mode change proposed at time ``t`` (s), or None; applying it is the caller's job."""
        s = self.settings
        if self._filled < self.n or t - self.last_switch_t < s.dwell - 1e-9:
            return None
        rms = self.rms
        if self.mode == MODE_ADAPTIVE:
            if s.enabled and full_rank and self._low_count == 0 and rms <= s.eps_tol:
                return "to_mpc"
        elif s.switch_back and rms > s.eps_back:
            return "back"
        return None

    def commit(self, decision: Decision, t: float) -> None:
        """Record that ``decision`` was applied at ``t``."""
        if decision == "to_mpc":
            self.mode = MODE_MPC
        elif decision == "back":
            self.mode = MODE_ADAPTIVE
        else:
            return
        self.last_switch_t = t
