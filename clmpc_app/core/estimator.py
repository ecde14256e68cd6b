"""Derivative estimators: Δ̂ = ẋ̂₂ − ν for the history stack and the switch test (eqs. 10, 11).

The stored data need the model error Δ(x_j) = ṗ_j − δ_j at past samples j. Because Δ̂ is not
needed at the current time, a fixed-lag estimate that uses samples before and after j may be
used (the paper's Remark 1 after Theorem 1 asks for a fixed point smoother). Every estimator
also returns the *smoothed state* x̂_j of that sample, at which the closed loop evaluates the
regressor φ(x̂_j) of the stored point and of the switch residual.

Three estimators (``adaptive.derivative``), compared in docs/estimators.md:

- ``kalman`` (:class:`KalmanEstimator`): a Kalman filter on φ, p, Δ and the smooth part of Δ̇,
  with the applied δ as known input and white noise driving Δ̈, and the fixed-lag smoother of
  the augmented state, giving x̂_{j|j+L} for j = k − L;
- ``smoother`` (:class:`SmootherEstimator`): a central Savitzky–Golay fit over ±h samples of
  y = p̃ − ∫δ dt (whose derivative is Δ) and of φ̃;
- ``exact`` (:class:`ExactEstimator`): the noise-free truth, for teaching and cross-checks.

Each has ``push(phi_m, p_m, y, w, truth)`` → ``(Δ̂_j, φ̂_j, p̂_j)`` or None, ``lag`` (samples)
and ``needs_truth``: the measurement (φ̃, p̃), y = p̃ − ∫δ dt, the current weights W and, for
``exact`` only, the truth (φ, p, Δ). Units: rad, rad/s, rad/s².
"""

from __future__ import annotations

import math
import operator
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .linalg import savgol_derivative_coeffs
from .params import Params
from .plant import input_gain as paper_gain

RAD = math.pi / 180.0


# ---------------------------------------------------------------------- Savitzky–Golay
def savgol_derivative(half_width: int, dt: float, order: int = 3) -> np.ndarray:
    """Coefficients c of the central Savitzky–Golay first derivative, ẏ(t_c) ≈ c · y[window].

    Exact for polynomials of degree ≤ ``order`` (and, the window being symmetric, for degree
    ``order + 1`` when ``order`` is odd). ``c`` applies to samples in time order, oldest first.
    """
    window = 2 * half_width + 1
    order = min(order, window - 1)
    return savgol_derivative_coeffs(half_width, order, dt)


