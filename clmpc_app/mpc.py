"""Condensed incremental MPC on the ideal feedback-linearized system (17), solved by OSQP.

Decision variables z = [ΔU (N_c values), s]. With ν_avail held after the control horizon the
predicted states are (DESIGN.md section 1, replacing the paper's mixed eq. 30)

    X = F x(k) + G ν_avail(k−1) + Φ ΔU,    F_i = A^i,  G_i = Σ_{j<i} A^j B,  Φ_{i,m} = G_{i−m},

and the cost is q_φ Σ(r − φ_i)² + r_Δu Σ ΔU² + ρ s² + ρ_lin s (eq. 35 on φ only). Constraints:
the input bounds of eq. (14), recomputed every step and held over the horizon, on
ν_avail(k−1) + cumsum(ΔU) (eq. 31), and |p_i| ≤ (1 − back-off)·p_max + s (eq. 33, softened).

P and A never change, so OSQP is set up (and factorizes) once; each solve only updates q, l
and u. Units: rad, rad/s and rad/s² (ν_avail is in rad: K_B ν_avail is an acceleration).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import osqp
from scipy import sparse
from scipy.linalg import expm

_SOLVED = 1  # osqp.SolverStatus.OSQP_SOLVED


def discretize(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization (A_d, B_d) of ẋ = Ax + Bu (eq. 27)."""
    n, m = b.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a
    big[:n, n:] = b
    e = expm(big * dt)
    return e[:n, :n], e[:n, n:]


