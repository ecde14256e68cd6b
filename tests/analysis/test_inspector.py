"""The history-stack inspector: stored points, predicted and observed convergence rates."""

import math

import numpy as np
import pytest

from clmpc_app.analysis.inspector import ObservedRate, RateTracker, predicted_rate
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.records import MODE_MPC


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


def _slope(t: np.ndarray, y: np.ndarray) -> float:
    """The direct least-squares fit (numpy), t shifted to the window's start."""
    return -np.polyfit(t - t[0], y, 1)[0]


@pytest.mark.parametrize("window", [2, 7, 100])
def test_observed_rate_equals_polyfit_on_random_data(window):
    rng = np.random.default_rng(window)
    t = np.cumsum(rng.uniform(0.001, 0.05, 3000)) + 1e3      # uneven steps, far from 0
    y = np.cumsum(rng.normal(0.0, 0.3, 3000))                 # a random walk of ln‖W − W*‖
    rate = ObservedRate(window)
    out = [rate.push(a, b) for a, b in zip(t, np.exp(y), strict=True)]
    assert out[: window - 1] == [None] * (window - 1)
    for k in range(window - 1, len(t)):
        win = slice(k - window + 1, k + 1)
        assert out[k] == pytest.approx(_slope(t[win], y[win]), rel=1e-9, abs=1e-12), k


@pytest.mark.slow
def test_observed_rate_stays_exact_over_long_runs():
    """60 s at dt = 0.01 s (every output), then an hour (the last minute): the running sums
    do not drift away from the direct fit."""
    rng = np.random.default_rng(7)
    dt, window = 0.01, 100
    t = np.arange(360_000) * dt
    y = -2.0 + 0.5 * np.sin(0.7 * t) - 0.2 * np.sin(0.013 * t) * 30 + 1e-3 * rng.standard_normal(
        t.size)
    rate = ObservedRate(window)
    out = rate.push_many(t, np.exp(y))
    assert np.isnan(out[: window - 1]).all()
    for k in [*range(window - 1, 6000), *range(t.size - 6000, t.size)]:
        win = slice(k - window + 1, k + 1)
        assert out[k] == pytest.approx(_slope(t[win], y[win]), rel=1e-9, abs=1e-12), k


def test_push_many_equals_push_with_resets_and_bad_values():
    """The vectorized batches (the recorder) against one sample at a time (the dashboard),
    batches split mid-window, with resets and samples whose ln is undefined."""
    rng = np.random.default_rng(3)
    t = np.arange(2000) * 0.01
    err = np.exp(rng.normal(0.0, 1.0, 2000))
    err[[50, 51, 700]] = [0.0, np.nan, np.inf]
    resets = [300, 1500, 1501]
    one, many = ObservedRate(40), ObservedRate(40)
    want = []
    for k, (a, b) in enumerate(zip(t, err, strict=True)):
        if k in resets:
            one.reset()
        r = one.push(a, b)
        want.append(np.nan if r is None else r)
    got = np.concatenate([many.push_many(t[:900], err[:900], [300]),
                          many.push_many(t[900:], err[900:], [600, 601])])
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert np.isnan(got[[50, 51, 52, 300, 700, 1500, 1538]]).all()
    assert np.isfinite(got[[49, 339, 1540]]).all()


def test_rate_tracker_batches_equal_single_pushes():
    """push_many (the recorder) gives the same pairs as push (the dashboard), across a
    plant change and a switch back that purges the stack."""
    params = presets.load("paper")
    w = list(params["plant.W"])
    w[0] = -w[0]
    params = params.replace({"plant.changes": ((35.0, tuple(w)),), "sim.duration": 45.0})
    sim = Simulation(params)
    records = []
    while not sim.done:
        records.append(sim.step())
    one, many = RateTracker(params), RateTracker(params)
    pairs = [one.push(r) for r in records]
    got = [many.push_many(records[i:i + 777]) for i in range(0, len(records), 777)]
    predicted = np.concatenate([g[0] for g in got])
    observed = np.concatenate([g[1] for g in got])
    np.testing.assert_array_equal(predicted, [p for p, _ in pairs])
    np.testing.assert_allclose(observed, [np.nan if o is None else o for _, o in pairs],
                               rtol=1e-12, atol=1e-14)
    assert len(set(predicted.tolist())) > 20


def test_a_live_gamma_change_reaches_the_predicted_rate():
    params = presets.load("paper").replace({"sim.duration": 12.0})
    sim, tracker = Simulation(params), RateTracker(params)
    while not sim.done:
        rec = sim.step()
        tracker.push(rec)
    before = tracker.predicted
    assert before > 0.0 and rec.mode == 0
    tracker.set_params(params.replace({"adaptive.gamma_wb": 2.0}))
    assert tracker.push(rec)[0] == pytest.approx(before * 2.0 / 6.0, rel=1e-12)
