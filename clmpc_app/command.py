"""Command signals r(t) and the second-order reference model (eq. 5).

Commands are in radians here; presets give them in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .linalg import expm


@dataclass(frozen=True, slots=True)
class Chirp:
    """Swept sine A·sin(2π(f0·τ + (f1 − f0)·τ²/(2(t_end − t_start)))), τ = t − t_start.

    Attributes
    ----------
    amplitude
        rad.
    f0, f1
        Start and end frequency, Hz.
    t_start, t_end
        Active on [t_start, t_end), s.
    """

    amplitude: float
    f0: float
    f1: float
    t_start: float
    t_end: float

    def __call__(self, t: np.ndarray) -> np.ndarray:
        tau = t - self.t_start
        span = self.t_end - self.t_start
        phase = 2.0 * math.pi * (self.f0 * tau + (self.f1 - self.f0) * tau * tau / (2.0 * span))
        active = (t >= self.t_start) & (t < self.t_end)
        return np.where(active, self.amplitude * np.sin(phase), 0.0)


def command_signal(t: np.ndarray, segments: Sequence[tuple[float, float, float]],
                   chirp: Chirp | None = None) -> np.ndarray:
    """Sample r(t): the chirp (if any), overridden by every active segment [t0, t1).

    Parameters
    ----------
    t
        Sample times, s.
    segments
        (t0 s, t1 s, value rad) steps; a later segment wins where two overlap.
    chirp
        Optional swept sine underneath the segments.

    Returns
    -------
    numpy.ndarray
        r at each time, rad.
    """
    t = np.asarray(t, dtype=float)
    r = chirp(t) if chirp is not None else np.zeros_like(t)
    # Half a sample of tolerance so that a step at 5.0 s starts at the sample t = 5.0 s even
    # when k·dt lands at 4.999999999.
    eps = 1e-9
    for t0, t1, value in segments:
        r = np.where((t >= t0 - eps) & (t < t1 - eps), value, r)
    return r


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
        self.set_dynamics(wn, zeta)

    def set_dynamics(self, wn: float, zeta: float) -> None:
        """Change ω_n and ζ (live); recomputes the exact discretization."""
        self.wn, self.zeta = wn, zeta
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
