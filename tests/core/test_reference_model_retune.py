"""The reference model of eq. (5) after a live retune of ω_n and ζ: the exact (ZOH)
discretization is recomputed, checked against a fine RK4 integration of the continuous model."""

from __future__ import annotations

import numpy as np
import pytest
from oracles import rk4

from clmpc_app.core.params import Params
from clmpc_app.core.reference_model import ReferenceModel, ReferenceModelSettings

DT = 0.01


def continuous_step(x, r, wn, zeta, dt=DT, substeps=20):
    """x = (φ_rm, p_rm) after dt with r held, by RK4 on ẍ = ω_n²(r − φ) − 2ζω_n ṗ."""
    def f(s):
        return np.array([s[1], wn * wn * (r - s[0]) - 2.0 * zeta * wn * s[1]])

    x = np.asarray(x, dtype=float)
    for _ in range(substeps):
        x = rk4(f, x, dt / substeps)
    return x


def run_model(model, rs):
    out = []
    for r in rs:
        model.step(r)
        out.append((model.phi, model.p))
    return np.array(out)


def run_oracle(x, rs, wn, zeta):
    out = []
    for r in rs:
        x = continuous_step(x, r, wn, zeta)
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize(("wn", "zeta"), [(2.0, 0.5), (4.0, 0.9), (1.0, 1.2)])
def test_step_is_the_exact_discretization(wn, zeta):
    model = ReferenceModel(wn, zeta, DT)
    model.reset(0.1, -0.2)
    rs = np.linspace(0.0, 0.5, 40)
    np.testing.assert_allclose(run_model(model, rs), run_oracle((0.1, -0.2), rs, wn, zeta),
                               rtol=0, atol=1e-10)


def test_retune_recomputes_the_discretization_and_keeps_the_state():
    model = ReferenceModel(2.0, 0.5, DT)
    model.reset(0.3, 0.1)
    model.retune(ReferenceModelSettings(wn=5.0, zeta=0.8))
    assert (model.wn, model.zeta) == (5.0, 0.8)
    assert (model.phi, model.p) == (0.3, 0.1)
    rs = [0.2] * 50
    np.testing.assert_allclose(run_model(model, rs), run_oracle((0.3, 0.1), rs, 5.0, 0.8),
                               rtol=0, atol=1e-10)
    # the feed-forward ν_rm uses the new ω_n, ζ
    phi, p = model.phi, model.p
    assert model.accel(0.7) == pytest.approx(25.0 * (0.7 - phi) - 2.0 * 0.8 * 5.0 * p,
                                             rel=1e-14)


def test_retune_of_one_value_only():
    for settings in (ReferenceModelSettings(wn=2.0, zeta=0.9), ReferenceModelSettings(3.0, 0.5)):
        model = ReferenceModel(2.0, 0.5, DT)
        model.retune(settings)
        rs = [1.0] * 30
        np.testing.assert_allclose(run_model(model, rs),
                                   run_oracle((0.0, 0.0), rs, settings.wn, settings.zeta),
                                   rtol=0, atol=1e-10)


def test_retune_to_the_same_values_changes_nothing():
    a, b = ReferenceModel(2.0, 0.5, DT), ReferenceModel(2.0, 0.5, DT)
    b.retune(ReferenceModelSettings(2.0, 0.5))
    rs = np.sin(np.arange(100) * 0.05)
    np.testing.assert_array_equal(run_model(a, rs), run_model(b, rs))


def test_settings_from_params():
    s = ReferenceModelSettings.from_params(Params({"reference_model.wn": 3.5,
                                                   "reference_model.zeta": 0.7}))
    assert (s.wn, s.zeta) == (3.5, 0.7)
