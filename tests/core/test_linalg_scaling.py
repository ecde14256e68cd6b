"""expm's scaling and squaring on matrices of large norm (the MPC discretizes 3 × 3 blocks
with ‖A Δt‖ well above the Taylor range when gains or Δt_MPC are large), against scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from clmpc_app.core.linalg import expm


@pytest.mark.parametrize("scale", [3.0, 20.0, 60.0])
def test_expm_of_large_norm_matrices_matches_scipy(scale):
    rng = np.random.default_rng(int(scale))
    skew = rng.normal(size=(3, 3))
    a = scale * (skew - skew.T) / np.abs(skew - skew.T).sum(axis=1).max()  # a rotation
    assert np.abs(a).sum(axis=1).max() == pytest.approx(scale)
    got = expm(a)
    np.testing.assert_allclose(got, scipy.linalg.expm(a), rtol=0, atol=1e-12)
    np.testing.assert_allclose(got @ got.T, np.eye(3), atol=1e-12)       # orthogonal
    damped = a - 0.1 * scale * np.eye(3)                                  # and decaying
    np.testing.assert_allclose(expm(damped), scipy.linalg.expm(damped), rtol=1e-11,
                               atol=1e-300)
