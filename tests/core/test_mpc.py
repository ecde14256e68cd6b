"""Incremental MPC: closed form, an independent QP solver, input and roll-rate bounds."""

import daqp
import numpy as np
import pytest
from oracles import mpc_predict

from clmpc_app.core.mpc import IncrementalMPC, MPCSettings, discretize, prediction_matrices

A_M = np.array([[0.0, 1.0], [-4.0, -2.0]])
B_M = np.array([[0.0], [4.0]])
P_MAX = np.deg2rad(80.0)


@pytest.fixture(scope="module")
def mpc():
    return IncrementalMPC(A_M, B_M, MPCSettings())


def test_prediction_matrices_match_a_rollout():
    ad, bd = discretize(A_M, B_M, 0.05)
    f, g, phi = prediction_matrices(ad, bd, 12, 4)
    rng = np.random.default_rng(0)
    x0, nu_prev, du = rng.normal(size=2), 0.3, rng.normal(size=4)
    u = nu_prev + np.cumsum(np.concatenate([du, np.zeros(8)]))
    x, rows = x0.copy(), []
    for i in range(12):
        x = ad @ x + bd[:, 0] * u[i]
        rows.append(x)
    np.testing.assert_allclose(f @ x0 + g[:, 0] * nu_prev + phi @ du, np.concatenate(rows),
                               atol=1e-12)


def test_zoh_discretization_of_a_double_integrator():
    ad, bd = discretize(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), 0.1)
    np.testing.assert_allclose(ad, [[1.0, 0.1], [0.0, 1.0]], atol=1e-14)
    np.testing.assert_allclose(bd[:, 0], [0.005, 0.1], atol=1e-14)


def test_without_active_constraints_the_solution_is_least_squares(mpc):
    x, nu_prev, r = np.array([0.05, 0.0]), 0.05, 0.1
    sol = mpc.solve(x, nu_prev, r, -10.0, 10.0, 10.0)
    assert sol.ok and sol.status == "solved"
    s = mpc.settings
    free = mpc.f_phi @ x + mpc.g_phi * nu_prev
    lhs = s.q_phi * mpc.phi_phi.T @ mpc.phi_phi + s.r_du * np.eye(mpc.nc)
    du_ls = np.linalg.solve(lhs, s.q_phi * mpc.phi_phi.T @ (r - free))
    np.testing.assert_allclose(sol.du, du_ls, atol=1e-6)
    assert sol.slack == pytest.approx(0.0, abs=1e-7)


def random_instance(rng):
    x = rng.uniform([-1.0, -1.5], [1.0, 1.5])
    nu_prev = rng.uniform(-0.8, 0.8)
    r = rng.uniform(-0.9, 0.9)
    lo = rng.uniform(-2.0, -0.1)
    hi = rng.uniform(0.1, 2.0)
    return x, nu_prev, r, lo, hi


def dense_reference(mpc, x, nu_prev, r, lo, hi, pb):
    q, l_vec, u_vec = (v.copy() for v in mpc.qp_vectors(x, nu_prev, r, lo, hi, pb))
    big = 1e30
    z, _f, flag, _info = daqp.solve(mpc.hessian, q, mpc.constraints,
                                    np.minimum(u_vec, big), np.maximum(l_vec, -big))
    assert flag == 1, flag
    return z


def test_osqp_matches_an_independent_active_set_solver_and_keeps_input_bounds(mpc):
    rng = np.random.default_rng(42)
    worst = 0.0
    for _ in range(200):
        x, nu_prev, r, lo, hi = random_instance(rng)
        sol = mpc.solve(x, nu_prev, r, lo, hi, 0.98 * P_MAX)
        assert sol.ok, sol.status
        z = dense_reference(mpc, x, nu_prev, r, lo, hi, 0.98 * P_MAX)
        worst = max(worst, abs(sol.du[0] - z[0]) / (hi - lo))
        np.testing.assert_allclose(sol.du, z[:-1], atol=2e-4)
        nu = nu_prev + np.cumsum(sol.du)
        assert np.all(nu >= lo - 1e-6) and np.all(nu <= hi + 1e-6)
    assert worst < 1e-4


