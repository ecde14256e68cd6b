"""The adaptive law (eqs. 9, 10, 18) against a direct numpy statement of the equations.

For random weights, regressors, tracking errors and stacks, in every mode (adaptive with and
without σ-modification, MPC; empty, partial and full stack; with and without stored data;
stored-data term averaged or summed), one step of :class:`AdaptiveLaw` must equal W + Δt Ẇ
with Ẇ written out here from the paper:

    adaptive: Ẇ = −Γ_W φ(x) eᵀPB − (Γ_Wb/c) Σ_j φ(x_j) ε_j − [until full rank] Γ_W κ W
    MPC:      Ẇ = −(Γ/c) Σ_j φ(x_j) ε_j,        ε_j = Wᵀφ(x_j) − Δ̂_j,

with c = p (``adaptive.stack_average = true``, eq. 10 as read here) or c = 1 (false, the sum
of Chowdhary and Johnson's CL-MRAC).
"""

import itertools

import numpy as np
import pytest
import scipy.linalg
from oracles import basis, cl_gradient

from clmpc_app.core.adaptive_law import AdaptiveGains, AdaptiveLaw, lyapunov_p, weight_rate
from clmpc_app.core.history_stack import HistoryStack
from clmpc_app.core.params import Params

W_STAR = np.array([0.8, 6.2314, 2.1918, -0.6245, 0.0095, 0.0214])


def stack_with(n_offers: int, seed: int) -> HistoryStack:
    """A stack fed ``n_offers`` random points with noisy Δ̂ (0: empty; few: partial rank)."""
    rng = np.random.default_rng(seed)
    stack = HistoryStack(10)
    for _ in range(n_offers):
        z = basis(*rng.uniform(-1.2, 1.2, size=2))
        stack.offer(tuple(z.tolist()), float(W_STAR @ z + 0.3 * rng.standard_normal()))
    return stack


def stored_sum(z, dhat, w):
    """Σ_j φ(x_j) ε_j with ε_j = Wᵀφ(x_j) − Δ̂_j, one stored point at a time."""
    total = np.zeros(z.shape[0])
    for j in range(z.shape[1]):
        total += z[:, j] * (float(w @ z[:, j]) - dhat[j])
    return total


def expected_step(w, phi_x, e, stack, *, dt, k, q, gamma_w, gamma_wb, kappa, gamma_mpc,
                  stored_data, mpc_mode, average=True):
    """W + Δt Ẇ from the equations, with P from scipy's Lyapunov solver."""
    a = np.array([[0.0, 1.0], [-k[0], -k[1]]])
    p_mat = scipy.linalg.solve_continuous_lyapunov(a.T, -np.diag(q))   # AᵀP + PA = −Q
    pb = p_mat @ np.array([0.0, 1.0])
    z, dhat = stack.z[:, : stack.count], stack.dhat[: stack.count]
    rate = np.zeros(6)
    if stored_data:
        gain = gamma_mpc if mpc_mode else gamma_wb
        if average:
            rate -= gain * cl_gradient(z, dhat, w)
        else:
            rate -= gain * stored_sum(z, dhat, w)
    if not mpc_mode:
        rate -= gamma_w * phi_x * (e @ pb)
        if stack.rank < 6:
            rate -= gamma_w * kappa * w
    return w + dt * rate


CASES = list(itertools.product(
    (0, 3, 400),              # offers: empty, partial rank, full rank with replacements
    (False, True),            # MPC mode
    (True, False),            # stored data (clmpc/clmrac) or not (mrac)
    (0.0, 0.05),              # κ: σ-modification off / on
    (True, False),            # stored-data term averaged (1/p) or summed
))


