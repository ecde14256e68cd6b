"""Small dense linear algebra the core needs, in numpy alone.

scipy.linalg and scipy.signal would cost about a second of import time for three tiny
computations on 2 × 2 and 3 × 3 matrices; the tests check these against scipy.
"""

from __future__ import annotations

import math

import numpy as np


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a degree-18 Taylor polynomial.

    Accurate to a few ulps for the small, moderately scaled matrices used here (ZOH
    discretization of 2-state systems over one sample).
    """
    a = np.asarray(a, dtype=float)
    norm = float(np.abs(a).sum(axis=1).max()) if a.size else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    x = a / (2.0 ** s)
    term = np.eye(a.shape[0])
    out = term.copy()
    for k in range(1, 19):
        term = term @ x / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def solve_lyapunov(a: np.ndarray, q: np.ndarray) -> np.ndarray:
    """P with AᵀP + PA + Q = 0 (continuous Lyapunov equation, eq. 8), via Kronecker form."""
    n = a.shape[0]
    eye = np.eye(n)
    lhs = np.kron(eye, a.T) + np.kron(a.T, eye)
    p = np.linalg.solve(lhs, -np.asarray(q, dtype=float).reshape(-1, order="F"))
    p = p.reshape(n, n, order="F")
    return 0.5 * (p + p.T)


def savgol_derivative_coeffs(half_width: int, order: int, dt: float) -> np.ndarray:
    """Least-squares polynomial (Savitzky–Golay) first-derivative weights at the window centre.

    ``c @ y`` with y the 2h+1 samples in time order (oldest first) is the derivative, at the
    centre sample, of the degree-``order`` polynomial fitted to y.
    """
    tau = np.arange(-half_width, half_width + 1, dtype=float)
    vander = np.vander(tau, order + 1, increasing=True)
    # Row 1 of the pseudo-inverse gives the linear coefficient of the fit.
    return np.linalg.pinv(vander)[1] / dt