def prediction_matrices(ad: np.ndarray, bd: np.ndarray, np_: int, nc: int
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F (N_p·n × n), G (N_p·n × 1), Φ (N_p·n × N_c) for the held-input incremental form."""
    n = ad.shape[0]
    powers = [np.eye(n)]
    for _ in range(np_):
        powers.append(ad @ powers[-1])
    g = [np.zeros((n, 1))]
    for i in range(np_):
        g.append(g[-1] + powers[i] @ bd)
    f = np.vstack(powers[1:])
    gmat = np.vstack(g[1:])
    phi = np.zeros((np_ * n, nc))
    for i in range(1, np_ + 1):
        for m in range(min(i, nc)):
            phi[(i - 1) * n:i * n, m] = g[i - m][:, 0]
    return f, gmat, phi


@dataclass(frozen=True, slots=True)
class MPCSettings:
    """Tuning of :class:`IncrementalMPC` (DESIGN.md section 3, preset section ``[mpc]``)."""

    dt: float = 0.05
    horizon: int = 30
    control_horizon: int = 10
    q_phi: float = 1.0
    r_du: float = 0.01
    slack_quadratic: float = 1e4
    slack_linear: float = 1e3
    eps: float = 1e-5
    max_iter: int = 4000


@dataclass(slots=True)
class MPCSolution:
    """Outcome of one solve.

    Attributes
    ----------
    ok
        True if OSQP reported "solved"; otherwise ``du`` is zeros and must not be applied.
    status
        OSQP's status text.
    du
        ΔU, rad.
    slack
        s, rad/s.
    iterations
        ADMM iterations.
    solve_us
        Wall time of update + solve, µs.
    """

    ok: bool
    status: str
    du: np.ndarray
    slack: float
    iterations: int
    solve_us: float


class IncrementalMPC:
    """The MPC of section 4 with one OSQP workspace.

    Parameters
    ----------
    a_m, b_m
        Ideal system (17), continuous time, shapes (2, 2) and (2, 1).
    settings
        Horizons, weights and solver tolerances.
    """

    def __init__(self, a_m: np.ndarray, b_m: np.ndarray, settings: MPCSettings) -> None:
        self.settings = s = settings
        self.a_m, self.b_m = np.asarray(a_m, float), np.asarray(b_m, float).reshape(2, 1)
        self.ad, self.bd = discretize(self.a_m, self.b_m, s.dt)
        np_, nc = s.horizon, s.control_horizon
        self.np, self.nc = np_, nc
        f, g, phi = prediction_matrices(self.ad, self.bd, np_, nc)
        self.f, self.g, self.phi = f, g, phi
        self.f_phi, self.g_phi, self.phi_phi = f[0::2], g[0::2, 0], phi[0::2]
        self.f_p, self.g_p, self.phi_p = f[1::2], g[1::2, 0], phi[1::2]
        nz = nc + 1
        h = np.zeros((nz, nz))
        h[:nc, :nc] = 2.0 * (s.q_phi * self.phi_phi.T @ self.phi_phi + s.r_du * np.eye(nc))
        h[nc, nc] = 2.0 * s.slack_quadratic
        self.hessian = h
        a = np.zeros((nc + 2 * np_ + 1, nz))
        a[:nc, :nc] = np.tril(np.ones((nc, nc)))        # M2: cumulative ΔU
        a[nc:nc + np_, :nc] = self.phi_p
        a[nc:nc + np_, nc] = -1.0                        # p_i − s ≤ p̄
        a[nc + np_:nc + 2 * np_, :nc] = self.phi_p
        a[nc + np_:nc + 2 * np_, nc] = 1.0               # p_i + s ≥ −p̄
        a[-1, nc] = 1.0                                  # s ≥ 0
        self.constraints = a
        self._l = np.full(a.shape[0], -np.inf)
        self._u = np.full(a.shape[0], np.inf)
        self._l[-1] = 0.0
        self._q = np.zeros(nz)
        self._q[nc] = s.slack_linear
        self._rhs_phi = 2.0 * s.q_phi * self.phi_phi.T     # q_u = −rhs_phi · (R − free_φ)
        self.solver = osqp.OSQP()
        self.solver.setup(
            sparse.csc_matrix(np.triu(h)), self._q.copy(), sparse.csc_matrix(a),
            self._l.copy(), self._u.copy(),
            eps_abs=s.eps, eps_rel=s.eps, max_iter=s.max_iter, polishing=True,
            warm_starting=True, verbose=False, check_termination=5,
        )
        self.solves = 0
        self.failures = 0

    def free_response(self, x: np.ndarray, nu_prev: float) -> np.ndarray:
        """Predicted states (N_p·n) with ΔU = 0."""
        return self.f @ x + self.g[:, 0] * nu_prev

    def solve(self, x: np.ndarray, nu_prev: float, r: float, nu_lo: float, nu_hi: float,
              p_bound: float) -> MPCSolution:
        """Plan ΔU from state ``x`` (rad, rad/s) towards command ``r`` (rad).

        Parameters
        ----------
        x
            Current state, shape (2,).
        nu_prev
            ν_avail(k−1), rad.
        r
            Command held over the horizon, rad.
        nu_lo, nu_hi
            Input bounds on ν_avail from eq. (14), rad.
        p_bound
            Planned roll-rate bound (already backed off), rad/s.
        """
        nc = self.nc
        t0 = time.perf_counter()
        q, lo, hi = self.qp_vectors(x, nu_prev, r, nu_lo, nu_hi, p_bound)
        self.solver.update(q=q, l=lo, u=hi)
        res = self.solver.solve(raise_error=False)
        us = (time.perf_counter() - t0) * 1e6
        self.solves += 1
        info = res.info
        ok = info.status_val == _SOLVED and res.x is not None and bool(np.all(np.isfinite(res.x)))
        if not ok:
            self.failures += 1
            return MPCSolution(False, str(info.status), np.zeros(nc), 0.0, int(info.iter), us)
        return MPCSolution(True, str(info.status), res.x[:nc].copy(), float(res.x[nc]),
                           int(info.iter), us)

    def qp_vectors(self, x: np.ndarray, nu_prev: float, r: float, nu_lo: float, nu_hi: float,
                   p_bound: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, l and u of the QP ½zᵀPz + qᵀz s.t. l ≤ Az ≤ u for one solve (arguments as
        :meth:`solve`); P is :attr:`hessian` and A is :attr:`constraints`."""
        nc, np_ = self.nc, self.np
        free_phi = self.f_phi @ x + self.g_phi * nu_prev
        free_p = self.f_p @ x + self.g_p * nu_prev
        q = self._q
        q[:nc] = -(self._rhs_phi @ (r - free_phi))
        lo, hi = self._l, self._u
        lo[:nc] = nu_lo - nu_prev
        hi[:nc] = nu_hi - nu_prev
        hi[nc:nc + np_] = p_bound - free_p
        lo[nc + np_:nc + 2 * np_] = -p_bound - free_p
        return q, lo, hi

    def predict(self, x: np.ndarray, nu_prev: float, du: np.ndarray) -> np.ndarray:
        """Predicted states of (17), shape (N_p, 2), for a plan ``du``."""
        return (self.free_response(x, nu_prev) + self.phi @ du).reshape(self.np, 2)