def savgol_smoothing(half_width: int, order: int = 3) -> np.ndarray:
    """Coefficients c of the central Savitzky–Golay value, y(t_c) ≈ c · y[window]: the fitted
    degree-``order`` polynomial at the centre sample (exact for polynomials of that degree, and
    of degree ``order + 1`` when ``order`` is even)."""
    window = 2 * half_width + 1
    order = min(order, window - 1)
    tau = np.arange(-half_width, half_width + 1, dtype=float)
    return np.linalg.pinv(np.vander(tau, order + 1, increasing=True))[0]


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
    order
        Degree of the fitted polynomial, 1 … 4 (1: the least-squares slope).
    """

    def __init__(self, half_width: int, dt: float, order: int = 3) -> None:
        self.half_width = half_width
        self.lag = half_width
        self.order = order
        self.coeffs = savgol_derivative(half_width, dt, order)
        self._weights: list[float] = self.coeffs.tolist()
        # the state is fitted with degree ≥ 2, so that φ's curvature does not bias φ̂
        self._value: list[float] = savgol_smoothing(half_width, max(order, 2)).tolist()
        self._size = 2 * half_width + 1
        self._window: deque[float] = deque([0.0] * self._size, maxlen=self._size)
        self._n = 0

    @property
    def window(self) -> deque[float]:
        """The last 2h + 1 samples, oldest first."""
        return self._window

    def push(self, y: float) -> float | None:
        """Add the newest y; return ẏ at the sample ``lag`` steps back, once defined."""
        window = self._window
        window.append(y)
        self._n += 1
        if self._n < self._size:
            return None
        # 21 products: a Python sum beats a numpy call at this size.
        return math.fsum(map(operator.mul, self._weights, window))

    def smoothed(self, values: deque[float]) -> float:
        """The fitted polynomial (degree max(order, 2)) of a window of 2h + 1 samples (oldest
        first) at its centre."""
        return math.fsum(map(operator.mul, self._value, values))


class SmootherEstimator:
    """The ``smoother`` estimator: :class:`FixedLagSmoother` on y = p̃ − ∫δ dt.

    :meth:`push` takes the newest measurement and returns, ``lag`` samples late, the estimate
    Δ̂_j with the smoothed state of that sample j: φ̂_j, the window's polynomial fit of φ̃ at
    its centre, and p̂_j = ŷ_j + ∫δ dt (the fit of y rather than of p̃, because y stays smooth
    where δ jumps); the state fits have degree max(order, 2).
    """

    needs_truth = False

    def __init__(self, half_width: int, dt: float, order: int = 3) -> None:
        self.smoother = FixedLagSmoother(half_width, dt, order)
        self.lag = lag = self.smoother.lag
        size = 2 * lag + 1
        self._phi: deque[float] = deque([0.0] * size, maxlen=size)
        # ∫δ dt = p̃ − y of the last lag + 1 samples; [0] is sample k − lag
        self._integral: deque[float] = deque([0.0] * (lag + 1), maxlen=lag + 1)

    def push(self, phi_m: float, p_m: float, y: float, w: tuple[float, ...],
             truth: tuple[float, float, float]) -> tuple[float, float, float] | None:
        """(Δ̂_j rad/s², φ̂_j rad, p̂_j rad/s) of sample j = k − lag, or None before it exists.

        ``y`` is p̃ − ∫δ dt at sample k, rad/s; ``w`` and ``truth`` are not used.
        """
        sm = self.smoother
        self._phi.append(phi_m)
        self._integral.append(p_m - y)
        dhat = sm.push(y)
        if dhat is None:
            return None
        return dhat, sm.smoothed(self._phi), sm.smoothed(sm.window) + self._integral[0]


# ---------------------------------------------------------------------- Kalman
#: Number of states of the Kalman model: φ, p, Δ and s = Δ̇ − β̂δ.
N_KALMAN = 4

#: Standard deviations of the Kalman filter's prior on (φ, p, Δ, s) at t = 0, around zero:
#: wide against any flight state, so the first samples decide (rad, rad/s, rad/s², rad/s³).
PRIOR_STD = (10.0, 10.0, 100.0, 1000.0)


@dataclass(frozen=True, slots=True)
class KalmanSettings:
    """The Kalman smoother's model and noise (preset keys ``adaptive.kalman_*``).

    Attributes
    ----------
    lag
        L, samples: x̂_j is estimated from the samples up to j + L.
    dt
        Sample time, s.
    sigma_phi, sigma_p
        Assumed standard deviation of the white measurement noise on φ̃ (rad) and p̃ (rad/s).
    q
        Spectral density of the white noise w that drives Δ's second derivative,
        (rad/s⁴)²/Hz = rad²/s⁷: how fast the model error may change.
    input_gain
        Feed δ into Δ̇ with the gain β̂ = ∂(Wᵀφ)/∂p of the current weights W (see
        :func:`kalman_model`); False: β̂ = 0, Δ is modelled as smooth in time alone.
    """

    lag: int = 10
    dt: float = 0.01
    sigma_phi: float = 0.1 * RAD
    sigma_p: float = 0.5 * RAD
    q: float = 15.0
    input_gain: bool = True

    @classmethod
    def from_params(cls, params: Params) -> KalmanSettings:
        return cls(lag=params["adaptive.kalman_lag"], dt=params["sim.dt"],
                   sigma_phi=params["adaptive.kalman_sigma_phi"] * RAD,
                   sigma_p=params["adaptive.kalman_sigma_p"] * RAD,
                   q=params["adaptive.kalman_q"],
                   input_gain=params["adaptive.kalman_input_gain"])


def kalman_model(s: KalmanSettings, beta: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(F, G, H, Q_d, R) of x_{k+1} = F x_k + G δ_k + w_k, z_k = H x_k + v_k on
    x = (φ, p, Δ, s), for an input gain β̂ = ``beta``.

    The continuous model: φ̇ = p, ṗ = δ + Δ (eq. 38), Δ̇ = s + β̂ δ, ṡ = w with white w of
    density q. Δ = W*ᵀφ(x) is continuous, but its rate Δ̇ = ∂Δ/∂φ p + ∂Δ/∂p (δ + Δ) jumps
    wherever δ does (a command step, the MPC's held input); s, the rest of Δ̇, does not, so
    the smoothness prior applies to s while the jumps enter through the known input, with
    β̂ ≈ ∂Δ/∂p from the current weights. δ is held over the sample (as the plant applies it),
    so F, G and Q_d = ∫₀^Δt e^{Aτ} b q bᵀ e^{Aᵀτ} dτ are exact. z = (φ̃, p̃). F, Q_d and R,
    hence all the gains, do not depend on β̂.
    """
    dt = s.dt
    f = np.eye(N_KALMAN)
    for i in range(N_KALMAN):
        for j in range(i + 1, N_KALMAN):
            f[i, j] = dt ** (j - i) / math.factorial(j - i)
    g = np.array([0.5 * dt * dt + beta * dt ** 3 / 6.0, dt + 0.5 * beta * dt * dt,
                  beta * dt, 0.0])
    powers = (3, 2, 1, 0)          # e^{Aτ} b = (τ³/6, τ²/2, τ, 1)
    qd = np.empty((N_KALMAN, N_KALMAN))
    for i, a in enumerate(powers):
        for j, b in enumerate(powers):
            qd[i, j] = s.q * dt ** (a + b + 1) / ((a + b + 1) * math.factorial(a)
                                                 * math.factorial(b))
    h = np.zeros((2, N_KALMAN))
    h[0, 0] = h[1, 1] = 1.0
    r = np.diag([s.sigma_phi ** 2, s.sigma_p ** 2])
    return f, g, h, qd, r


