"""The MPC posed in increments and solved in inputs: both coordinate choices give the same
plan, and the plan's time grid is that of the prediction horizon."""

from __future__ import annotations

import numpy as np
import pytest

from clmpc_app.core.mpc import IncrementalMPC, MPCSettings

A_M = np.array([[0.0, 1.0], [-4.0, -2.0]])   # ideal system (17) with the default K_M, K_B
B_M = np.array([[0.0], [4.0]])
CASES = [((0.1, -0.2), 0.05, 0.3, -1.0, 1.0, 2.0),      # unconstrained
         ((0.3, 0.5), 0.2, -0.4, -0.3, 0.3, 0.6),       # input and rate bounds active
         ((-0.2, 0.1), -0.1, 0.5, -2.0, 0.05, 1.0)]


@pytest.mark.parametrize("args", CASES)
def test_input_and_increment_coordinates_give_the_same_plan(args):
    s = MPCSettings(eps=1e-9, max_iter=200_000)
    by_u = IncrementalMPC(A_M, B_M, s)
    by_du = IncrementalMPC(A_M, B_M, s, coordinates="increment")
    assert (by_u.coordinates, by_du.coordinates) == ("input", "increment")
    a, b = by_u.solve(*args), by_du.solve(*args)
    assert a.ok and b.ok
    np.testing.assert_allclose(a.nu_plan, b.nu_plan, atol=1e-6)
    np.testing.assert_allclose(a.du, b.du, atol=1e-6)
    assert a.nu_prev == b.nu_prev == args[1]
    lo, hi = args[3], args[4]
    assert np.all(b.nu_plan >= lo - 1e-6) and np.all(b.nu_plan <= hi + 1e-6)


def test_unknown_coordinates_are_refused():
    with pytest.raises(ValueError, match="coordinates"):
        IncrementalMPC(A_M, B_M, MPCSettings(), coordinates="state")


@pytest.mark.parametrize(("dt", "horizon"), [(0.05, 30), (0.02, 7)])
def test_plan_times_are_the_horizon_steps(dt, horizon):
    mpc = IncrementalMPC(A_M, B_M, MPCSettings(dt=dt, horizon=horizon, control_horizon=5))
    np.testing.assert_allclose(mpc.t_ahead, dt * np.arange(1, horizon + 1), rtol=1e-15)
    x, nu_plan = np.array([0.1, 0.0]), np.linspace(0.0, 0.1, 5)
    assert mpc.predict_plan(x, nu_plan).shape == (horizon, 2)


def test_settings_from_params_take_every_key():
    from clmpc_app.core.params import Params

    values = {"mpc.dt": 0.02, "mpc.horizon": 17, "mpc.control_horizon": 4, "mpc.q_phi": 3.0,
              "mpc.r_du": 0.2, "mpc.slack_quadratic": 50.0, "mpc.slack_linear": 7.0,
              "mpc.eps": 1e-6, "mpc.max_iter": 900}
    assert MPCSettings.from_params(Params(values)) == MPCSettings(0.02, 17, 4, 3.0, 0.2, 50.0,
                                                                  7.0, 1e-6, 900)
