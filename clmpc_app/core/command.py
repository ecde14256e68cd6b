"""Command signals r(t): the pilot input of sec. 5 (steps) or a swept sine.

Commands are in radians here; presets give them in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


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
