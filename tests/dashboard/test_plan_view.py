"""The MPC's plan as the dashboard draws it (issue 14): clmpc_app/dashboard/plan_view.py.

Every check compares the overlay with what the QP actually solved: the real OSQP solutions
of a run (recorded by a pass-through wrapper around ``IncrementalMPC.solve``), propagated
here through the ideal system (17) by plain numpy, and the QP's own constraint rows.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.controller import MPCPlanner
from clmpc_app.core.mpc import MPCSolution
from clmpc_app.core.params import Params
from clmpc_app.core.records import MODE_ADAPTIVE, MODE_MPC, Prediction, StepRecord
from clmpc_app.dashboard.plan_view import TOL, PlanOverlay, PlanTracker, overlay_of

DEG = 180.0 / math.pi
RAD = math.pi / 180.0

Args = tuple[tuple[float, float], float, float, float, float, float]


@dataclasses.dataclass
class Solve:
    """One solve of a run: its record, the arguments the controller passed, the solution."""

    rec: StepRecord
    args: Args
    sol: MPCSolution


def _run(params: Params, until: float | None = None,
         live: tuple[float, dict[str, float]] | None = None) -> tuple[Simulation, list[Solve]]:
    """Run ``params`` (to ``until`` s), keeping every solve; ``live`` = (t, updates) applies a
    live parameter change at t. The wrapper only records: the real OSQP solve runs."""
    sim = Simulation(params)
    mpc = sim.mpc
    assert mpc is not None
    solutions: list[tuple[Args, MPCSolution]] = []
    real = mpc.solve

    def solve(*args: float) -> MPCSolution:
        sol = real(*args)
        solutions.append((args, sol))  # type: ignore[arg-type]
        return sol

    mpc.solve = solve  # type: ignore[method-assign]
    solves: list[Solve] = []
    while not sim.done and (until is None or sim.k * sim.dt < until):
        if live is not None and sim.k * sim.dt >= live[0]:
            sim.set_params(live[1])
            live = None
        n = len(solutions)
        rec = sim.step()
        if len(solutions) > n:
            args, sol = solutions[-1]
            if sol.ok:
                assert rec.prediction is not None
                solves.append(Solve(rec, args, sol))
    return sim, solves


@pytest.fixture(scope="module")
def paper() -> tuple[Params, list[Solve]]:
    params = presets.load("paper")
    _, solves = _run(params)
    assert len(solves) > 500
    return params, solves


def _propagate(params: Params, x0: tuple[float, float], moves: np.ndarray, n_p: int
               ) -> np.ndarray:
    """States of the ideal system (17), ẋ = A_m x + B_m ν_avail with A_m = [[0, 1], K_M],
    B_m = [0, K_B]ᵀ, ZOH over Δt_MPC, from x0 under the planned moves held after N_c:
    shape (N_p, 2), in the units of x0 and moves (the system is linear)."""
    km0, km1 = params["mpc.K_M"]
    a = np.array([[0.0, 1.0, 0.0], [km0, km1, params["mpc.K_B"]], [0.0, 0.0, 0.0]])
    e = scipy.linalg.expm(a * params["mpc.dt"])
    ad, bd = e[:2, :2], e[:2, 2]
    x = np.array(x0, dtype=float)
    out = []
    for i in range(n_p):
        x = ad @ x + bd * moves[min(i, len(moves) - 1)]
        out.append(x)
    return np.array(out)


def _pick(solves: list[Solve], n: int = 6) -> list[Solve]:
    idx = np.linspace(0, len(solves) - 1, n).astype(int)
    return [solves[i] for i in idx]


def test_the_overlay_is_the_qp_solution_propagated_through_the_ideal_model(paper):
    params, solves = paper
    n_p, n_c, dt_mpc = params["mpc.horizon"], params["mpc.control_horizon"], params["mpc.dt"]
    for s in _pick(solves):
        ov = overlay_of(s.rec)
        assert ov is not None
        assert len(ov.t) == len(ov.phi) == len(ov.p) == len(ov.nu_avail) == n_p + 1
        # time axis: the solve, then N_p samples at Δt_MPC spacing
        assert ov.t[0] == s.rec.t
        np.testing.assert_allclose(ov.t, s.rec.t + dt_mpc * np.arange(n_p + 1), atol=1e-12)
        # the first sample is the measured state the QP started from
        x = s.args[0]
        assert (ov.phi[0], ov.p[0]) == (s.rec.phi_meas, s.rec.p_meas)
        np.testing.assert_allclose((ov.phi[0], ov.p[0]), np.array(x) * DEG, rtol=1e-15)
        # the planned input is OSQP's, held after N_c
        np.testing.assert_allclose(ov.nu_avail[:n_c], s.sol.nu_plan * DEG, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(ov.nu_avail[n_c:], ov.nu_avail[n_c - 1])
        states = _propagate(params, x, s.sol.nu_plan, n_p) * DEG
        np.testing.assert_allclose(ov.phi[1:], states[:, 0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(ov.p[1:], states[:, 1], rtol=0, atol=1e-9)


def test_the_scalars_are_the_solves(paper):
    params, solves = paper
    p_plan = params["limits.p_max"] * (1.0 - params["mpc.p_margin"])
    for s in _pick(solves, 20):
        ov = overlay_of(s.rec)
        assert ov is not None
        _, _, _, lo, hi, p_bound = s.args
        assert ov.nu_lo == pytest.approx(lo * DEG, abs=1e-12)
        assert ov.nu_hi == pytest.approx(hi * DEG, abs=1e-12)
        assert ov.nu_lo < ov.nu_hi
        assert ov.p_max == pytest.approx(p_bound * DEG, abs=1e-12)
        assert ov.p_max == pytest.approx(p_plan, rel=1e-12)  # backed off, not limits.p_max
        assert ov.slack == max(s.sol.slack * DEG, 0.0)
        assert ov.solve_us == s.sol.solve_us == s.rec.qp_us > 0.0


def test_the_bounds_are_those_of_eq_14_recomputed_from_the_record():
    """Without a bumpless-transfer offset, eq. (14) from the record's own fields:
    ν_avail ∈ [(δ_min + ν_ad − ν_fb)/K_B, (δ_max + ν_ad − ν_fb)/K_B], ν_fb = K_M x̃."""
    params = presets.load("paper").replace({"switch.bumpless_tau": 0.0})
    _, solves = _run(params, until=35.0)
    assert len(solves) > 50
    km0, km1 = params["mpc.K_M"]
    kb = params["mpc.K_B"]
    for s in solves:
        rec, ov = s.rec, overlay_of(s.rec)
        assert ov is not None
        nu_fb = km0 * rec.phi_meas + km1 * rec.p_meas
        assert ov.nu_lo == pytest.approx((rec.delta_min + rec.nu_ad - nu_fb) / kb, abs=1e-9)
        assert ov.nu_hi == pytest.approx((rec.delta_max + rec.nu_ad - nu_fb) / kb, abs=1e-9)


def test_the_bounds_agree_with_the_applied_command(paper):
    """With the offset (the paper run): δ_cmd = ν_fb + K_B ν_applied − ν_ad + offset, and
    ν ∈ [ν_lo, ν_hi] ⟺ δ ∈ [δ_min, δ_max], so ν_lo = ν_applied + (δ_min − δ_cmd)/K_B. The
    solve at the switch is left out: its offset is set after the QP, from the adaptive δ."""
    params, solves = paper
    kb = params["mpc.K_B"]
    switch = next(s for s in solves if any(e.kind == "switch_to_mpc" for e in s.rec.events))
    checked = 0
    for s in solves:
        if s is switch:
            continue
        rec, ov = s.rec, overlay_of(s.rec)
        assert ov is not None
        applied = min(max(ov.nu_avail[0], ov.nu_lo), ov.nu_hi)
        assert ov.nu_lo == pytest.approx(applied + (rec.delta_min - rec.delta_cmd) / kb,
                                         abs=1e-8)
        assert ov.nu_hi == pytest.approx(applied + (rec.delta_max - rec.delta_cmd) / kb,
                                         abs=1e-8)
        checked += 1
    assert checked > 500


def _qp_rows(mpc, s: Solve) -> tuple[np.ndarray, float, float, np.ndarray, np.ndarray]:
    """From the QP as posed (incremental form, z = [ΔU, s]) at the solution: the N_c input
    rows as ν_avail (rad) with their bounds, and the N_p rate rows without the slack column
    (the hard bound) as p_i − p̄ and −p̄ − p_i (rad/s, ≤ 0 where the bound holds)."""
    nc, np_ = mpc.nc, mpc.np
    _, lo, hi = (v.copy() for v in mpc.qp_vectors(*s.args))
    rows = mpc.constraints[:, :nc] @ s.sol.du
    nu_prev = s.args[1]
    upper = rows[nc:nc + np_] - hi[nc:nc + np_]
    lower = lo[nc + np_:nc + 2 * np_] - rows[nc + np_:nc + 2 * np_]
    return rows[:nc] + nu_prev, lo[0] + nu_prev, hi[0] + nu_prev, upper, lower


def _check_active(params: Params, solves: list[Solve]) -> list[PlanOverlay]:
    """Every overlay's flags and counts against the QP's rows at the solution."""
    mpc = Simulation(params).mpc
    n_c = params["mpc.control_horizon"]
    tol_rad = TOL * RAD
    overlays = []
    for s in solves:
        ov = overlay_of(s.rec)
        assert ov is not None
        nu, lo, hi, up, down = _qp_rows(mpc, s)
        at_lo = nu <= lo + tol_rad
        at_hi = nu >= hi - tol_rad
        rate = (up >= -tol_rad) | (down >= -tol_rad)
        np.testing.assert_array_equal(ov.nu_active[:n_c], at_lo | at_hi)
        np.testing.assert_array_equal(ov.nu_active[n_c:], ov.nu_active[n_c - 1])
        np.testing.assert_array_equal(ov.p_active[1:], rate)
        assert not ov.p_active[0]
        assert (ov.n_nu_min, ov.n_nu_max, ov.n_p_max) == (at_lo.sum(), at_hi.sum(), rate.sum())
        overlays.append(ov)
    return overlays


def test_active_means_the_qps_rows_on_their_bounds(paper):
    params, solves = paper
    overlays = _check_active(params, solves)
    assert sum(bool(o.n_nu_min) for o in overlays) > 10
    assert sum(bool(o.n_nu_max) for o in overlays) > 10
    assert sum(bool(o.n_p_max) for o in overlays) > 10
    assert sum(not (o.nu_active.any() or o.p_active.any()) for o in overlays) > 100


def test_a_plan_braking_on_its_input_bound_flags_the_held_input_and_counts_moves():
    """δ limits cut to ±400 deg/s² at 24 s: rolling into the 45° step at 25 s, the MPC plans
    every move at ν_lo (full braking), held to the end of the horizon."""
    params = presets.load("paper")
    _, solves = _run(params, until=25.6, live=(24.0, {"limits.delta_max": 400.0,
                                                      "limits.delta_min": -400.0}))
    overlays = _check_active(params, solves)
    n_c = params["mpc.control_horizon"]
    braking = [o for o in overlays if o.nu_active.all()]
    assert len(braking) >= 3
    for o in braking:
        assert o.n_nu_min == n_c and o.n_nu_max == 0   # rows of the QP, not plotted samples
        np.testing.assert_allclose(o.nu_avail, o.nu_lo, atol=TOL)
        assert f"ν_min ×{n_c}," in o.text()


def test_a_plan_with_active_input_bounds_and_one_without(paper):
    _, solves = paper
    overlays = [overlay_of(s.rec) for s in solves]
    active = next(o for o in overlays if o is not None and o.n_nu_max > 0)
    flagged = active.nu_avail[active.nu_active]
    assert np.all(np.minimum(abs(flagged - active.nu_lo), abs(flagged - active.nu_hi)) <= TOL)
    free = active.nu_avail[~active.nu_active]
    assert np.all((free > active.nu_lo + TOL) & (free < active.nu_hi - TOL))
    assert f"ν_max ×{active.n_nu_max}" in active.text()
    quiet = next(o for o in overlays if o is not None and not o.nu_active.any()
                 and not o.p_active.any())
    assert np.all(np.abs(quiet.p) < quiet.p_max - TOL)
    assert "active: ν_min ×0, ν_max ×0, p_max ×0" in quiet.text()
    assert quiet.text().startswith(f"plan: slack {quiet.slack:.2f} deg/s · solve "
                                   f"{quiet.solve_us:.0f} µs · ")


def test_the_slack_is_zero_in_the_paper_and_positive_when_the_rate_bound_binds(paper):
    _, solves = paper
    for s in solves:
        ov = overlay_of(s.rec)
        assert ov is not None
        assert s.rec.prediction.slack == s.sol.slack * DEG  # type: ignore[union-attr]
        assert -1e-9 <= s.sol.slack <= 1e-9  # OSQP's s ≥ 0 holds to its tolerance
        assert ov.slack == max(s.sol.slack * DEG, 0.0)  # shown as the QP poses it
        assert "slack 0.00 deg/s" in ov.text()
    # a live cut of p_max to 20 deg/s at 25.3 s, while the MPC rolls at ~77 deg/s into the
    # 45° step: the plan cannot get |p| under the bound in one Δt_MPC, so the slack takes
    # the excess
    params = presets.load("paper")
    _, cut = _run(params, until=26.0, live=(25.3, {"limits.p_max": 20.0}))
    after = [s for s in cut if s.rec.t >= 25.3]
    assert after and abs(after[0].rec.p_meas) > 50.0
    ov = overlay_of(after[0].rec)
    assert ov is not None
    assert ov.p_max == pytest.approx(19.6)
    assert ov.slack > 1.0
    # the slack is the plan's excess over the bound (eq. 33 softened, s minimal at optimum)
    assert ov.slack == pytest.approx(np.max(np.abs(ov.p[1:])) - ov.p_max, abs=1e-3)
    assert ov.p_active[1] and ov.n_p_max >= 1
    assert abs(ov.p[1]) > ov.p_max + 1.0
    assert f"plan: slack {ov.slack:.2f} deg/s" in ov.text()


def test_a_record_without_a_solve_has_no_overlay(paper):
    _, solves = paper
    rec = dataclasses.replace(solves[0].rec, prediction=None)
    assert overlay_of(rec) is None


class _Counting:
    """A Planner around the real MPCPlanner that counts the batches it computes."""

    def __init__(self, inner: MPCPlanner) -> None:
        self.inner, self.calls = inner, 0

    def plans(self, t, x, nu_plan):
        self.calls += 1
        return self.inner.plans(t, x, nu_plan)


def test_the_tracker_keeps_the_latest_plan_without_computing_it_on_push(paper):
    params, solves = paper
    sim = Simulation(params)
    assert sim.mpc is not None
    planner = _Counting(MPCPlanner(sim.mpc))
    tracker = PlanTracker()
    assert tracker.latest() is None
    recs = []
    for s in solves[:3]:
        x = s.args[0]
        plan = Prediction.deferred(planner, s.rec.t, x, s.sol.nu_plan, s.sol.slack * DEG,
                                   s.args[3] * DEG, s.args[4] * DEG, s.args[5] * DEG,
                                   s.sol.solve_us)
        recs.append(dataclasses.replace(s.rec, prediction=plan))
    for rec in recs:
        tracker.push(rec)
        between = dataclasses.replace(rec, step=rec.step + 1, t=rec.t + 0.01, prediction=None)
        tracker.push(between)   # a sample between solves, still in MPC mode
    assert planner.calls == 0
    ov = tracker.latest()
    assert planner.calls == 1
    assert isinstance(ov, PlanOverlay)
    assert ov.t[0] == recs[-1].t
    expected = overlay_of(solves[2].rec)
    assert expected is not None
    np.testing.assert_allclose(ov.phi, expected.phi, atol=1e-12)
    assert tracker.latest() is ov and planner.calls == 1  # computed once per solve
    tracker.clear()
    assert tracker.latest() is None


def test_the_tracker_is_off_after_a_switch_back():
    sim = Simulation(presets.load("plant_change").replace({"sim.duration": 50.0}))
    tracker = PlanTracker()
    state: list[tuple[str, bool]] = []
    while not sim.done:
        rec = sim.step()
        tracker.push(rec)
        kinds = {e.kind for e in rec.events}
        if "switch_to_mpc" in kinds or "switch_back" in kinds:
            state.append(("to_mpc" if "switch_to_mpc" in kinds else "back",
                          tracker.latest() is not None))
        if rec.mode == MODE_MPC and rec.prediction is not None:
            assert tracker.latest() is not None
        if rec.mode == MODE_ADAPTIVE:
            assert tracker.latest() is None
    assert ("to_mpc", True) in state and ("back", False) in state