def test_plan_prediction_and_increments_agree(mpc):
    """ν_plan, ΔU and both prediction paths describe the same plan."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, nu_prev, r, lo, hi = random_instance(rng)
        sol = mpc.solve(x, nu_prev, r, lo, hi, 0.98 * P_MAX)
        assert sol.ok
        np.testing.assert_allclose(sol.nu_plan, nu_prev + np.cumsum(sol.du), atol=1e-12)
        np.testing.assert_allclose(mpc.predict_plan(x, sol.nu_plan),
                                   mpc_predict(mpc, x, nu_prev, sol.du), atol=1e-9)
        np.testing.assert_allclose(mpc.predict_plan(x, sol.nu_plan, 57.0),
                                   57.0 * mpc_predict(mpc, x, nu_prev, sol.du), atol=1e-7)


def test_roll_rate_bound_holds_on_the_ideal_system(mpc):
    """Closed loop of (17) under the MPC: |p| stays within p_max for large commands."""
    ad, bd = discretize(A_M, B_M, 0.005)
    x, nu = np.zeros(2), 0.0
    lo, hi = -np.deg2rad(600.0) / 4, np.deg2rad(600.0) / 4
    max_p = 0.0
    for k in range(800):
        r = np.deg2rad(60.0) if (k // 200) % 2 == 0 else -np.deg2rad(60.0)
        if k % 10 == 0:
            sol = mpc.solve(x, nu, r, lo, hi, 0.98 * P_MAX)
            assert sol.ok
            nu = nu + sol.du[0]
        x = ad @ x + bd[:, 0] * nu
        max_p = max(max_p, abs(x[1]))
    assert max_p <= P_MAX * (1 + 1e-6), np.rad2deg(max_p)
    assert max_p > 0.9 * P_MAX  # the bound is actually reached: the test is not vacuous


def test_osqp_workspace_is_set_up_once_and_only_updated():
    """Every solve updates q, l and u of the one workspace: OSQP's setup (and its KKT
    factorization) is never repeated, the updates take effect, and the warm start persists."""
    mpc = IncrementalMPC(A_M, B_M, MPCSettings())
    info = mpc.solver._solver.info
    setup_time = info.setup_time
    assert setup_time > 0.0
    plans = []
    for r in (0.2, -0.3, 0.5):
        sol = mpc.solve(np.array([0.05, 0.0]), 0.0, r, -50.0, 50.0, 1.0)
        assert sol.ok
        plans.append(sol.nu_plan[0])
        info = mpc.solver._solver.info
        assert info.setup_time == setup_time        # no new setup
        assert info.update_time > 0.0                # vectors were updated
    assert plans[0] > 0 > plans[1] and plans[2] > plans[0]   # each solve saw its own r
    first = mpc.solve(np.array([0.3, -0.2]), 0.1, -0.4, -1.0, 1.0, 1.0).iterations
    again = mpc.solve(np.array([0.3, -0.2]), 0.1, -0.4, -1.0, 1.0, 1.0).iterations
    assert again < first                             # warm-started from the same workspace


# A state right at the roll-rate bound with the slack at zero and the bound active along the
# horizon (logged 23 s after p_max was cut to 40 deg/s in MPC mode on the paper run): a
# degenerate optimum ADMM needs ~900 iterations for from a cold start.
DEGENERATE = ((-0.514169256547817, 0.6861475935516983), -0.19891784115361272,
              0.7853981633974483, -3.0697375967199836, 2.1662501592630052, 0.6841690667817771)


def test_a_failed_solve_is_retried_cold_with_ten_times_the_iterations():
    reference = IncrementalMPC(A_M, B_M, MPCSettings(max_iter=100_000)).solve(*DEGENERATE)
    assert reference.ok and not reference.retried and reference.iterations > 300
    mpc = IncrementalMPC(A_M, B_M, MPCSettings(max_iter=300))
    sol = mpc.solve(*DEGENERATE)
    assert sol.ok and sol.retried and mpc.retries == 1 and mpc.failures == 0
    assert 300 < sol.iterations <= 300 + 3000  # both attempts, the retry within 10×
    # from a cold start (with the ρ adapted so far), not a continuation of the stalled
    # iterate, which would need the uninterrupted solve's iterations in all
    assert sol.iterations < reference.iterations
    np.testing.assert_allclose(sol.nu_plan, reference.nu_plan, atol=1e-9)
    assert mpc.solver._solver.get_settings().max_iter == 300  # the limit is restored
    easy = mpc.solve(np.array([0.05, 0.0]), 0.05, 0.1, -10.0, 10.0, 10.0)
    assert easy.ok and not easy.retried and mpc.retries == 1


def test_a_solve_that_fails_again_after_the_retry_is_a_failure():
    mpc = IncrementalMPC(A_M, B_M, MPCSettings(max_iter=20))
    sol = mpc.solve(*DEGENERATE)
    assert not sol.ok and sol.retried and sol.status == "max iter reached"
    assert sol.iterations == 20 + 200 and mpc.failures == 1
    np.testing.assert_array_equal(sol.nu_plan, np.full(mpc.nc, DEGENERATE[1]))