@dataclass(frozen=True, slots=True)
class FixedLagGains:
    """The data-independent gains of the Kalman fixed-lag smoother.

    With innovations ν_m = z_m − H x̂_{m|m−1}, the smoother of the augmented state
    (x_m, x_{m−1}, …, x_{m−L}) updates the estimate of x_{m−i} by K_{i,m} ν_m, so

        x̂_{j|j+L} = x̂_{j|j−1} + Σ_{i=0}^{L} K_{i,j+i} ν_{j+i},

    with K_{i,m} = Σ_{i,m} Hᵀ S_m⁻¹, S_m = H P_m Hᵀ + R, Σ_{0,m} = P_m = P_{m|m−1} and
    Σ_{i+1,m+1} = Σ_{i,m} (I − K_{0,m} H)ᵀ Fᵀ (the cross covariance of the lagged and current
    prediction errors). The gains converge; from sample ``settled`` on they are constant.

    Attributes
    ----------
    filter_gains
        K_{0,m} for m < settled, then (last entry) the steady gain; each 8 floats, row-major.
    weights
        For output sample j < settled, then (last entry) steady: a 3 × 2(L+1) array, the rows
        for φ, p and Δ of [K_{0,j} | K_{1,j+1} | … | K_{L,j+L}], columns interleaved per
        innovation (ν_φ, ν_p) oldest first.
    smoothed_cov
        Steady covariance of x_j − x̂_{j|j+L}, 4 × 4.
    filtered_cov
        Steady covariance of x_k − x̂_{k|k}, 4 × 4.
    """

    filter_gains: list[tuple[float, ...]]
    weights: list[np.ndarray]
    settled: int
    smoothed_cov: np.ndarray
    filtered_cov: np.ndarray


_GAINS: dict[KalmanSettings, FixedLagGains] = {}


def fixed_lag_gains(s: KalmanSettings) -> FixedLagGains:
    """The gains for ``s``, computed once per settings (every Reset builds a new estimator)."""
    gains = _GAINS.get(s)
    if gains is None:
        if len(_GAINS) >= 64:
            _GAINS.clear()
        gains = _GAINS[s] = compute_fixed_lag_gains(s)
    return gains


