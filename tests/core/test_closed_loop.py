"""End-to-end behaviour of the closed loop: the paper scenario, switch back, determinism."""

import numpy as np
import pytest
from oracles import mpc_predict

from clmpc_app.analysis import metrics
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation, SimulationError, run
from clmpc_app.core.params import ParamError, Params


@pytest.fixture(scope="module")
def paper():
    result = run(presets.load("paper"))
    return result, result.columns, metrics.compute(result)


@pytest.fixture(scope="module")
def no_switch():
    result = run(presets.load("paper").replace({"switch.enabled": False}))
    return result.columns


def test_paper_full_rank_about_6_s(paper):
    _, _, m = paper
    assert 4.0 <= m["t_full_rank"] <= 9.0


def test_paper_switches_once_between_20_and_40_s_and_never_back(paper):
    _, _, m = paper
    assert len(m["switch_times"]) == 1
    assert 20.0 <= m["switch_times"][0] <= 40.0
    assert m["switch_back_times"] == []


def test_paper_respects_limits_in_mpc(paper):
    _, c, m = paper
    assert m["delta_excess_max_mpc"] <= 1e-9
    assert m["p_excess_max_mpc"] <= 0.5  # deg/s: no material roll-rate violation
    mpc = c["mode"] == 1
    assert np.all(np.abs(c["delta"][mpc]) <= 600.0 + 1e-9)
    assert m["qp_failures"] == 0 and m["qp_solves"] > 500


def test_paper_weights_keep_converging_in_mpc(paper):
    _, _, m = paper
    assert m["w_err_final"] < 0.25 * m["w_err_at_switch"]


def test_after_the_switch_mpc_tracks_r_at_least_as_well_as_clmrac(paper, no_switch):
    _, c, m = paper
    i = round(m["switch_times"][0] / 0.01)
    err_mpc = c["phi"][i:] - c["r"][i:]
    err_cl = no_switch["phi"][i:] - no_switch["r"][i:]
    assert np.sqrt(np.mean(err_mpc**2)) <= np.sqrt(np.mean(err_cl**2))
    assert np.mean(np.abs(err_mpc)) < 0.85 * np.mean(np.abs(err_cl))


def test_switch_is_bumpless(paper):
    _, c, m = paper
    i = round(m["switch_times"][0] / 0.01)
    jumps = np.abs(np.diff(c["delta"][i - 50:i + 1]))
    assert abs(c["delta"][i] - c["delta"][i - 1]) <= 3 * max(jumps[:-1].max(), 1.0)


def test_one_row_per_sample_and_units(paper):
    _, c, m = paper
    assert m["steps"] == 6001 == len(c["t"])
    np.testing.assert_allclose(np.diff(c["t"]), 0.01, atol=1e-9)
    assert c["r"].max() == pytest.approx(45.0)   # degrees
    np.testing.assert_allclose(c["Wtrue1"], 6.2314)
    assert np.isnan(c["residual"][0]) and np.isfinite(c["residual"][-1])
    assert np.all(c["qp_us"][c["mode"] == 0] == 0.0)


def test_plant_change_switches_back_and_returns_to_mpc():
    m = metrics.compute(run(presets.load("plant_change")))
    change_t = presets.load("plant_change")["plant.changes"][0][0]
    assert len(m["switch_back_times"]) == 1
    back = m["switch_back_times"][0]
    assert change_t <= back <= change_t + 3.0
    assert any(t > back for t in m["switch_times"])
    assert not m["diverged"]


def test_same_seed_same_records_and_different_seed_differs():
    p = presets.load("noisy").replace({"sim.duration": 8.0})
    a, b = run(p).columns, run(p).columns
    for key in a:
        if key != "qp_us":  # wall-clock time of each solve
            np.testing.assert_array_equal(a[key], b[key])
    c = run(p.replace({"sim.seed": 1})).columns
    assert not np.array_equal(a["phi_meas"], c["phi_meas"])


def test_exact_derivative_option_runs_and_switches():
    m = metrics.compute(run(presets.load("paper").replace({"adaptive.derivative": "exact"})))
    assert m["switch_times"] and not m["diverged"]


@pytest.mark.parametrize("derivative", ["smoother", "kalman"])
def test_noise_free_paper_behaviour_with_either_smoother(derivative):
    """Full rank at about 6 s and one switch in 20–35 s, as the paper describes."""
    m = metrics.compute(run(presets.load("paper").replace({"adaptive.derivative": derivative})))
    assert 4.0 <= m["t_full_rank"] <= 9.0
    assert len(m["switch_times"]) == 1 and 20.0 <= m["switch_times"][0] <= 35.0


def test_noisy_preset_switches_at_the_papers_eps_tol_and_holds_the_bound():
    p = presets.load("noisy")
    assert p["switch.eps_tol"] == 0.03 and p["plant.noise"] == (0.05, 0.2)
    m = metrics.compute(run(p))
    assert len(m["switch_times"]) == 1 and m["switch_back_times"] == []
    assert m["p_excess_max"] <= 0.5 and m["delta_excess_max_mpc"] <= 1e-9


