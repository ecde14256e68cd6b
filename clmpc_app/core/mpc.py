"""Condensed incremental MPC on the ideal feedback-linearized system (17), solved by OSQP.

Decision variables z = [ΔU (N_c values), s]. With ν_avail held after the control horizon the
predicted states are (docs/paper-reading.md, replacing the paper's mixed eq. 30)

    X = F x(k) + G ν_avail(k−1) + Φ ΔU,    F_i = A^i,  G_i = Σ_{j<i} A^j B,  Φ_{i,m} = G_{i−m},

and the cost is q_φ Σ(r − φ_i)² + r_Δu Σ ΔU² + ρ s² + ρ_lin s (eq. 35 on φ only). Constraints:
the input bounds of eq. (14), recomputed every step and held over the horizon, on
ν_avail(k−1) + cumsum(ΔU) (eq. 31), and |p_i| ≤ (1 − back-off)·p_max + s (eq. 33, softened).

P and A never change, so OSQP is set up (and factorizes) once; each solve only updates q, l
and u. Units: rad, rad/s and rad/s² (ν_avail is in rad: K_B ν_avail is an acceleration).

Solver coordinates. The incremental problem above is what is posed (:attr:`hessian`,
:attr:`constraints`, :meth:`IncrementalMPC.qp_vectors`); OSQP receives it after the exact,
invertible change of variables U = ν_avail(k−1) + M2 ΔU (the planned inputs themselves). With
D = M2⁻¹ (first differences) the prediction becomes X = F x + Φ D U, the ΔU penalty
r_Δu ‖D U − e₁ ν_avail(k−1)‖², and the input constraints (31) turn from cumulative sums into
simple bounds. The optimum is the same point (ΔU = D U − e₁ ν_avail(k−1) is recovered
exactly), but ADMM needs about 3× fewer iterations on the paper run because the cumulative-sum
rows M2 are badly conditioned (bench/bench_mpc.py measures both).
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import osqp
from scipy import sparse

from .linalg import expm
from .params import Params

_SOLVED = 1  # osqp.SolverStatus.OSQP_SOLVED
_SIGINT = 10  # osqp.SolverStatus.OSQP_SIGINT: a Ctrl-C arrived during the solve
_SIGINT_SET = {signal.SIGINT}
_MASKABLE = hasattr(signal, "pthread_sigmask")
_INF = 1e30  # OSQP_INFTY: osqp treats bounds beyond it as infinite
RETRY_ITER_FACTOR = 10  # a failed solve is retried cold with this many times max_iter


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
    """Tuning of :class:`IncrementalMPC` (docs/contracts.md, preset section ``[mpc]``)."""

    dt: float = 0.05
    horizon: int = 30
    control_horizon: int = 10
    q_phi: float = 1.0
    r_du: float = 0.01
    slack_quadratic: float = 1e4
    slack_linear: float = 1e3
    eps: float = 1e-5
    max_iter: int = 4000

    @classmethod
    def from_params(cls, params: Params) -> MPCSettings:
        return cls(dt=params["mpc.dt"], horizon=params["mpc.horizon"],
                   control_horizon=params["mpc.control_horizon"], q_phi=params["mpc.q_phi"],
                   r_du=params["mpc.r_du"], slack_quadratic=params["mpc.slack_quadratic"],
                   slack_linear=params["mpc.slack_linear"], eps=params["mpc.eps"],
                   max_iter=params["mpc.max_iter"])


@dataclass(slots=True)
class MPCSolution:
    """Outcome of one solve.

    Attributes
    ----------
    ok
        True if OSQP reported "solved"; otherwise the plan holds ν_avail(k−1) (ΔU = 0) and
        must not be applied.
    status
        OSQP's status text.
    nu_prev
        ν_avail(k−1) the plan starts from, rad.
    nu_plan
        The planned ν_avail(k … k+N_c−1) = ν_avail(k−1) + cumsum(ΔU), rad.
    slack
        s, rad/s.
    iterations
        ADMM iterations (of both attempts when retried).
    solve_us
        Wall time of update + solve (+ retry), µs.
    retried
        True if the first attempt failed and the QP was solved again from a cold start
        (:meth:`IncrementalMPC._retry`); ``ok`` is the outcome of the retry.
    """

    ok: bool
    status: str
    nu_prev: float
    nu_plan: np.ndarray
    slack: float
    iterations: int
    solve_us: float
    retried: bool = False

    @property
    def du(self) -> np.ndarray:
        """ΔU, rad: the first differences of the plan."""
        return np.diff(self.nu_plan, prepend=self.nu_prev)


class IncrementalMPC:
    """The MPC of section 4 with one OSQP workspace.

    Parameters
    ----------
    a_m, b_m
        Ideal system (17), continuous time, shapes (2, 2) and (2, 1).
    settings
        Horizons, weights and solver tolerances.
    coordinates
        "input" (default): OSQP works on U, see the module docstring; "increment": OSQP works
        on ΔU directly (kept for the benchmark that compares the two).
    """

    def __init__(self, a_m: np.ndarray, b_m: np.ndarray, settings: MPCSettings,
                 coordinates: str = "input") -> None:
        self.settings = s = settings
        self.coordinates = coordinates
        self.a_m, self.b_m = np.asarray(a_m, float), np.asarray(b_m, float).reshape(2, 1)
        self.ad, self.bd = discretize(self.a_m, self.b_m, s.dt)
        np_, nc = s.horizon, s.control_horizon
        self.np, self.nc = np_, nc
        f, g, phi = prediction_matrices(self.ad, self.bd, np_, nc)
        self.f, self.g, self.phi = f, g, phi
        self.f_phi, self.g_phi, self.phi_phi = f[0::2], g[0::2, 0], phi[0::2]
        self.f_p, self.g_p, self.phi_p = f[1::2], g[1::2, 0], phi[1::2]
        self.hessian, self.constraints = self._incremental_qp(self.phi_phi, self.phi_p,
                                                              np.tril(np.ones((nc, nc))))
        nrow = self.constraints.shape[0]
        self._l = np.full(nrow, -_INF)
        self._u = np.full(nrow, _INF)
        self._l[-1] = 0.0
        self._q = np.zeros(nc + 1)
        self._q[nc] = s.slack_linear
        self._rhs_phi = 2.0 * s.q_phi * self.phi_phi.T     # q_ΔU = −rhs_phi · (R − free_φ)

        diff = np.eye(nc) - np.eye(nc, k=-1)               # D = M2⁻¹: ΔU = D U − e₁ ν(k−1)
        self._plan_map = np.hstack((f, phi @ diff))         # X = [F | Φ D] (x, U)
        self.t_ahead = s.dt * np.arange(1, np_ + 1)         # times of X after the solve, s
        self._sq = self._q.copy()
        self._sl, self._su = self._l.copy(), self._u.copy()
        if coordinates == "input":
            self._psi_phi = self.phi_phi @ diff            # X_φ = F_φ x + Ψ_φ U
            self._psi_p = self.phi_p @ diff
            h, a = self._incremental_qp(self._psi_phi, self._psi_p, np.eye(nc), diff)
            self._rhs_u = 2.0 * s.q_phi * self._psi_phi.T
            self._r_e1 = 2.0 * s.r_du * diff[0]            # 2 r_Δu Dᵀe₁
            self._map = self._affine_map()
            self._arg = np.ones(8)                         # (x₀, x₁, r, ν, lo, hi, p̄, 1)
            nz, nrow = nc + 1, nc + 2 * np_ + 1
            self._buf = np.zeros(nz + 2 * nrow)
            self._views = (self._buf[:nz], self._buf[nz:nz + nrow], self._buf[nz + nrow:])
        elif coordinates == "increment":
            h, a = self.hessian, self.constraints
        else:
            raise ValueError(f"unknown coordinates {coordinates!r}")
        q_setup = np.zeros(nc + 1)  # OSQP's cost scaling looks at q at setup: keep ρ_lin out
        self.solver = osqp.OSQP()
        self.solver.setup(
            sparse.csc_matrix(np.triu(h)), q_setup, sparse.csc_matrix(a), self._sl, self._su,
            eps_abs=s.eps, eps_rel=s.eps, max_iter=s.max_iter, polishing=True,
            warm_starting=True, verbose=False, check_termination=5,
        )
        # osqp's public update()/solve() wrap every call in Python bookkeeping (infinity
        # clipping, a namespace of every info field) that costs more than the solve itself
        # here; the extension object underneath takes the same calls directly.
        self._fast = getattr(self.solver, "_solver", None)
        self.solves = 0
        self.failures = 0
        self.retries = 0
        self.last_args: tuple[Sequence[float], float, float, float, float, float] | None = None

    def _incremental_qp(self, cost_rows: np.ndarray, rate_rows: np.ndarray,
                        input_rows: np.ndarray, penalty: np.ndarray | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Hessian and constraint matrix over z = [v, s] for prediction rows of v."""
        s, nc, np_ = self.settings, self.nc, self.np
        pen = np.eye(nc) if penalty is None else penalty
        h = np.zeros((nc + 1, nc + 1))
        h[:nc, :nc] = 2.0 * (s.q_phi * cost_rows.T @ cost_rows + s.r_du * pen.T @ pen)
        h[nc, nc] = 2.0 * s.slack_quadratic
        a = np.zeros((nc + 2 * np_ + 1, nc + 1))
        a[:nc, :nc] = input_rows                         # ν_avail(k+i) within (14)
        a[nc:nc + np_, :nc] = rate_rows
        a[nc:nc + np_, nc] = -1.0                        # p_i − s ≤ p̄
        a[nc + np_:nc + 2 * np_, :nc] = rate_rows
        a[nc + np_:nc + 2 * np_, nc] = 1.0               # p_i + s ≥ −p̄
        a[-1, nc] = 1.0                                  # s ≥ 0
        return h, a

    def qp_vectors(self, x: Sequence[float], nu_prev: float, r: float, nu_lo: float, nu_hi: float,
                   p_bound: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, l and u of the incremental QP ½zᵀPz + qᵀz s.t. l ≤ Az ≤ u, z = [ΔU, s]
        (arguments as :meth:`solve`); P is :attr:`hessian` and A is :attr:`constraints`."""
        nc, np_ = self.nc, self.np
        free_phi = self.f_phi @ x + self.g_phi * nu_prev
        free_p = self.f_p @ x + self.g_p * nu_prev
        q, lo, hi = self._q, self._l, self._u
        q[:nc] = -(self._rhs_phi @ (r - free_phi))
        lo[:nc] = nu_lo - nu_prev
        hi[:nc] = nu_hi - nu_prev
        hi[nc:nc + np_] = p_bound - free_p
        lo[nc + np_:nc + 2 * np_] = -p_bound - free_p
        return q, lo, hi

    def _affine_map(self) -> np.ndarray:
        """[M | c] with [q; l; u] of the solver's QP = M @ (x₀, x₁, r, ν, lo, hi, p̄) + c.

        Rows that never change (the slack's cost and bound, the one-sided rate rows' ±∞,
        written as OSQP's ±1e30) are zero in M and held in c, so one product with
        (x₀, x₁, r, ν, lo, hi, p̄, 1) gives all three vectors.
        """
        nc, np_ = self.nc, self.np
        nz, nrow = nc + 1, nc + 2 * np_ + 1
        m = np.zeros((nz + 2 * nrow, 7))
        c = np.concatenate((self._sq, self._sl, self._su))
        m[:nc, :2] = self._rhs_u @ self.f_phi       # q_U = −rhs_u (r − F_φ x) − 2 r_Δu Dᵀe₁ ν
        m[:nc, 2] = -self._rhs_u.sum(axis=1)
        m[:nc, 3] = -self._r_e1
        lo, hi = nz, nz + nrow
        m[lo:lo + nc, 4] = 1.0                      # l: U ≥ lo
        m[lo + nc + np_:lo + nc + 2 * np_, :2] = -self.f_p  # l: p_i + s ≥ −p̄ − F_p x
        m[lo + nc + np_:lo + nc + 2 * np_, 6] = -1.0
        m[hi:hi + nc, 5] = 1.0                      # u: U ≤ hi
        m[hi + nc:hi + nc + np_, :2] = -self.f_p    # u: p_i − s ≤ p̄ − F_p x
        m[hi + nc:hi + nc + np_, 6] = 1.0
        varying = np.zeros(len(c), dtype=bool)
        varying[:nc] = True
        varying[lo:lo + nc] = varying[lo + nc + np_:lo + nc + 2 * np_] = True
        varying[hi:hi + nc + np_] = True
        c[varying] = 0.0
        return np.column_stack((m, c))

    def _solver_vectors(self, x: Sequence[float], nu_prev: float, r: float, nu_lo: float,
                        nu_hi: float, p_bound: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.coordinates == "increment":
            return self.qp_vectors(x, nu_prev, r, nu_lo, nu_hi, p_bound)
        arg = self._arg
        arg[0], arg[1], arg[2], arg[3], arg[4], arg[5], arg[6] = (
            x[0], x[1], r, nu_prev, nu_lo, nu_hi, p_bound)
        np.dot(self._map, arg, out=self._buf)
        return self._views

    def solve(self, x: Sequence[float], nu_prev: float, r: float, nu_lo: float, nu_hi: float,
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
        self.last_args = (x, nu_prev, r, nu_lo, nu_hi, p_bound)
        t0 = time.perf_counter()
        q, lo, hi = self._solver_vectors(x, nu_prev, r, nu_lo, nu_hi, p_bound)
        status_val, iterations, z = self._solve_masked(q, lo, hi)
        retried = status_val not in (_SOLVED, _SIGINT)
        if retried:
            self.retries += 1
            status_val, more, z = self._retry()
            iterations += more
        us = (time.perf_counter() - t0) * 1e6
        self.solves += 1
        # "solved" means finite residuals below tolerance, so z is finite; the applied
        # input is checked anyway, cheaply.
        if status_val != _SOLVED or z is None or not math.isfinite(z[0]):
            self.failures += 1
            return MPCSolution(False, _status_text(status_val), nu_prev, np.full(nc, nu_prev),
                               0.0, iterations, us, retried)
        nu_plan = z[:nc].copy()
        if self.coordinates == "increment":
            nu_plan = nu_prev + np.cumsum(nu_plan)
        return MPCSolution(True, "solved", nu_prev, nu_plan, float(z[nc]), iterations, us,
                           retried)

    def _solve_masked(self, q: np.ndarray | None = None, lo: np.ndarray | None = None,
                      hi: np.ndarray | None = None) -> tuple[int, int, np.ndarray | None]:
        """One OSQP solve (after updating q, l, u where given): (status, iterations, z)."""
        fast = self._fast
        # OSQP installs its own SIGINT handler during a solve and swallows a Ctrl-C that
        # arrives then (also during polishing, after its last check). SIGINT is blocked
        # around the solve instead, so it stays pending and reaches the application's
        # handler when unblocked; the status check in :meth:`solve` is the fallback where
        # the mask cannot be set.
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGINT_SET) if _MASKABLE else None
        try:
            if fast is not None:
                if q is not None:
                    fast.update_data_vec(q=q, l=lo, u=hi)
                fast.solve()
                info, z = fast.info, fast.solution.x
            else:
                if q is not None:
                    self.solver.update(q=q, l=lo, u=hi)
                res = self.solver.solve(raise_error=False)
                info, z = res.info, res.x
        finally:
            if mask is not None:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        status_val = int(info.status_val)
        if status_val == _SIGINT:
            signal.raise_signal(signal.SIGINT)
        return status_val, int(info.iter), z

    def _retry(self) -> tuple[int, int, np.ndarray | None]:
        """Solve the same QP once more from a cold start with ``RETRY_ITER_FACTOR`` times the
        iteration limit.

        ADMM warm-started from the previous plan can stall when the roll-rate bound is
        active along most of the horizon with the slack at zero (a degenerate optimum, e.g.
        right after p_max is cut in MPC mode): 4000 iterations ran out where a cold start,
        with the step size ρ adapted so far, converged in 400–2 200 (continuing the stalled
        iterate needed up to twice that). The retry runs only after a failed solve.
        """
        nz, nrow = self.constraints.shape[1], self.constraints.shape[0]
        self.solver.warm_start(x=np.zeros(nz), y=np.zeros(nrow))
        self.solver.update_settings(max_iter=self.settings.max_iter * RETRY_ITER_FACTOR)
        try:
            return self._solve_masked()
        finally:
            self.solver.update_settings(max_iter=self.settings.max_iter)

    def predict_plan(self, x: Sequence[float] | np.ndarray, nu_plan: np.ndarray,
                     scale: float = 1.0) -> np.ndarray:
        """Predicted states of (17) for the planned inputs U: X = F x + Φ D U, shape (N_p, 2),
        times ``scale`` (e.g. rad → deg). Batched: x (m, 2) and U (m, N_c) give (m, N_p, 2).
        """
        xu = np.concatenate((np.asarray(x, dtype=float), nu_plan), axis=-1)
        states = (xu @ self._plan_map.T).reshape(*xu.shape[:-1], self.np, 2)
        return states if scale == 1.0 else states * scale


def _status_text(status_val: int) -> str:
    try:
        return osqp.SolverStatus(status_val).name.removeprefix("OSQP_").lower().replace("_", " ")
    except ValueError:
        return f"status {status_val}"
