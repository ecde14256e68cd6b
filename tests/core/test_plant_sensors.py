"""The wing-rock plant object around the RK4 step: its sensors (seeded white noise), the
scheduled plant changes with their 1e-9 s tolerance, and a change of W*."""

from __future__ import annotations

import math

import numpy as np
import pytest
from oracles import rk4, wing_rock

from clmpc_app.core.params import Params
from clmpc_app.core.plant import PlantSettings, WingRockPlant

RAD = math.pi / 180.0
W = (0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214)


def test_settings_from_params_convert_the_noise_to_radians():
    s = PlantSettings.from_params(Params({"plant.noise": [0.1, 0.5], "plant.W": list(W)}))
    assert s.w_true == W and all(type(w) is float for w in s.w_true)
    assert s.noise == pytest.approx((0.1 * RAD, 0.5 * RAD), rel=1e-15)


def test_noise_free_sensors_return_the_state():
    plant = WingRockPlant(PlantSettings(W, (0.0, 0.0)), (0.2, -0.1), seed=3)
    assert plant.measure() == (0.2, -0.1)


@pytest.mark.parametrize("noise", [(0.01, 0.02), (0.01, 0.0), (0.0, 0.02)])
def test_noise_is_the_seeded_normal_draw_scaled_per_channel(noise):
    plant = WingRockPlant(PlantSettings(W, noise), (0.2, -0.1), seed=7)
    rng = np.random.default_rng(7)
    for _ in range(5):
        n0, n1 = rng.standard_normal(2)
        assert plant.measure() == (0.2 + noise[0] * n0, -0.1 + noise[1] * n1)


def test_noise_free_samples_draw_nothing_from_the_generator():
    """Switching the noise on later (a live retune) starts the seeded sequence at its start."""
    plant = WingRockPlant(PlantSettings(W, (0.0, 0.0)), (0.2, -0.1), seed=11)
    for _ in range(3):
        plant.measure()
    plant.settings = PlantSettings(W, (0.01, 0.02))
    n0, n1 = np.random.default_rng(11).standard_normal(2)
    assert plant.measure() == (0.2 + 0.01 * n0, -0.1 + 0.02 * n1)


def test_scheduled_changes_fall_due_once_with_a_nanosecond_tolerance():
    w1, w2, w3 = (1.0,) * 6, (2.0,) * 6, (3.0,) * 6
    plant = WingRockPlant(PlantSettings(W, (0.0, 0.0)), (0.0, 0.0), seed=0,
                          changes=[(1.0, w1), (1.0, w2), (1.5, w3)])
    assert plant.due_changes(0.5) == []
    assert plant.due_changes(1.0 - 1e-6) == []
    assert (1.0 - 1e-9) + 1e-9 == 1.0                     # t + tolerance lands exactly on 1
    assert plant.due_changes(1.0 - 1e-9) == [w1, w2]      # both at t = 1, in order
    assert plant.due_changes(1.0) == []                   # not again
    assert plant.due_changes(1.4) == []
    assert plant.due_changes(1.5) == [w3]
    assert plant.due_changes(100.0) == []


def test_a_change_of_w_star_moves_the_dynamics_and_keeps_the_noise():
    plant = WingRockPlant(PlantSettings(W, (0.01, 0.0)), (0.3, 0.2), seed=0)
    w_new = np.array([0.1, -0.4, 0.3, 0.2, -0.05, 0.7])
    plant.set_true_weights(w_new)
    assert plant.settings.w_true == tuple(w_new.tolist())
    assert all(type(w) is float for w in plant.settings.w_true)
    assert plant.settings.noise == (0.01, 0.0)
    plant.advance(0.5, 0.01)
    want = rk4(lambda x: np.array(wing_rock(x[0], x[1], 0.5, w_new)), np.array([0.3, 0.2]),
               0.01)
    np.testing.assert_allclose((plant.phi, plant.p), want, rtol=1e-13, atol=1e-15)