def test_classic_clmrac_converges_as_published():
    """Chowdhary's classic CL-MRAC example: ‖W − W*‖ below 1e-3 at 40 s (published: about
    0.6 at 5 s, 0.16 at 10 s, 0.02 at 20 s), with the summed stored-data term."""
    p = presets.load("classic_clmrac")
    assert p["adaptive.stack_average"] is False and p["controller"] == "clmrac"
    c = run(p).columns
    w_err = np.linalg.norm(np.column_stack([c[f"W{j}"] - c[f"Wtrue{j}"] for j in range(6)]),
                           axis=1)
    at = {t: w_err[round(t / 0.01)] for t in (5, 10, 20, 40)}
    assert at[40] < 1e-3
    assert 0.4 < at[5] < 1.0 and 0.1 < at[10] < 0.35 and at[20] < 0.05
    # with the 1/p the same example converges far more slowly
    c = run(p.replace({"adaptive.stack_average": True})).columns
    assert np.linalg.norm([c[f"W{j}"][-1] - c[f"Wtrue{j}"][-1] for j in range(6)]) > 0.05


def test_baseline_does_not_learn_and_mrac_keeps_no_data():
    base = run(presets.load("baseline").replace({"sim.duration": 5.0})).columns
    np.testing.assert_array_equal(base["W1"], 6.0)
    mrac = run(presets.load("mrac").replace({"sim.duration": 10.0})).columns
    assert mrac["rank"].max() == 0 and np.ptp(mrac["W1"]) > 0
    assert np.all(mrac["mode"] == 0)


def test_divergence_stops_the_run_cleanly():
    p = Params({"controller": "baseline", "sim.duration": 20.0})  # W(0) = 0: wing rock wins
    result = run(p)
    m = metrics.compute(result)
    assert m["diverged"] and m["duration_s"] < 20.0
    assert any(e.kind == "divergence" for e in result.trace.events)
    c = result.columns
    assert all(np.all(np.isfinite(c[k])) for k in c if k != "residual")


def test_step_after_done_raises_and_live_update_rules():
    sim = Simulation(Params({"sim.duration": 0.02}))
    events = sim.set_params({"switch.eps_tol": 0.05})
    assert events[0].text.startswith("switch.eps_tol: 0.03 -> 0.05")
    with pytest.raises(ParamError, match="on Reset"):
        sim.set_params({"mpc.horizon": 20})
    for _ in range(3):
        sim.step()
    assert sim.done
    with pytest.raises(SimulationError):
        sim.step()


def test_live_parameter_reaches_the_next_step():
    sim = Simulation(presets.load("paper"))
    for _ in range(10):
        sim.step()
    sim.set_params({"limits.delta_max": 100.0, "limits.delta_min": -100.0})
    rec = sim.step()
    assert rec.delta_max == 100.0
    assert any(e.kind == "param_change" for e in rec.events)


def test_plans_are_computed_on_demand_and_match_the_mpc():
    """A record's deferred plan equals the MPC's prediction from the state it was solved at."""
    sim = Simulation(presets.load("paper"))
    plans = []
    while not sim.done and len(plans) < 3:
        rec = sim.step()
        if rec.prediction is not None:
            plans.append((rec, sim.mpc.last_args))
    assert len(plans) == 3
    deg = 180.0 / np.pi
    for rec, (x, nu_prev, r, lo, hi, pb) in plans:
        sol = sim.mpc.solve(x, nu_prev, r, lo, hi, pb)
        expected = mpc_predict(sim.mpc, x, nu_prev, sol.du)
        plan = rec.prediction
        np.testing.assert_allclose(plan.phi, expected[:, 0] * deg, atol=1e-6)
        np.testing.assert_allclose(plan.p, expected[:, 1] * deg, atol=1e-6)
        np.testing.assert_allclose(plan.nu_avail, sol.nu_plan * deg, atol=1e-6)
        assert plan.t[0] == pytest.approx(rec.t + sim.mpc.settings.dt)
        assert plan.phi is plan.phi  # computed once, then kept


def test_the_loop_runs_on_python_floats():
    """The per-sample arithmetic stays on Python floats, whatever the parameters arrive as and
    although some gains come out of numpy (P B from the Lyapunov solve): a numpy scalar there
    is several times slower per operation and spreads to every value computed from it."""
    base = presets.load("paper")
    params = base.replace({
        "plant.W": tuple(np.float64(w) for w in base["plant.W"]),
        "adaptive.K": tuple(np.float64(k) for k in base["adaptive.K"]),
        "adaptive.gamma_w": np.float64(base["adaptive.gamma_w"]),
    })
    sim = Simulation(params)
    for _ in range(300):
        rec = sim.step()
    values = [sim.phi, sim.p, *sim.w, rec.delta, rec.nu_ad, rec.phi_rm, *rec.W_true]
    assert {type(v) for v in values} == {float}
