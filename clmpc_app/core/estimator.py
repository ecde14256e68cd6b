"""Derivative estimators: Δ̂ = ẋ̂₂ − ν for the history stack and the switch test (eqs. 10, 11).

The stored data need the model error Δ(x_j) = ṗ_j − δ_j at past samples j. Because Δ̂ is not
needed at the current time, a fixed-lag estimate that uses samples before and after j may
be used (the paper's Remark 1 after Theorem 1 asks for a fixed point smoother).
"""

from __future__ import annotations

import operator
from collections import deque

import numpy as np

from .linalg import savgol_derivative_coeffs
from .params import Params


def savgol_derivative(half_width: int, dt: float, order: int = 3) -> np.ndarray:
    """Coefficients c of the central Savitzky–Golay first derivative, ẏ(t_c) ≈ c · y[window].

    Exact for polynomials of degree ≤ ``order`` (and, the window being symmetric, for degree
    ``order + 1`` when ``order`` is odd). ``c`` applies to samples in time order, oldest first.
    """
    window = 2 * half_width + 1
    order = min(order, window - 1)
    return savgol_derivative_coeffs(half_width, order, dt)


class FixedLagSmoother:
    """Fixed-lag derivative estimate of y = p − ∫δ dt, so that ẏ = Δ(x) (eqs. 38–39).

    Removing the known input integral leaves a smooth signal whose central Savitzky–Golay
    derivative over ±h samples estimates Δ at the sample h steps in the past.

    Parameters
    ----------
    half_width
        h, samples; the estimate lags by h·dt seconds.
    dt
        Sample time, s.
    """

    def __init__(self, half_width: int, dt: float) -> None:
        self.half_width = half_width
        self.lag = half_width
        self.coeffs = savgol_derivative(half_width, dt)
        self._weights = self.coeffs.tolist()
        self._window: deque[float] = deque([0.0] * (2 * half_width + 1),
                                           maxlen=2 * half_width + 1)
        self._n = 0

    def push(self, y: float) -> float | None:
        """Add the newest y; return ẏ at the sample ``lag`` steps back, once defined."""
        window = self._window
        window.append(y)
        self._n += 1
        if self._n < window.maxlen:  # type: ignore[operator]
            return None
        # 21 products: a Python sum beats a numpy call at this size.
        return sum(map(operator.mul, self._weights, window))


class SmootherEstimator:
    """The ``smoother`` estimator: :class:`FixedLagSmoother` on y = p̃ − ∫δ dt.

    :meth:`push` takes the newest measurement and returns, ``lag`` samples late, the
    estimate Δ̂_j together with the measured state of that sample j.
    """

    needs_truth = False

    def __init__(self, half_width: int, dt: float) -> None:
        self.smoother = FixedLagSmoother(half_width, dt)
        self.lag = lag = self.smoother.lag
        # measured states of the last lag+1 samples; [0] is sample k − lag
        self._phi: deque[float] = deque([0.0] * (lag + 1), maxlen=lag + 1)
        self._p: deque[float] = deque([0.0] * (lag + 1), maxlen=lag + 1)

    def push(self, phi_m: float, p_m: float, y: float, truth: float
             ) -> tuple[float, float, float] | None:
        """(Δ̂_j rad/s², φ_j rad, p_j rad/s) of sample j = k − lag, or None before it exists.

        ``y`` is p̃ − ∫δ dt at sample k, rad/s; ``truth`` is ignored.
        """
        hp, hq = self._phi, self._p
        hp.append(phi_m)
        hq.append(p_m)
        dhat = self.smoother.push(y)
        if dhat is None:
            return None
        return dhat, hp[0], hq[0]


class ExactEstimator:
    """The ``exact`` estimator: Δ(x) from the true state and W* (noise-free, no lag), for
    teaching and cross-checks; the regressor is still taken at the measurement."""

    needs_truth = True
    lag = 0

    def push(self, phi_m: float, p_m: float, y: float, truth: float
             ) -> tuple[float, float, float] | None:
        """(Δ, φ̃, p̃) of the current sample; ``truth`` is Δ(x) = W*ᵀφ(x), rad/s²."""
        return truth, phi_m, p_m


Estimator = SmootherEstimator | ExactEstimator


def make_estimator(params: Params) -> Estimator:
    """The estimator that ``adaptive.derivative`` names."""
    if params["adaptive.derivative"] == "exact":
        return ExactEstimator()
    return SmootherEstimator(params["adaptive.smoother_half_width"], params["sim.dt"])
