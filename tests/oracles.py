"""Plain-numpy statements of the paper's equations, independent of the core's fast forms.

The core writes its per-sample arithmetic out on floats; the tests check it against these
direct transcriptions (imported as ``oracles``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def basis(phi: float, p: float) -> np.ndarray:
    """φ(x) = [1, φ, p, |φ|p, |p|p, φ³] of eq. (39), shape (6,)."""
    return np.array((1.0, phi, p, abs(phi) * p, abs(p) * p, phi * phi * phi))


def wing_rock(phi: float, p: float, delta: float, w: np.ndarray) -> tuple[float, float]:
    """Right-hand side of eqs. (38)–(39): (φ̇, ṗ) = (p, δ + W*ᵀφ(x))."""
    return p, delta + float(np.asarray(w) @ basis(phi, p))


def rk4(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, dt: float) -> np.ndarray:
    """One generic RK4 step of ẋ = f(x)."""
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def cl_gradient(z: np.ndarray, dhat: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(1/p) Σ_j φ(x_j) ε_j with ε_j = Wᵀφ(x_j) − Δ̂_j (eq. 10), by an explicit sum."""
    p = z.shape[1]
    if p == 0:
        return np.zeros(z.shape[0])
    return sum(z[:, j] * (w @ z[:, j] - dhat[j]) for j in range(p)) / p


def mpc_predict(mpc, x: np.ndarray, nu_prev: float, du: np.ndarray) -> np.ndarray:
    """X = F x + G ν_avail(k−1) + Φ ΔU for an :class:`IncrementalMPC`, shape (N_p, 2)."""
    return (mpc.f @ np.asarray(x) + mpc.g[:, 0] * nu_prev + mpc.phi @ du).reshape(mpc.np, 2)