def compute_fixed_lag_gains(s: KalmanSettings, max_steps: int = 20000, tol: float = 1e-13
                            ) -> FixedLagGains:
    """Run the Riccati recursion of the smoother (no data needed) until its gains settle."""
    f, _g, h, qd, r = kalman_model(s)
    lag, n = s.lag, N_KALMAN
    eye = np.eye(n)
    p = np.diag(np.square(PRIOR_STD))
    sig = np.zeros((lag + 1, n, n))    # Σ_{i,m}; rows i > m stay zero (no such sample)
    history: list[np.ndarray] = []     # K_{i,m} for every m, shape (L+1, n, 2)
    settled = max_steps
    for m in range(max_steps):
        sig[0] = p
        s_inv = np.linalg.inv(h @ p @ h.T + r)
        k_all = sig @ (h.T @ s_inv)
        history.append(k_all)
        if m > lag and np.max(np.abs(k_all - history[-2])) <= tol * np.max(np.abs(k_all)):
            settled = m
            break
        k0 = k_all[0]
        a = eye - k0 @ h
        sig[1:] = sig[:-1] @ (a.T @ f.T)
        p_filt = a @ p @ a.T + k0 @ r @ k0.T          # Joseph form
        p = f @ p_filt @ f.T + qd
        p = 0.5 * (p + p.T)
    steady = history[-1]

    def gain(i: int, m: int) -> np.ndarray:
        return history[m][i] if m < settled else steady[i]

    filter_gains = [tuple(gain(0, m).ravel().tolist()) for m in range(settled + 1)]
    weights = []
    for j in range(settled + 1):
        block = np.stack([gain(i, j + i) for i in range(lag + 1)])    # (L+1, n, 2)
        rows = block.transpose(1, 0, 2).reshape(n, 2 * (lag + 1))
        weights.append(np.ascontiguousarray(rows[:3]))
    # Steady smoothed covariance: P − Σ_i K_i S Kᵢᵀ (each innovation removes its share).
    s_mat = h @ p @ h.T + r
    smoothed = p.copy()
    for k in steady:
        smoothed -= k @ s_mat @ k.T
    k0 = steady[0]
    filtered = (eye - k0 @ h) @ p
    return FixedLagGains(filter_gains, weights, settled, smoothed, filtered)


