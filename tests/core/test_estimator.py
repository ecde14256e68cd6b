"""Derivative estimators (``adaptive.derivative``) against signals with a known derivative.

Each estimator takes the measurement (φ̃, p̃), y = p̃ − ∫δ dt, the weights W and (``exact``
only) the truth, and returns, ``lag`` samples late, (Δ̂_j, φ̂_j, p̂_j). The signals below are
built in closed form: a model error Δ(t), an applied input δ(t), p = p₀ + ∫(δ + Δ) dt and
φ = φ₀ + ∫p dt, so Δ, φ and p are known exactly at every sample.

- noise-free: exact on the polynomials each estimator's model contains, and within a stated
  tolerance on a sinusoid;
- with noise: the error variance of Δ̂ far below that of the raw finite difference
  (p̃_{k+1} − p̃_k)/Δt − δ_k, by the factors stated in the tests, and the smoothed state's
  below the raw measurement's;
- the Kalman fixed-lag smoother equals, sample for sample, a fixed-interval
  Rauch–Tung–Striebel smoother written out here (with its own discretization by Van Loan's
  method) run on the data up to j + L, and its error covariance matches the one it predicts.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from clmpc_app.core.estimator import (
    PRIOR_STD,
    ExactEstimator,
    KalmanEstimator,
    KalmanSettings,
    SmootherEstimator,
    fixed_lag_gains,
    kalman_model,
    make_estimator,
)
from clmpc_app.core.params import Params

DT = 0.01
RAD = math.pi / 180.0
NO_W = (0.0,) * 6


class Signal:
    """Δ, δ, p, φ on the sample grid t_k = k·Δt, from closed-form Δ(t) and δ(t).

    δ is held over each sample (as the plant applies it), so ∫δ dt is a sum; Δ is integrated
    exactly through its antiderivatives ``int_delta`` (∫Δ) and ``int2_delta`` (∫∫Δ).
    """

    def __init__(self, n, delta_fn, int_delta, int2_delta, u=None, p0=0.1, phi0=0.2):
        self.t = np.arange(n) * DT
        t = self.t
        self.delta = delta_fn(t)
        self.u = np.zeros(n) if u is None else u
        # ∫δ over [0, t_k] with δ held: I_k = Σ_{m<k} u_m Δt; ∫∫δ likewise, exactly
        self.integral = np.concatenate([[0.0], np.cumsum(self.u[:-1]) * DT])
        ii = np.concatenate([[0.0], np.cumsum(self.integral[:-1] * DT + 0.5 * self.u[:-1]
                                              * DT * DT)])
        self.p = p0 + self.integral + int_delta(t) - int_delta(0.0)
        self.phi = (phi0 + p0 * t + ii + int2_delta(t) - int2_delta(0.0)
                    - int_delta(0.0) * t)

    def feed(self, est, noise=(0.0, 0.0), seed=0, w=NO_W):
        """Push every sample; return (j, Δ̂, φ̂, p̂) rows and the measurements."""
        rng = np.random.default_rng(seed)
        n = len(self.t)
        phi_m = self.phi + noise[0] * rng.standard_normal(n)
        p_m = self.p + noise[1] * rng.standard_normal(n)
        rows = []
        for k in range(n):
            truth = (float(self.phi[k]), float(self.p[k]), float(self.delta[k]))
            out = est.push(float(phi_m[k]), float(p_m[k]), float(p_m[k] - self.integral[k]),
                           w, truth)
            if out is not None:
                rows.append((k - est.lag, *out))
        return np.array(rows), phi_m, p_m


def polynomial(coef, n=400, u=None):
    """Δ(t) = Σ c_i t^i (with its integrals in closed form)."""
    poly = np.polynomial.Polynomial(coef)
    i1, i2 = poly.integ(1), poly.integ(2)
    return Signal(n, poly, i1, i2, u)


def sinusoid(amp=1.0, omega=2.0, n=600, u=None):
    return Signal(n, lambda t: amp * np.sin(omega * t),
                  lambda t: -amp / omega * np.cos(omega * t),
                  lambda t: -amp / omega**2 * np.sin(omega * t), u)


def errors(sig, rows, skip=0):
    j = rows[:, 0].astype(int)
    keep = j >= skip
    j = j[keep]
    return (rows[keep, 1] - sig.delta[j], rows[keep, 2] - sig.phi[j],
            rows[keep, 3] - sig.p[j])


# ------------------------------------------------------------------ Savitzky–Golay
@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_smoother_is_exact_on_polynomials_of_its_order(order):
    """Degree-``order`` SG on a symmetric window: Δ̂ exact for y = p − ∫δ up to degree
    ``order`` (+1 when odd); φ̂ and p̂ = ŷ + ∫δ, fitted with degree n = max(order, 2), exact
    for φ and y up to degree n (+1 when even). The input δ is a random staircase, which
    leaves y a polynomial."""
    rng = np.random.default_rng(order)
    u = np.repeat(rng.normal(size=40), 10)
    y_degree = order + 1 if order % 2 else order
    sig = polynomial(rng.normal(size=y_degree), u=u)        # Δ of degree y_degree − 1
    rows, _, _ = sig.feed(SmootherEstimator(10, DT, order))
    assert rows[0, 0] == 10 and len(rows) == len(sig.t) - 20
    assert np.max(np.abs(errors(sig, rows)[0])) < 1e-7
    n = max(order, 2)
    s_degree = n + 1 if n % 2 == 0 else n
    sig = polynomial(rng.normal(size=s_degree), u=u)        # y of degree s_degree
    assert np.max(np.abs(errors(sig, sig.feed(SmootherEstimator(10, DT, order))[0])[2])) < 1e-9
    # φ of degree s_degree needs δ = 0 (∫∫ of a staircase is no polynomial)
    sig = polynomial(rng.normal(size=s_degree - 1))
    assert np.max(np.abs(errors(sig, sig.feed(SmootherEstimator(10, DT, order))[0])[1])) < 1e-9


def test_smoother_is_not_exact_beyond_its_order():
    sig = polynomial([0.0, 0.0, 0.0, 0.0, 0.0, 30.0])        # Δ of degree 5: y of degree 6
    d_err, _, _ = errors(sig, sig.feed(SmootherEstimator(10, DT, 3))[0])
    assert np.max(np.abs(d_err)) > 1e-6


def test_smoother_on_a_sinusoid():
    """Δ = sin 2t (the reference model's bandwidth): cubic SG over ±0.1 s within 1e-4."""
    sig = sinusoid()
    d_err, phi_err, p_err = errors(sig, sig.feed(SmootherEstimator(10, DT, 3))[0])
    assert np.max(np.abs(d_err)) < 1e-4
    assert np.max(np.abs(phi_err)) < 1e-5 and np.max(np.abs(p_err)) < 1e-5


def test_smoother_lag_is_half_width():
    est = SmootherEstimator(7, DT)
    assert est.lag == 7
    # A ramp in y from sample 30: the estimate reaches the slope exactly when the window
    # has passed the corner, at centre sample 30 + h.
    sig_y = [max(0.0, (k - 30) * DT) for k in range(80)]
    outs = [est.push(0.0, y, y, NO_W, (0.0, 0.0, 0.0)) for y in sig_y]
    k_full = next(k for k, o in enumerate(outs) if o is not None and abs(o[0] - 1.0) < 1e-9)
    assert k_full - est.lag == 30 + est.lag


# ------------------------------------------------------------------ Kalman
def test_kalman_is_exact_on_the_polynomials_of_its_model():
    """Δ linear in time is what the model generates without process noise (s constant):
    once the prior has washed out, Δ̂, φ̂ and p̂ are exact, with any input δ."""
    rng = np.random.default_rng(3)
    u = np.repeat(rng.normal(size=60), 10)
    sig = polynomial([0.7, -1.3], n=600, u=u)
    rows, _, _ = sig.feed(KalmanEstimator(KalmanSettings()))
    assert rows[0, 0] == 10
    d_err, phi_err, p_err = errors(sig, rows, skip=300)
    assert np.max(np.abs(d_err)) < 1e-6
    assert np.max(np.abs(phi_err)) < 1e-9 and np.max(np.abs(p_err)) < 1e-8


def test_kalman_on_a_sinusoid():
    """Δ = sin 2t: the smoothness prior (q = 15 rad²/s⁷ against σ = 0.1°, 0.5 deg/s) costs a
    small bias: within 0.2 % of the amplitude after the first second."""
    sig = sinusoid()
    d_err, phi_err, p_err = errors(sig, sig.feed(KalmanEstimator(KalmanSettings()))[0],
                                   skip=100)
    assert np.max(np.abs(d_err)) < 2e-3
    assert np.max(np.abs(phi_err)) < 2e-5 and np.max(np.abs(p_err)) < 5e-4


def test_kalman_input_gain_follows_the_kinks_of_delta():
    """Δ = a·p (so ∂Δ/∂p = a) with a staircase δ: Δ̇ jumps by a·Δδ at every step of δ. With
    W₂ = a the input gain predicts the jumps and Δ̂ is several times closer than the
    smooth-in-time model's (what is left: the kinks of s = a²p, one derivative higher)."""
    a, n = -2.2, 800
    rng = np.random.default_rng(4)
    u = np.repeat(rng.uniform(-8.0, 8.0, size=n // 20), 20)
    # ṗ = u + a p, Δ = a p, φ̇ = p, integrated exactly with u held
    p, phi = np.zeros(n), np.zeros(n)
    p[0] = 0.1
    e = math.exp(a * DT)
    for k in range(n - 1):
        p[k + 1] = e * p[k] + (e - 1.0) / a * u[k]
        phi[k + 1] = phi[k] + (e - 1.0) / a * p[k] + ((e - 1.0) / a - DT) / a * u[k]
    sig = polynomial([0.0], n=n, u=u)
    sig.p, sig.phi, sig.delta = p, phi, a * p
    w = (0.0, 0.0, a, 0.0, 0.0, 0.0)
    with_gain = errors(sig, sig.feed(KalmanEstimator(KalmanSettings()), w=w)[0], skip=100)[0]
    without = errors(sig, sig.feed(KalmanEstimator(KalmanSettings(input_gain=False)),
                                   w=w)[0], skip=100)[0]
    rms = [float(np.sqrt(np.mean(x**2))) for x in (with_gain, without)]
    assert rms[0] < 0.03 and rms[1] > 5 * rms[0]


def van_loan(a, b_in, b_noise, q, dt):
    """(F, G, Q_d) of ẋ = A x + B δ + b w by matrix exponentials (Van Loan, 1978)."""
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n], m[:n, n:], m[n:, n:] = -a, q * np.outer(b_noise, b_noise), a.T
    e = scipy.linalg.expm(m * dt)
    f = e[n:, n:].T
    qd = f @ e[:n, n:]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n] = a, b_in
    g = scipy.linalg.expm(aug * dt)[:n, n]
    return f, g, 0.5 * (qd + qd.T)


def rts(z, u, f, g, h, qd, r, p0):
    """Kalman filter + Rauch–Tung–Striebel smoother over all of ``z``: (x̂ˢ, Pˢ)."""
    n, steps = f.shape[0], len(z)
    xp, pp = np.zeros(n), p0.copy()
    xf, pf, xps, pps = [], [], [], []
    for k in range(steps):
        if k:
            xp, pp = f @ xf[-1] + g * u[k - 1], f @ pf[-1] @ f.T + qd
        xps.append(xp)
        pps.append(pp)
        gain = pp @ h.T @ np.linalg.inv(h @ pp @ h.T + r)
        xf.append(xp + gain @ (z[k] - h @ xp))
        pf.append((np.eye(n) - gain @ h) @ pp)
    xs, ps = [xf[-1]], [pf[-1]]
    for k in range(steps - 2, -1, -1):
        c = pf[k] @ f.T @ np.linalg.inv(pps[k + 1])
        xs.insert(0, xf[k] + c @ (xs[0] - xps[k + 1]))
        ps.insert(0, pf[k] + c @ (ps[0] - pps[k + 1]) @ c.T)
    return np.array(xs), ps


@pytest.mark.parametrize("beta", [0.0, 1.7])
def test_the_kalman_model_is_the_exact_discretization(beta):
    """F, G and Q_d of :func:`kalman_model` equal Van Loan's matrix exponentials of the
    continuous model φ̇ = p, ṗ = δ + Δ, Δ̇ = s + β δ, ṡ = w (w of density q)."""
    s = KalmanSettings(q=40.0)
    f, g, h, qd, r = kalman_model(s, beta)
    f_ref, g_ref, qd_ref = van_loan(np.diag([1.0, 1.0, 1.0], k=1),
                                    np.array([0.0, 1.0, beta, 0.0]),
                                    np.array([0.0, 0.0, 0.0, 1.0]), s.q, s.dt)
    np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(g, g_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(qd, qd_ref, rtol=1e-9, atol=1e-18)
    assert h.tolist() == np.eye(2, 4).tolist()
    assert r.tolist() == np.diag([s.sigma_phi ** 2, s.sigma_p ** 2]).tolist()


@pytest.mark.parametrize("beta", [0.0, 1.7])
def test_kalman_fixed_lag_equals_rts_on_the_data_up_to_j_plus_lag(beta):
    """On arbitrary data (random measurements and inputs) the fixed-lag estimate of sample j
    is the RTS smoother's estimate of x_j from samples 0 … j + L, through the gains' transient
    and after; with W = (0, 0, β, 0, 0, 0) the input gain β̂ = β is constant."""
    s = KalmanSettings(lag=6, q=40.0)
    a = np.diag([1.0, 1.0, 1.0], k=1)
    f, g, qd = van_loan(a, np.array([0.0, 1.0, beta, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]),
                        s.q, s.dt)
    h = np.eye(2, 4)
    r = np.diag([s.sigma_phi**2, s.sigma_p**2])
    p0 = np.diag(np.square(PRIOR_STD))
    rng = np.random.default_rng(11)
    n = 70
    z = np.cumsum(rng.normal(size=(n, 2)) * 0.01, axis=0) + 0.3
    u = rng.normal(size=n) * 3.0
    integral = np.concatenate([[0.0], np.cumsum(u[:-1]) * s.dt])
    est = KalmanEstimator(s)
    w = (0.0, 0.0, beta, 0.0, 0.0, 0.0)
    got = {}
    for k in range(n):
        out = est.push(float(z[k, 0]), float(z[k, 1]), float(z[k, 1] - integral[k]), w,
                       (0.0, 0.0, 0.0))
        if out is not None:
            got[k - s.lag] = out
    assert min(got) == s.lag and max(got) == n - 1 - s.lag
    for j, (d_hat, phi_hat, p_hat) in got.items():
        xs, _ = rts(z[: j + s.lag + 1], u, f, g, h, qd, r, p0)
        np.testing.assert_allclose([phi_hat, p_hat, d_hat], xs[j, [0, 1, 2]],
                                   rtol=1e-7, atol=1e-9, err_msg=f"sample {j}")


def test_kalman_steady_covariance_matches_rts_and_the_errors():
    """The steady smoothed covariance of :class:`FixedLagGains` is the RTS covariance at lag
    L far into a run, and the errors on data the model generates have that covariance."""
    s = KalmanSettings()
    gains = fixed_lag_gains(s)
    assert fixed_lag_gains(s) is gains          # computed once per settings
    a = np.diag([1.0, 1.0, 1.0], k=1)
    f, g, qd = van_loan(a, np.array([0.0, 1.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]),
                        s.q, s.dt)
    h, r = np.eye(2, 4), np.diag([s.sigma_phi**2, s.sigma_p**2])
    _, ps = rts(np.zeros((400 + s.lag + 1, 2)), np.zeros(500), f, g, h, qd, r,
                np.diag(np.square(PRIOR_STD)))
    np.testing.assert_allclose(gains.smoothed_cov, ps[400], rtol=1e-6)
    # Monte Carlo: the model itself (white w of density q), measured with the assumed noise
    rng = np.random.default_rng(5)
    n = 40000
    chol = np.linalg.cholesky(qd + 1e-30 * np.eye(4))
    x = np.zeros((n, 4))
    x[0] = (0.1, 0.2, 1.0, 0.0)
    for k in range(n - 1):
        x[k + 1] = f @ x[k] + chol @ rng.standard_normal(4)
    zm = x[:, :2] + rng.standard_normal((n, 2)) * np.sqrt(np.diag(r))
    est = KalmanEstimator(s)
    rows = []
    for k in range(n):
        out = est.push(float(zm[k, 0]), float(zm[k, 1]), float(zm[k, 1]), NO_W,
                       (0.0, 0.0, 0.0))
        if out is not None:
            rows.append((k - s.lag, *out))
    rows = np.array(rows[500:])
    j = rows[:, 0].astype(int)
    err = np.column_stack([rows[:, 2] - x[j, 0], rows[:, 3] - x[j, 1], rows[:, 1] - x[j, 2]])
    predicted = np.sqrt(np.diag(gains.smoothed_cov)[[0, 1, 2]])
    np.testing.assert_allclose(err.std(axis=0), predicted, rtol=0.06)


# ------------------------------------------------------------------ noise, every estimator
NOISE = (0.1 * RAD, 0.5 * RAD)   # the σ_φ = 0.1°, σ_p = 0.5 deg/s


def raw_finite_difference_var(sig, p_m):
    """Variance of the error of (p̃_{k+1} − p̃_k)/Δt − δ_k against Δ at the midpoint."""
    fd = np.diff(p_m) / DT - sig.u[:-1]
    mid = 0.5 * (sig.delta[1:] + sig.delta[:-1])
    return float(np.var(fd - mid))


@pytest.mark.parametrize(("make", "factor", "state_factor"), [
    (lambda: SmootherEstimator(10, DT, 3), 150.0, 6.0),
    (lambda: SmootherEstimator(10, DT, 1), 1000.0, 6.0),
    (lambda: KalmanEstimator(KalmanSettings()), 2000.0, 15.0),
], ids=["smoother-cubic", "smoother-slope", "kalman"])
def test_noise_is_filtered_by_the_stated_factor(make, factor, state_factor):
    """With σ_φ = 0.1°, σ_p = 0.5 deg/s on a sinusoidal Δ, the error variance of Δ̂ is below
    the raw finite difference's by ``factor`` (the raw one is about 1.5 (rad/s²)²), and that
    of φ̂, p̂ below the raw measurement's by ``state_factor``. Each run builds its estimator
    (a stateful one built at collection would carry a first run's state into a second)."""
    est = make()
    rng = np.random.default_rng(8)
    u = np.repeat(rng.normal(size=300) * 0.5, 10)
    sig = sinusoid(n=3000, u=u)
    rows, _, p_m = sig.feed(est, NOISE, seed=9)
    d_err, phi_err, p_err = errors(sig, rows, skip=100)
    assert np.var(d_err) * factor < raw_finite_difference_var(sig, p_m)
    assert np.var(phi_err) * state_factor < NOISE[0] ** 2
    assert np.var(p_err) * state_factor < NOISE[1] ** 2


def test_exact_returns_the_truth_without_lag():
    est = ExactEstimator()
    assert est.lag == 0 and est.needs_truth
    assert est.push(9.0, 9.0, 9.0, NO_W, (0.1, -0.2, 1.5)) == (1.5, 0.1, -0.2)


def test_make_estimator_follows_the_parameters():
    p = Params()
    assert isinstance(make_estimator(p), KalmanEstimator)
    k = make_estimator(p.replace({"adaptive.kalman_lag": 14, "adaptive.kalman_q": 3.0,
                                  "adaptive.kalman_sigma_phi": 0.2,
                                  "adaptive.kalman_input_gain": False}))
    assert k.lag == 14 and k.settings == KalmanSettings(14, 0.01, 0.2 * RAD, 0.5 * RAD, 3.0,
                                                        False)
    sg = make_estimator(p.replace({"adaptive.derivative": "smoother",
                                   "adaptive.smoother_half_width": 7,
                                   "adaptive.smoother_order": 2}))
    assert isinstance(sg, SmootherEstimator) and sg.lag == 7 and sg.smoother.order == 2
    assert isinstance(make_estimator(p.replace({"adaptive.derivative": "exact"})),
                      ExactEstimator)


# ------------------------------------------------------------------ in the closed loop
@pytest.mark.patches_core
@pytest.mark.parametrize("kind", ["kalman", "smoother", "exact"])
def test_stored_points_and_the_residual_use_the_smoothed_state(kind):
    """With σ = (0.1°, 0.5 deg/s), the regressor of every stored point is φ(x̂_j) at the
    estimator's smoothed state, far closer to the true x_j than the measurement, and the switch
    residual of each sample is Wᵀφ(x̂_j) − Δ̂_j of the same point (``exact``: the true state)."""
    from clmpc_app.config import presets
    from clmpc_app.core.closed_loop import Simulation
    from clmpc_app.core.plant import basis_tuple, dot6

    sim = Simulation(presets.load("paper").replace({
        "adaptive.derivative": kind, "plant.noise": (0.1, 0.5), "sim.duration": 12.0}))
    truth: list[tuple[float, float]] = []
    offered: list[tuple[int, tuple[float, ...], float]] = []
    pushed: list[float] = []
    offer, push = sim.stack.offer, sim.supervisor.push

    def offer_traced(z, dhat, state=None):
        offered.append((sim.k - sim.estimator.lag, z, dhat))
        return offer(z, dhat, state)

    def push_traced(residual, x_norm):
        pushed.append(residual)
        return push(residual, x_norm)

    sim.stack.offer, sim.supervisor.push = offer_traced, push_traced
    while not sim.done:
        truth.append((sim.phi, sim.p))
        w = sim.w
        n = len(offered)
        sim.step()
        if len(offered) > n:       # the residual pushed this step is of the offered point
            _, z, dhat = offered[-1]
            assert pushed[-1] == pytest.approx(dot6(w, z) - dhat, abs=1e-12)
    err_phi = np.array([z[1] - truth[j][0] for j, z, _ in offered])
    err_p = np.array([z[2] - truth[j][1] for j, z, _ in offered])
    for _, z, _ in offered[:50]:
        assert z == pytest.approx(basis_tuple(z[1], z[2]), abs=1e-15)   # a regressor φ(x̂)
    if kind == "exact":
        assert np.max(np.abs(err_phi)) == 0.0 and np.max(np.abs(err_p)) == 0.0
    else:
        assert np.sqrt(np.mean(err_phi**2)) < NOISE[0] / 2.5
        assert np.sqrt(np.mean(err_p**2)) < NOISE[1] / 2.5
