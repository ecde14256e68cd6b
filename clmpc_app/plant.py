"""Wing-rock roll dynamics (eqs. 38–39), the uncertainty basis and the RK4 integrator.

Pure functions on Python floats: the plant has two states, and scalar arithmetic is several
times faster than numpy for vectors this short.

All quantities are in radians: φ rad, p rad/s, δ rad/s².
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

N_BASIS = 6


def basis(phi: float, p: float) -> np.ndarray:
    """Uncertainty basis φ(x) = [1, φ, p, |φ|p, |p|p, φ³] of eq. (39).

    Parameters
    ----------
    phi
        Roll angle, rad.
    p
        Roll rate, rad/s.

    Returns
    -------
    numpy.ndarray
        Shape (6,).
    """
    return np.array((1.0, phi, p, abs(phi) * p, abs(p) * p, phi * phi * phi))


def basis_tuple(phi: float, p: float) -> tuple[float, float, float, float, float, float]:
    """:func:`basis` as a tuple of floats (for per-sample scalar code)."""
    return 1.0, phi, p, abs(phi) * p, abs(p) * p, phi * phi * phi


def dot6(w: Sequence[float], b: Sequence[float]) -> float:
    """wᵀb for two 6-sequences of floats."""
    w0, w1, w2, w3, w4, w5 = w
    b0, b1, b2, b3, b4, b5 = b
    return w0 * b0 + w1 * b1 + w2 * b2 + w3 * b3 + w4 * b4 + w5 * b5


def uncertainty(phi: float, p: float, w: Sequence[float]) -> float:
    """Modelling error Δ(x) = W*ᵀφ(x) of eq. (39), rad/s²."""
    return (w[0] + w[1] * phi + w[2] * p + w[3] * abs(phi) * p + w[4] * abs(p) * p
            + w[5] * phi * phi * phi)


def wing_rock(phi: float, p: float, delta: float, w: Sequence[float]) -> tuple[float, float]:
    """Right-hand side of eqs. (38)–(39): (φ̇, ṗ) = (p, δ + Δ(x)).

    Parameters
    ----------
    phi, p
        State, rad and rad/s.
    delta
        Aileron input, rad/s².
    w
        True weights W* (6 values, radian units).
    """
    return p, delta + uncertainty(phi, p, w)


def rk4_step(phi: float, p: float, delta: float, w: Sequence[float], dt: float
             ) -> tuple[float, float]:
    """Advance the wing-rock plant by ``dt`` seconds with classic RK4, δ held over the step.

    The four evaluations of ṗ = δ + Δ(x) are written out on floats (this runs every sample,
    and a function call per evaluation would double its cost); :func:`wing_rock` is the same
    right-hand side, and the tests check one against the other.
    """
    w0, w1, w2, w3, w4, w5 = w
    c = delta + w0
    h = 0.5 * dt
    f, q = phi, p
    k1 = c + w1 * f + w2 * q + w3 * abs(f) * q + w4 * abs(q) * q + w5 * f * f * f
    f, q2 = phi + h * p, p + h * k1
    k2 = c + w1 * f + w2 * q2 + w3 * abs(f) * q2 + w4 * abs(q2) * q2 + w5 * f * f * f
    f, q3 = phi + h * q2, p + h * k2
    k3 = c + w1 * f + w2 * q3 + w3 * abs(f) * q3 + w4 * abs(q3) * q3 + w5 * f * f * f
    f, q4 = phi + dt * q3, p + dt * k3
    k4 = c + w1 * f + w2 * q4 + w3 * abs(f) * q4 + w4 * abs(q4) * q4 + w5 * f * f * f
    s = dt / 6.0
    return (phi + s * (p + 2.0 * q2 + 2.0 * q3 + q4),
            p + s * (k1 + 2.0 * k2 + 2.0 * k3 + k4))


def rk4(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, dt: float) -> np.ndarray:
    """One generic RK4 step of ẋ = f(x) (used by tests to check the order of accuracy)."""
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
