"""Property-based tests over the valid parameter space (hypothesis).

Every generated run must finish without an exception, emit no NaN into the export columns
(the switch residual is NaN by contract until its window is full), keep the commanded input
inside the eq. (14) limits in MPC mode, and replay identically from the same seed.
"""

import math

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from clmpc_app.core.closed_loop import run
from clmpc_app.core.params import Params

finite = {"allow_nan": False, "allow_infinity": False}

params_strategy = st.fixed_dictionaries({
    "controller": st.sampled_from(["clmpc", "clmrac", "mrac", "baseline"]),
    "sim.duration": st.floats(1.0, 6.0, **finite),
    "sim.x0": st.tuples(st.floats(-60, 60, **finite), st.floats(-60, 60, **finite)),
    "sim.seed": st.integers(0, 2**31 - 1),
    "plant.W": st.tuples(*[st.floats(-8, 8, **finite)] * 6),
    "plant.noise": st.tuples(st.floats(0, 1, **finite), st.floats(0, 3, **finite)),
    "adaptive.gamma_w": st.floats(0, 20, **finite),
    "adaptive.gamma_wb": st.floats(0, 20, **finite),
    "adaptive.kappa": st.floats(0, 0.5, **finite),
    "adaptive.stack_size": st.integers(6, 30),
    "adaptive.rank_tol": st.floats(1e-4, 0.5, **finite),
    "adaptive.w0": st.tuples(*[st.floats(-5, 5, **finite)] * 6),
    "switch.eps_tol": st.floats(0.0, 5.0, **finite),
    "switch.x_min": st.floats(0.0, 20.0, **finite),
    "switch.dwell": st.floats(0.0, 3.0, **finite),
    "limits.p_max": st.floats(5.0, 300.0, **finite),
    "limits.delta_max": st.floats(50.0, 3000.0, **finite),
    "mpc.horizon": st.integers(5, 40),
    "mpc.q_phi": st.floats(0.01, 100.0, **finite),
    "mpc.r_du": st.floats(1e-4, 10.0, **finite),
    "command.segments": st.lists(
        st.tuples(st.floats(0, 4, **finite), st.floats(0.1, 3, **finite),
                  st.floats(-60, 60, **finite)).map(lambda s: (s[0], s[0] + s[1], s[2])),
        max_size=3),
})


def build(d: dict) -> Params:
    d = dict(d)
    d["limits.delta_min"] = -d["limits.delta_max"]
    d["mpc.control_horizon"] = min(10, d["mpc.horizon"])
    d["switch.eps_back"] = d["switch.eps_tol"] + 0.5
    d["sim.phi_limit"] = 3000.0
    return Params(d)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@example({"controller": "clmpc", "sim.duration": 6.0, "sim.x0": (0.0, 0.0), "sim.seed": 0,
          "plant.W": (4.0, 0.0, 4.0, 1.0, -1.0, 0.0), "plant.noise": (0.0, 0.0),
          "adaptive.gamma_w": 0.0, "adaptive.gamma_wb": 6.0, "adaptive.kappa": 0.01,
          "adaptive.stack_size": 6, "adaptive.rank_tol": 0.5, "adaptive.w0": (0.0,) * 6,
          "switch.eps_tol": 0.0, "switch.x_min": 5.0, "switch.dwell": 2.0,
          "limits.p_max": 5.0, "limits.delta_max": 50.0, "mpc.horizon": 30, "mpc.q_phi": 1.0,
          "mpc.r_du": 0.01, "command.segments": []})  # found by hypothesis: W blew up
@given(params_strategy)
def test_any_valid_run_finishes_cleanly(d):
    p = build(d)
    result = run(p)
    c = result.columns
    n = len(c["t"])
    assert n >= 1
    if not result.diverged:
        assert n == round(p["sim.duration"] / p["sim.dt"]) + 1
    for name, col in c.items():
        if name != "residual":
            assert np.all(np.isfinite(col)), name
    assert not np.any(np.isinf(c["residual"]))
    assert np.all(np.abs(np.stack([c[f"W{i}"] for i in range(6)])) <= 1e6)
    mpc = c["mode"] == 1
    if mpc.any():
        # In MPC mode the commanded δ (before saturation) obeys the eq. (14) bounds: ν_avail is
        # clipped so that δ_cmd = ν_fb + K_B ν_avail − ν_ad stays within [δ_min, δ_max].
        tol = 1e-9 * max(1.0, float(np.max(np.abs(c["delta_cmd"][mpc]))))
        assert np.all(c["delta_cmd"][mpc] <= p["limits.delta_max"] + tol)
        assert np.all(c["delta_cmd"][mpc] >= p["limits.delta_min"] - tol)


@settings(max_examples=8, deadline=None)
@given(params_strategy)
def test_identical_seeds_replay_identically(d):
    p = build(d).replace({"sim.duration": 2.0})
    a, b = run(p).columns, run(p).columns
    for name in a:
        if name != "qp_us":  # wall-clock time of each solve, not a result
            np.testing.assert_array_equal(a[name], b[name])


def test_mpc_keeps_the_input_within_limits_under_stress():
    """A forced early switch (eps_tol large) with wrong weights: the MPC's δ_cmd stays inside
    the limits (bounds from eq. 14), and the plant's saturation is never needed."""
    p = Params({"switch.eps_tol": 5.0, "switch.eps_back": 50.0, "switch.x_min": 0.0,
                "sim.duration": 20.0})
    c = run(p).columns
    mpc = c["mode"] == 1
    assert mpc.sum() > 500
    assert np.all(np.abs(c["delta_cmd"][mpc]) <= 600.0 + 1e-6)
    assert math.isfinite(float(c["phi"][-1]))
