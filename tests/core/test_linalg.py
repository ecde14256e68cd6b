"""The numpy-only helpers against scipy's reference implementations."""

import numpy as np
import pytest
from scipy.linalg import expm as scipy_expm
from scipy.linalg import solve_continuous_lyapunov
from scipy.signal import savgol_coeffs

from clmpc_app.core.linalg import expm, savgol_derivative_coeffs, solve_lyapunov


@pytest.mark.parametrize("seed", range(6))
def test_expm_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3)) * (0.05 if seed < 3 else 5.0)
    np.testing.assert_allclose(expm(a), scipy_expm(a), rtol=1e-12, atol=1e-13)


def test_expm_of_zero_and_of_a_rotation():
    np.testing.assert_array_equal(expm(np.zeros((2, 2))), np.eye(2))
    th = 0.7
    np.testing.assert_allclose(expm(np.array([[0.0, -th], [th, 0.0]])),
                               [[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]],
                               atol=1e-15)


def test_lyapunov_matches_scipy():
    a = np.array([[0.0, 1.0], [-4.0, -2.0]])
    q = np.diag([1.0, 3.0])
    np.testing.assert_allclose(solve_lyapunov(a, q), solve_continuous_lyapunov(a.T, -q),
                               atol=1e-13)


@pytest.mark.parametrize("h, order", [(10, 3), (5, 2), (20, 3), (3, 4)])
def test_savgol_matches_scipy(h, order):
    ours = savgol_derivative_coeffs(h, order, 0.01)
    ref = savgol_coeffs(2 * h + 1, order, deriv=1, delta=0.01, use="dot")
    np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-9)