@pytest.mark.parametrize(("offers", "mpc_mode", "stored", "kappa", "average"), CASES)
def test_one_step_equals_the_equations(offers, mpc_mode, stored, kappa, average):
    rng = np.random.default_rng(offers * 7 + 3 * mpc_mode + stored)
    stack = stack_with(offers, seed=offers)
    if offers == 400:
        assert stack.full_rank and stack.count == stack.capacity
    elif offers == 3:
        assert 0 < stack.rank < 6
    controller = "clmrac" if stored else "mrac"
    params = Params({"controller": controller, "adaptive.K": (3.0, 1.5),
                     "adaptive.Q": (2.0, 0.5), "adaptive.gamma_w": 5.0,
                     "adaptive.gamma_wb": 7.0, "adaptive.kappa": kappa, "mpc.gamma": 4.0,
                     "adaptive.stack_average": average, "sim.dt": 0.02, "mpc.dt": 0.04})
    gains = AdaptiveGains.from_params(params)
    law = AdaptiveLaw(gains)
    for _ in range(5):
        w = rng.normal(size=6) * 3.0
        phi_x = basis(*rng.uniform(-1.2, 1.2, size=2))
        e = rng.normal(size=2) * 0.2
        got = law.step(tuple(w.tolist()), tuple(phi_x.tolist()), float(e[0]), float(e[1]),
                       stack, mpc_mode)
        want = expected_step(w, phi_x, e, stack, dt=0.02, k=(3.0, 1.5), q=(2.0, 0.5),
                             gamma_w=5.0, gamma_wb=7.0, kappa=kappa, gamma_mpc=4.0,
                             stored_data=stored and offers > 0, mpc_mode=mpc_mode,
                             average=average)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        plain = w + 0.02 * weight_rate(gains, w, phi_x, e, stack, mpc_mode)
        np.testing.assert_allclose(got, plain, rtol=1e-12, atol=1e-12)
        assert all(type(v) is float for v in got)


def test_the_stored_data_term_is_tested_with_weight():
    """Guard against a vacuous comparison: the stored-data term moves W by far more than the
    tolerance, so scaling it (e.g. by 0.9) fails the test above."""
    stack = stack_with(400, seed=400)
    w = np.zeros(6)
    step = 0.02 * 7.0 * cl_gradient(stack.z[:, : stack.count], stack.dhat[: stack.count], w)
    assert np.max(np.abs(0.1 * step)) > 1e-6


def test_the_map_follows_the_stack_the_mode_and_the_gains():
    """The cached [M | c] is rebuilt when the stack's data, the mode or the gains (the
    averaging included) change."""
    params = Params({"controller": "clmrac"})
    law = AdaptiveLaw(AdaptiveGains.from_params(params))
    stack = stack_with(3, seed=1)
    w, phi_x = (0.5,) * 6, tuple(basis(0.3, -0.2).tolist())
    kw = dict(dt=0.01, k=(4.0, 2.0), q=(1.0, 1.0), gamma_w=6.0, gamma_wb=6.0, kappa=0.01,
              gamma_mpc=6.0, stored_data=True)

    def check(mpc_mode, **over):
        got = law.step(w, phi_x, 0.1, -0.05, stack, mpc_mode)
        want = expected_step(np.array(w), np.array(phi_x), np.array([0.1, -0.05]), stack,
                             mpc_mode=mpc_mode, **{**kw, **over})
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)

    check(False)
    rng = np.random.default_rng(5)
    while not stack.full_rank:            # new data: σ-modification ends at full rank
        z = basis(*rng.uniform(-1.2, 1.2, size=2))
        stack.offer(tuple(z.tolist()), float(W_STAR @ z))
    check(False)
    check(True)
    law.retune(AdaptiveGains.from_params(params.replace({"mpc.gamma": 2.0})))
    check(True, gamma_mpc=2.0)
    law.retune(AdaptiveGains.from_params(params.replace({"mpc.gamma": 2.0,
                                                         "adaptive.stack_average": False})))
    check(True, gamma_mpc=2.0, average=False)
    check(False, average=False)
    stack.purge()
    check(False)


def test_lyapunov_p_matches_scipy():
    k, q = (4.0, 2.0), (1.0, 3.0)
    a = np.array([[0.0, 1.0], [-k[0], -k[1]]])
    np.testing.assert_allclose(lyapunov_p(k, q),
                               scipy.linalg.solve_continuous_lyapunov(a.T, -np.diag(q)),
                               rtol=1e-12, atol=1e-12)