class KalmanEstimator:
    """The ``kalman`` estimator: Kalman filter and fixed-lag smoother on (φ, p, Δ, s) of
    :func:`kalman_model`.

    Per sample: predict with the applied δ of the last step (recovered from ∫δ dt = p̃ − y)
    and β̂ = ∂(Wᵀφ)/∂p at the filtered state (the plant's ``input_gain``; W₂ + W₃|φ̂| +
    2W₄|p̂| on the paper's basis), update with (φ̃, p̃),
    keep the innovation; L samples late return Δ̂, φ̂, p̂ of sample j = k − L by the sums of
    :class:`FixedLagGains`. The gains come precomputed, so a sample costs a few dozen products
    on floats and one 3 × 2(L+1) matrix-vector product. The first estimate is of sample L (as
    the Savitzky–Golay window, with data on both sides).

    Parameters
    ----------
    settings
        Model, noise and lag.
    input_gain
        β̂(W, φ, p) = Wᵀ∂φ/∂p of the plant's basis (:meth:`PlantModel.input_gain`).
    """

    needs_truth = False

    def __init__(self, settings: KalmanSettings,
                 input_gain: Callable[[Sequence[float], float, float], float] = paper_gain
                 ) -> None:
        self.settings = settings
        self._gain = input_gain
        self.lag = lag = settings.lag
        self.gains = gains = fixed_lag_gains(settings)
        self._filter_gains = gains.filter_gains
        self._weights = gains.weights
        self._settled = gains.settled
        dt = settings.dt
        self._f1, self._f2, self._f3 = dt, 0.5 * dt * dt, dt * dt * dt / 6.0
        self._input_gain = settings.input_gain
        self._x = (0.0, 0.0, 0.0, 0.0)       # x̂_{k−1|k−1}
        self._integral = 0.0                 # ∫δ dt at the last sample
        self._k = 0
        self._first = 2 * lag                # k of the first estimate (sample j = L)
        # the last 2(L + 1) innovations, oldest first, are _innov[_head : _head + 2(L + 1)]:
        # every value is written twice, so the window is always one contiguous slice
        self._size = size = 2 * (lag + 1)
        self._innov = np.zeros(2 * size)
        self._head = 0
        # x̂_{j|j−1} (φ, p, Δ) of the last L + 1 samples; [0] is sample k − L
        self._pred: deque[tuple[float, float, float]] = deque([(0.0, 0.0, 0.0)] * (lag + 1),
                                                               maxlen=lag + 1)

    def push(self, phi_m: float, p_m: float, y: float, w: tuple[float, ...],
             truth: tuple[float, float, float]) -> tuple[float, float, float] | None:
        """(Δ̂_j rad/s², φ̂_j rad, p̂_j rad/s) of sample j = k − L, or None before it exists.

        ``y`` is p̃ − ∫δ dt at sample k, rad/s; ``w`` the current weights W (for β̂ when
        ``settings.input_gain``); ``truth`` is not used.
        """
        k = self._k
        integral = p_m - y
        x0, x1, x2, x3 = self._x
        if k:
            du = integral - self._integral          # δ_{k−1} Δt
            f1, f2, f3 = self._f1, self._f2, self._f3
            if self._input_gain:                    # β̂ = ∂(Wᵀφ)/∂p at x̂_{k−1|k−1}
                bdu = self._gain(w, x0, x1) * du
                a0 = x0 + f1 * x1 + f2 * x2 + f3 * x3 + 0.5 * f1 * du + f2 * bdu / 3.0
                a1 = x1 + f1 * x2 + f2 * x3 + du + 0.5 * f1 * bdu
                a2 = x2 + f1 * x3 + bdu
            else:
                a0 = x0 + f1 * x1 + f2 * x2 + f3 * x3 + 0.5 * f1 * du
                a1 = x1 + f1 * x2 + f2 * x3 + du
                a2 = x2 + f1 * x3
            a3 = x3
        else:
            a0, a1, a2, a3 = x0, x1, x2, x3     # the prior
        self._integral = integral
        n0 = phi_m - a0
        n1 = p_m - a1
        settled = self._settled
        g0, g1, g2, g3, g4, g5, g6, g7 = self._filter_gains[k if k < settled else settled]
        self._x = (a0 + g0 * n0 + g1 * n1, a1 + g2 * n0 + g3 * n1,
                   a2 + g4 * n0 + g5 * n1, a3 + g6 * n0 + g7 * n1)
        innov, head, size = self._innov, self._head, self._size
        innov[head] = innov[head + size] = n0
        innov[head + 1] = innov[head + 1 + size] = n1
        head += 2
        if head == size:
            head = 0
        self._head = head
        pred = self._pred
        pred.append((a0, a1, a2))
        self._k = k + 1
        if k < self._first:    # as the Savitzky–Golay window: data on both sides of j
            return None
        j = k - self.lag
        # one 3 × 2(L+1) product: at this size numpy beats three Python sums
        c_phi, c_p, c_d = (self._weights[j if j < settled else settled]
                           @ innov[head:head + size]).tolist()
        phi_j, p_j, d_j = pred[0]
        return d_j + c_d, phi_j + c_phi, p_j + c_p


# ---------------------------------------------------------------------- exact
class ExactEstimator:
    """The ``exact`` estimator: Δ(x) = W*ᵀφ(x) at the true state, with no lag and no noise,
    for teaching and cross-checks; the "smoothed" state it returns is the true state."""

    needs_truth = True
    lag = 0

    def push(self, phi_m: float, p_m: float, y: float, w: tuple[float, ...],
             truth: tuple[float, float, float]) -> tuple[float, float, float] | None:
        """(Δ, φ, p) of the current sample from ``truth`` = (φ rad, p rad/s, Δ(x) = W*ᵀφ(x)
        rad/s²)."""
        phi, p, delta = truth
        return delta, phi, p


Estimator = KalmanEstimator | SmootherEstimator | ExactEstimator


def make_estimator(params: Params) -> Estimator:
    """The estimator that ``adaptive.derivative`` names."""
    kind = params["adaptive.derivative"]
    if kind == "exact":
        return ExactEstimator()
    if kind == "kalman":
        return KalmanEstimator(KalmanSettings.from_params(params), params.plant.input_gain)
    return SmootherEstimator(params["adaptive.smoother_half_width"], params["sim.dt"],
                             params["adaptive.smoother_order"])
