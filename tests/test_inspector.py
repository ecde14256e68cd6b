"""The history-stack inspector: stored points, predicted and observed convergence rates."""

import math

import numpy as np
import pytest

from clmpc_app import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.records import MODE_MPC
from clmpc_app.inspector import ObservedRate, RateTracker, predicted_rate


def test_stack_views_show_exactly_the_stored_points():
    sim = Simulation(presets.load("paper").replace({"sim.duration": 30.0}))
    seen = 0
    while not sim.done:
        version = sim.stack.version
        rec = sim.step()
        changed = sim.stack.version != version
        assert (rec.stack is not None) == (changed or rec.step == 0)
        if rec.stack is None:
            continue
        seen += 1
        n = sim.stack.count
        np.testing.assert_allclose(rec.stack.phi, np.rad2deg(sim.stack.z[1, :n]), rtol=1e-12)
        np.testing.assert_allclose(rec.stack.p, np.rad2deg(sim.stack.z[2, :n]), rtol=1e-12)
        assert rec.stack_points == n == len(rec.stack.phi)
        if n:
            assert 0 <= rec.stack.newest < n
    assert seen > 20 and sim.stack.full_rank


def test_predicted_rate_is_gamma_lambda_min_over_p():
    """Γ λ_min(Σ φφᵀ)/p computed here from the stored regressors, independently."""
    params = presets.load("paper").replace({"sim.duration": 30.0})
    sim = Simulation(params)
    rec = None
    while not sim.done:
        r = sim.step()
        if r.stack is not None:
            rec = r
    z = sim.stack.z[:, : sim.stack.count]
    lam = np.linalg.eigvalsh(z @ z.T)[0]
    want = params["adaptive.gamma_wb"] * lam / z.shape[1]
    assert predicted_rate(rec.stack, params, 0) == pytest.approx(want, rel=1e-9)
    assert predicted_rate(rec.stack, params, MODE_MPC) == pytest.approx(
        params["mpc.gamma"] * lam / z.shape[1], rel=1e-9)
    summed = params.replace({"adaptive.stack_average": False})
    assert predicted_rate(rec.stack, summed, 0) == pytest.approx(
        params["adaptive.gamma_wb"] * lam, rel=1e-9)


def test_observed_rate_recovers_an_exponential_decay():
    rate = ObservedRate(50)
    out = [rate.push(0.01 * k, 3.0 * math.exp(-0.7 * 0.01 * k)) for k in range(80)]
    assert out[48] is None and out[49] == pytest.approx(0.7, rel=1e-9)
    assert out[-1] == pytest.approx(0.7, rel=1e-9)
    assert rate.push(1.0, 0.0) is None           # ln 0: the fit starts again


def test_rate_tracker_on_the_paper_run():
    """Once the stack has full rank the predicted rate is positive, and over the MPC phase
    (learning on stored data only) the weights converge at a rate of the predicted order."""
    params = presets.load("paper")
    sim, tracker = Simulation(params), RateTracker(params)
    pairs = []
    while not sim.done:
        rec = sim.step()
        pairs.append((rec.t, rec.mode, *tracker.push(rec)))
    predicted = np.array([p[2] for p in pairs])
    assert predicted[0] == 0.0 and predicted[-1] > 0.0
    mpc = [p for p in pairs if p[1] == MODE_MPC and p[3] is not None]
    assert mpc
    observed = np.median([p[3] for p in mpc])
    assert 0.0 < observed < 10 * np.median([p[2] for p in mpc])
