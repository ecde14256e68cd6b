"""Concurrent learning: the Lyapunov P, the history stack and the derivative estimate.

The update laws themselves (eqs. 9, 10 and 18) are a few lines and live in
:mod:`clmpc_app.simulation`, which owns the weights; this module holds the pieces with state
or enough logic to be tested alone.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_lyapunov
from scipy.signal import savgol_coeffs


def error_dynamics(k: tuple[float, float]) -> np.ndarray:
    """A of the tracking-error dynamics (7): canonical form [[0, 1], [−K₀, −K₁]]."""
    return np.array([[0.0, 1.0], [-k[0], -k[1]]])


def lyapunov_p(k: tuple[float, float], q: tuple[float, float]) -> np.ndarray:
    """P solving AᵀP + PA + Q = 0 (eq. 8) with A from :func:`error_dynamics`, Q = diag(q)."""
    a = error_dynamics(k)
    return solve_continuous_lyapunov(a.T, -np.diag(q))


class HistoryStack:
    """The history stack Z = [φ(x₁), …, φ(x_p)] with its model-error estimates Δ̂_j.

    Recording follows DESIGN.md section 1: until rank m, store a point only if the part of it
    orthogonal to the stored points exceeds ``rank_tol`` of its norm; then append points that
    are novel (‖φ − φ_last‖/‖φ‖ ≥ ``novelty_tol``) up to ``capacity``; then replace by the
    singular-value-maximizing rule of Chowdhary & Johnson (ACC 2011): try the new point in every
    slot and keep the best slot if that raises σ_min(Z).

    Parameters
    ----------
    capacity
        Maximum number of stored points (≥ m).
    m
        Basis dimension.
    rank_tol, novelty_tol
        Thresholds above.
    normalize
        If True, rank and σ_min are judged on unit-norm columns, so that the basis elements'
        different scales (1 against φ³) do not decide which points matter.
    """

    def __init__(self, capacity: int, m: int = 6, rank_tol: float = 0.1,
                 novelty_tol: float = 0.08, normalize: bool = True) -> None:
        if capacity < m:
            raise ValueError(f"capacity {capacity} is below the basis size {m}")
        self.capacity, self.m = capacity, m
        self.rank_tol, self.novelty_tol, self.normalize = rank_tol, novelty_tol, normalize
        self.z = np.zeros((m, capacity))        # raw φ(x_j) columns
        self.zn = np.zeros((m, capacity))       # columns as judged (unit norm if normalize)
        self.dhat = np.zeros(capacity)          # Δ̂_j, rad/s²
        self.purge()

    def purge(self) -> None:
        """Forget every stored point (the data describe a plant that has changed)."""
        self.count = 0
        self.rank = 0
        self.sigma_min = 0.0
        self._basis = np.zeros((self.m, 0))     # orthonormal basis of the stored span
        self._last: np.ndarray | None = None
        self._omega = np.zeros((self.m, self.m))  # Σ zn_j zn_jᵀ

    @property
    def full_rank(self) -> bool:
        return self.rank >= self.m

    def _judged(self, x: np.ndarray) -> np.ndarray:
        if not self.normalize:
            return x
        n = float(np.sqrt(x @ x))
        return x / n if n > 0.0 else x

    def offer(self, x: np.ndarray, dhat: float) -> bool:
        """Consider one point φ(x) with its Δ̂; return True if it was stored."""
        norm = float(np.sqrt(x @ x))
        if norm == 0.0 or not np.isfinite(norm) or not np.isfinite(dhat):
            return False
        v = self._judged(x)
        if self.rank < self.m:
            vn = float(np.sqrt(v @ v))
            resid = v - self._basis @ (self._basis.T @ v)
            rn = float(np.sqrt(resid @ resid))
            if rn <= self.rank_tol * vn:
                return False
            self._basis = np.column_stack((self._basis, resid / rn))
            self._store(self.count, x, v, dhat)
            self.count += 1
            self.rank += 1
            self._update_sigma()
            return True
        last = self._last
        if last is not None and float(np.sqrt(((x - last) ** 2).sum())) < self.novelty_tol * norm:
            return False
        if self.count < self.capacity:
            self._store(self.count, x, v, dhat)
            self.count += 1
            self._update_sigma()
            return True
        return self._replace(x, v, dhat)

    def _store(self, slot: int, x: np.ndarray, v: np.ndarray, dhat: float) -> None:
        if slot < self.count:
            old = self.zn[:, slot]
            self._omega -= np.outer(old, old)
        self.z[:, slot] = x
        self.zn[:, slot] = v
        self.dhat[slot] = dhat
        self._omega += np.outer(v, v)
        self._last = x.copy()

    def _update_sigma(self) -> None:
        if self.rank < self.m:
            self.sigma_min = 0.0
        else:
            lam = float(np.linalg.eigvalsh(self._omega)[0])
            self.sigma_min = float(np.sqrt(max(lam, 0.0)))

    def _replace(self, x: np.ndarray, v: np.ndarray, dhat: float) -> bool:
        zn = self.zn[:, : self.count]
        # Ω_i = Ω − z_i z_iᵀ + v vᵀ for every slot i, one batched eigen-decomposition.
        omegas = (self._omega + np.outer(v, v))[None, :, :] - np.einsum("ik,jk->kij", zn, zn)
        lam_min = np.linalg.eigvalsh(omegas)[:, 0]
        best = int(np.argmax(lam_min))
        candidate = float(np.sqrt(max(lam_min[best], 0.0)))
        if candidate <= self.sigma_min:
            return False
        self._store(best, x, v, dhat)
        self._omega = self.zn[:, : self.count] @ self.zn[:, : self.count].T  # no drift
        self._update_sigma()
        return True

    def sigma_min_of_z(self) -> float:
        """σ_min of the judged Z computed from scratch by SVD (for checks)."""
        if self.count == 0:
            return 0.0
        s = np.linalg.svd(self.zn[:, : self.count], compute_uv=False)
        return float(s[-1]) if self.count >= self.m else 0.0

    def cl_gradient(self, w: np.ndarray) -> np.ndarray:
        """(1/p) Σ_j φ(x_j) ε_j with ε_j = Wᵀφ(x_j) − Δ̂_j (eq. 10); zeros when empty."""
        p = self.count
        if p == 0:
            return np.zeros(self.m)
        z = self.z[:, :p]
        return z @ (w @ z - self.dhat[:p]) / p


def savgol_derivative(half_width: int, dt: float, order: int = 3) -> np.ndarray:
    """Coefficients c of the central Savitzky–Golay first derivative, ẏ(t_c) ≈ c · y[window].

    Exact for polynomials of degree ≤ ``order`` (and, the window being symmetric, for degree
    ``order + 1`` when ``order`` is odd). ``c`` applies to samples in time order, oldest first.
    """
    window = 2 * half_width + 1
    order = min(order, window - 1)
    return savgol_coeffs(window, order, deriv=1, delta=dt, use="dot")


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
        self._buf = np.zeros(2 * half_width + 1)
        self._n = 0

    def push(self, y: float) -> float | None:
        """Add the newest y; return ẏ at the sample ``lag`` steps back, once defined."""
        buf = self._buf
        buf[:-1] = buf[1:]
        buf[-1] = y
        self._n += 1
        if self._n < buf.size:
            return None
        return float(self.coeffs @ buf)
