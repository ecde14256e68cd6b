"""The second-order reference model of eq. (5): the desired closed-loop roll response.

ẍ_rm = ω_n²(r − φ_rm) − 2ζω_n p_rm, discretized exactly (zero-order hold on r). Its
acceleration ν_rm is the feed-forward of the adaptive control law (eq. 6).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .linalg import expm
from .params import Params


@dataclass(frozen=True, slots=True)
class ReferenceModelSettings:
    """Preset section ``[reference_model]``.

    Attributes
    ----------
    wn
        Natural frequency ω_n, rad/s.
    zeta
        Damping ratio ζ.
    """

    wn: float
    zeta: float

    @classmethod
    def from_params(cls, params: Params) -> ReferenceModelSettings:
        return cls(wn=params["reference_model.wn"], zeta=params["reference_model.zeta"])


class ReferenceModel:
    """Second-order reference model ẍ_rm = ω_n²(r − φ_rm) − 2ζω_n p_rm (eq. 5).

    Discretized exactly (zero-order hold on r) at the simulation step.

    Parameters
    ----------
    wn
        Natural frequency, rad/s.
    zeta
        Damping ratio.
    dt
        Step, s.
    """

    def __init__(self, wn: float, zeta: float, dt: float) -> None:
        self.dt = dt
        self.phi = 0.0
        self.p = 0.0
        self.wn, self.zeta = wn, zeta
        self._discretize()

    def retune(self, settings: ReferenceModelSettings) -> None:
        """Change ω_n and ζ (live); recomputes the exact discretization if they differ."""
        if (settings.wn, settings.zeta) != (self.wn, self.zeta):
            self.wn, self.zeta = settings.wn, settings.zeta
            self._discretize()

    def _discretize(self) -> None:
        wn, zeta = self.wn, self.zeta
        a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
        m = np.zeros((3, 3))
        m[:2, :2] = a
        m[1, 2] = wn * wn
        e = expm(m * self.dt)
        self._ad = tuple(map(float, e[:2, :2].ravel()))
        self._bd = (float(e[0, 2]), float(e[1, 2]))

    def reset(self, phi: float, p: float) -> None:
        self.phi, self.p = phi, p

    def accel(self, r: float) -> float:
        """ν_rm, the model's acceleration at its current state, rad/s²."""
        return self.wn * self.wn * (r - self.phi) - 2.0 * self.zeta * self.wn * self.p

    def step(self, r: float) -> None:
        """Advance one step with r held."""
        a00, a01, a10, a11 = self._ad
        phi, p = self.phi, self.p
        self.phi = a00 * phi + a01 * p + self._bd[0] * r
        self.p = a10 * phi + a11 * p + self._bd[1] * r
