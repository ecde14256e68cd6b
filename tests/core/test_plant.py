"""Plant, basis and integrator (eqs. 38–39), and the Lyapunov P of eq. (8)."""

import numpy as np
import pytest
from oracles import basis, rk4, wing_rock

from clmpc_app.core.adaptive_law import error_dynamics, lyapunov_p
from clmpc_app.core.params import PAPER_W
from clmpc_app.core.plant import basis_tuple, rk4_step, uncertainty

W = np.array(PAPER_W)


def test_basis_elements_and_uncertainty_agree():
    rng = np.random.default_rng(1)
    for phi, p in rng.uniform(-1.5, 1.5, size=(50, 2)):
        b = basis(phi, p)
        assert b.shape == (6,)
        np.testing.assert_allclose(b, [1.0, phi, p, abs(phi) * p, abs(p) * p, phi**3])
        assert uncertainty(phi, p, W) == pytest.approx(W @ b, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(basis_tuple(phi, p), b, rtol=0, atol=0)


def test_basis_derivatives_against_finite_differences():
    """∂φ(x)/∂x by central differences matches the analytic derivative away from φ = 0, p = 0."""
    rng = np.random.default_rng(2)
    h = 1e-6
    for phi, p in rng.uniform(0.1, 1.2, size=(20, 2)) * rng.choice([-1, 1], size=(20, 2)):
        d_phi = (basis(phi + h, p) - basis(phi - h, p)) / (2 * h)
        d_p = (basis(phi, p + h) - basis(phi, p - h)) / (2 * h)
        s_phi = np.sign(phi)
        np.testing.assert_allclose(d_phi, [0, 1, 0, s_phi * p, 0, 3 * phi**2], atol=1e-6)
        np.testing.assert_allclose(d_p, [0, 0, 1, abs(phi), 2 * abs(p), 0], atol=1e-6)


def test_plant_rhs_against_finite_differences_of_the_trajectory():
    """(x(t+h) − x(t−h)) / 2h of the integrated plant equals the right-hand side f(x, δ)."""
    phi, p, delta, h = 0.4, -0.7, 1.3, 1e-4
    fwd = rk4_step(phi, p, delta, W, h)
    bwd = rk4_step(phi, p, delta, W, -h)
    fd = (np.array(fwd) - np.array(bwd)) / (2 * h)
    np.testing.assert_allclose(fd, wing_rock(phi, p, delta, W), rtol=1e-7)
    assert wing_rock(phi, p, delta, W)[1] == pytest.approx(delta + W @ basis(phi, p))


def test_rk4_is_fourth_order():
    """Halving the step divides the global error by about 2⁴ (against a fine reference)."""
    def integrate(dt, t_end=2.0):
        x = (0.3, 0.0)
        for _ in range(round(t_end / dt)):
            x = rk4_step(*x, 0.5, W, dt)
        return np.array(x)

    ref = integrate(1e-4)
    errors = [np.linalg.norm(integrate(dt) - ref) for dt in (0.04, 0.02, 0.01)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 3.7) and np.all(orders < 4.3), orders


def test_generic_rk4_matches_exponential():
    x = np.array([1.0])
    for _ in range(100):
        x = rk4(lambda v: -v, x, 0.01)
    assert x[0] == pytest.approx(np.exp(-1.0), rel=1e-9)


@pytest.mark.parametrize("k", [(4.0, 2.0), (1.0, 0.5), (25.0, 7.0)])
def test_lyapunov_p_solves_the_equation(k):
    q = (1.0, 2.0)
    p = lyapunov_p(k, q)
    a = error_dynamics(k)
    np.testing.assert_allclose(a.T @ p + p @ a + np.diag(q), 0.0, atol=1e-12)
    np.testing.assert_allclose(p, p.T, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(p) > 0)


def test_written_out_rk4_equals_generic_rk4_of_wing_rock():
    rng = np.random.default_rng(4)
    for phi, p, delta in rng.uniform(-1.5, 1.5, size=(30, 3)):
        f = lambda x, d=delta: np.array(wing_rock(x[0], x[1], d, W))  # noqa: E731
        np.testing.assert_allclose(rk4_step(phi, p, delta, W, 0.01), rk4(f, np.array([phi, p]),
                                                                          0.01), rtol=1e-13,
                                   atol=1e-15)
