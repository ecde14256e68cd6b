"""The adaptive law: concurrent-learning weight updates of eqs. (9), (10) and (18).

In adaptive mode (CL-MRAC, eqs. 9 + 10) the weights follow

    Ẇ = −Γ_W φ(x) eᵀPB − (Γ_Wb / p) Σ_j φ(x_j) ε_j − Γ_W κ W,   ε_j = Wᵀφ(x_j) − Δ̂_j,

with the σ-modification term −Γ_W κ W only until the history stack has full rank, and the
stored-data term only for the controllers that keep a stack (``clmpc``, ``clmrac``; plain
``mrac`` has eq. 9 alone). In MPC mode (Lemma 1, eq. 18) learning continues on stored data
only: Ẇ = −(Γ / p) Σ_j φ(x_j) ε_j. p is the number of stored points (the paper's eq. 10 as
read here; eq. 18 omits the 1/p, a typo). With ``adaptive.stack_average = false`` both
stored-data terms are sums without the 1/p, as in Chowdhary and Johnson's CL-MRAC.

:func:`weight_rate` is the plain numpy form of these equations. :class:`AdaptiveLaw` takes
the explicit-Euler step W(k+1) = W(k) + Δt Ẇ the closed loop uses, in an equivalent written-out
form on floats that is several times cheaper per sample; the tests check one against the other.

Units: W native (radian-based), e in rad and rad/s, Δ̂ in rad/s², Δt in s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .history_stack import HistoryStack
from .linalg import solve_lyapunov
from .params import Params
from .plant import UNROLLED_M

#: Controllers that learn on stored data (and so keep a history stack).
STACK_CONTROLLERS = ("clmpc", "clmrac")


def error_dynamics(k: tuple[float, float]) -> np.ndarray:
    """A of the tracking-error dynamics (7): canonical form [[0, 1], [−K₀, −K₁]]."""
    return np.array([[0.0, 1.0], [-k[0], -k[1]]])


def lyapunov_p(k: tuple[float, float], q: tuple[float, float]) -> np.ndarray:
    """P solving AᵀP + PA + Q = 0 (eq. 8) with A from :func:`error_dynamics`, Q = diag(q)."""
    return solve_lyapunov(error_dynamics(k), np.diag(q))


@dataclass(frozen=True, slots=True)
class AdaptiveGains:
    """Gains of the adaptive law, in internal units.

    Attributes
    ----------
    dt
        Euler step, s.
    pb
        P B of eq. (9) with B = [0, 1]ᵀ (the second column of P).
    gamma_w, gamma_wb
        Γ_W (current-state term, eq. 9) and Γ_Wb (stored-data term, eq. 10).
    kappa
        σ-modification gain κ, active until the stack has full rank.
    gamma_mpc
        Γ of eq. (18), the stored-data rate in MPC mode.
    stored_data
        True if the stored-data terms apply (a controller that keeps a history stack).
    stack_average
        True: the stored-data terms carry the 1/p (an average over the stack); False: a sum.
    """

    dt: float
    pb: tuple[float, float]
    gamma_w: float
    gamma_wb: float
    kappa: float
    gamma_mpc: float
    stored_data: bool
    stack_average: bool

    @classmethod
    def from_params(cls, params: Params) -> AdaptiveGains:
        k0, k1 = params["adaptive.K"]
        pb = lyapunov_p((float(k0), float(k1)), tuple(params["adaptive.Q"]))[:, 1]
        # Python floats throughout: one numpy scalar here would slow every later operation
        return cls(dt=params["sim.dt"], pb=(float(pb[0]), float(pb[1])),
                   gamma_w=params["adaptive.gamma_w"], gamma_wb=params["adaptive.gamma_wb"],
                   kappa=params["adaptive.kappa"], gamma_mpc=params["mpc.gamma"],
                   stored_data=params["controller"] in STACK_CONTROLLERS,
                   stack_average=params["adaptive.stack_average"])

    def stored_scale(self, mpc_mode: bool, count: int) -> float:
        """Factor of Σ_j φ(x_j) ε_j in Ẇ: Γ_Wb (adaptive) or Γ (MPC), over p if averaging."""
        gain = self.gamma_mpc if mpc_mode else self.gamma_wb
        return gain / count if self.stack_average else gain


def weight_rate(gains: AdaptiveGains, w: np.ndarray, phi_x: np.ndarray, e: np.ndarray,
                stack: HistoryStack, mpc_mode: bool) -> np.ndarray:
    """Ẇ of eqs. (9) + (10) (adaptive) or (18) (MPC), plain numpy.

    Parameters
    ----------
    gains
        The law's gains.
    w
        Current weights W, shape (m,).
    phi_x
        Regressor φ(x) at the current measurement, shape (m,).
    e
        Tracking error x_rm − x, (rad, rad/s).
    stack
        The history stack (its stored z_j and Δ̂_j).
    mpc_mode
        True in MPC mode (eq. 18), False in adaptive mode.

    Returns
    -------
    numpy.ndarray
        dW/dt, shape (m,).
    """
    p = stack.count
    z, dhat = stack.z[:, :p], stack.dhat[:p]
    rate = np.zeros(stack.m)
    if gains.stored_data and p:
        eps = z.T @ w - dhat
        rate -= gains.stored_scale(mpc_mode, p) * (z @ eps)
    if not mpc_mode:
        rate -= gains.gamma_w * phi_x * float(e @ np.asarray(gains.pb))
        if not stack.full_rank:
            rate -= gains.gamma_w * gains.kappa * w
    return rate


class AdaptiveLaw:
    """Explicit-Euler steps of the adaptive law, one per sample.

    W(k+1) = M W(k) + c − g φ(x), g = Δt Γ_W eᵀPB in adaptive mode (0 in MPC mode); the
    m × (m + 1) map [M | c] depends only on the stack's data, the mode and the gains, so it is
    rebuilt only when one of them changes:

    - adaptive mode: M = I − Δt Γ_Wb/p Σ z_j z_jᵀ − Δt Γ_W κ I (the last term until full
      rank), c = Δt Γ_Wb/p Σ z_j Δ̂_j;
    - MPC mode: M = I − Δt Γ/p Σ z_j z_jᵀ, c = Δt Γ/p Σ z_j Δ̂_j;

    without the 1/p when ``gains.stack_average`` is False.

    Parameters
    ----------
    gains
        Initial gains; replace them with :meth:`retune`.
    """

    def __init__(self, gains: AdaptiveGains) -> None:
        self.gains = gains
        self._version = 0
        self._key: tuple[int, bool, int] | None = None
        self._rows: tuple[float, ...] = ()

    def retune(self, gains: AdaptiveGains) -> None:
        """Use ``gains`` from the next step on."""
        self.gains = gains
        self._version += 1

    def step(self, w: tuple[float, ...], phi_x: tuple[float, ...], e_phi: float, e_p: float,
             stack: HistoryStack, mpc_mode: bool) -> tuple[float, ...]:
        """W(k+1) from W(k) = ``w`` (m floats); arguments as :func:`weight_rate`, with the
        tracking error as ``e_phi`` (rad) and ``e_p`` (rad/s)."""
        key = (stack.version, mpc_mode, self._version)
        m = self._rows if key == self._key else self._map(key, stack)
        if stack.m != UNROLLED_M:
            return self._step_any(m, w, phi_x, e_phi, e_p, mpc_mode)
        w0, w1, w2, w3, w4, w5 = w
        b0, b1, b2, b3, b4, b5 = phi_x
        g = 0.0
        if not mpc_mode:
            gn = self.gains
            g = gn.dt * gn.gamma_w * (e_phi * gn.pb[0] + e_p * gn.pb[1])
        # Row i of [M | c] is m[7i : 7i+7]; written out, this is several times cheaper than a
        # numpy product at 6 × 7.
        return (
            m[0] * w0 + m[1] * w1 + m[2] * w2 + m[3] * w3 + m[4] * w4 + m[5] * w5 + m[6] - g * b0,
            m[7] * w0 + m[8] * w1 + m[9] * w2 + m[10] * w3 + m[11] * w4 + m[12] * w5 + m[13]
            - g * b1,
            m[14] * w0 + m[15] * w1 + m[16] * w2 + m[17] * w3 + m[18] * w4 + m[19] * w5 + m[20]
            - g * b2,
            m[21] * w0 + m[22] * w1 + m[23] * w2 + m[24] * w3 + m[25] * w4 + m[26] * w5 + m[27]
            - g * b3,
            m[28] * w0 + m[29] * w1 + m[30] * w2 + m[31] * w3 + m[32] * w4 + m[33] * w5 + m[34]
            - g * b4,
            m[35] * w0 + m[36] * w1 + m[37] * w2 + m[38] * w3 + m[39] * w4 + m[40] * w5 + m[41]
            - g * b5,
        )

    def _step_any(self, rows: tuple[float, ...], w: tuple[float, ...],
                  phi_x: tuple[float, ...], e_phi: float, e_p: float, mpc_mode: bool
                  ) -> tuple[float, ...]:
        """:meth:`step` for any basis length m: the same sums, as loops."""
        g = 0.0
        if not mpc_mode:
            gn = self.gains
            g = gn.dt * gn.gamma_w * (e_phi * gn.pb[0] + e_p * gn.pb[1])
        n = len(w)
        out = []
        for i in range(n):
            base = i * (n + 1)
            acc = rows[base] * w[0]
            for j in range(1, n):
                acc += rows[base + j] * w[j]
            out.append(acc + rows[base + n] - g * phi_x[i])
        return tuple(out)

    def _map(self, key: tuple[int, bool, int], stack: HistoryStack) -> tuple[float, ...]:
        """[M | c] row by row (m (m + 1) floats) for the stack's data, the mode and the
        gains."""
        gn, mpc_mode = self.gains, key[1]
        dt, p, n = gn.dt, stack.count, stack.m
        mat = np.zeros((n, n + 1))
        mat[:, :n] = np.eye(n)
        if gn.stored_data and p:
            scale = dt * gn.stored_scale(mpc_mode, p)
            mat[:, :n] -= scale * stack.gram
            mat[:, n] = scale * stack.zd
        if not mpc_mode and not stack.full_rank:
            mat[:, :n] -= (dt * gn.gamma_w * gn.kappa) * np.eye(n)
        self._rows = rows = tuple(mat.ravel().tolist())
        self._key = key
        return rows
