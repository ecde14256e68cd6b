"""The controller block on single samples (no closed loop): the adaptive law of eq. (6), the
MPC law of eq. (12) with the bounds of eq. (14), the bumpless switches both ways, the purge,
the QP-failure fallback (real OSQP failures from a too small iteration limit), learning and
the live retune of each block. Expected values are recomputed from the equations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from oracles import basis, mpc_predict

from clmpc_app.core.adaptive_law import AdaptiveGains, weight_rate
from clmpc_app.core.controller import Controller, ControlSettings
from clmpc_app.core.history_stack import HistoryStack, StackSettings
from clmpc_app.core.params import Params
from clmpc_app.core.records import MODE_ADAPTIVE, MODE_MPC

RAD = math.pi / 180.0
DEG = 180.0 / math.pi
W0 = (0.1, -0.2, 0.3, 0.05, -0.04, 0.02)


def make(x0=(0.1, -0.05), full_rank=False, **values):
    base = {"adaptive.w0": list(W0), "switch.dwell": 0.0, "switch.window": 0.05}
    params = Params({**base, **values})
    stack = HistoryStack.from_settings(StackSettings.from_params(params))
    if full_rank:
        for i, x in enumerate(np.eye(6) + 0.01):
            assert stack.offer(x, 0.1 * i)
    return Controller(params, stack, x0), params


def adaptive_delta(ctrl, phi, p, r):
    """δ of eq. (6): ν_rm + K e − ν_ad, from the reference model's current state."""
    wn, zeta = ctrl.ref.wn, ctrl.ref.zeta
    nu_rm = wn * wn * (r - ctrl.ref.phi) - 2.0 * zeta * wn * ctrl.ref.p
    k0, k1 = ctrl.settings.k
    nu_ad = float(np.dot(ctrl.w, basis(phi, p)))
    return nu_rm + k0 * (ctrl.ref.phi - phi) + k1 * (ctrl.ref.p - p) - nu_ad, nu_ad


def fill_window(ctrl, residual=0.0, x_norm=20.0):
    for _ in range(ctrl.supervisor.n):
        ctrl.supervisor.push(residual, x_norm)


def to_mpc(ctrl, phi=0.1, p=-0.05, r=0.2, t=1.0):
    fill_window(ctrl)
    events = []
    out = ctrl.command(t, 100, phi, p, r, events)
    assert ctrl.mode == MODE_MPC
    assert events[0].kind == "switch_to_mpc"
    return out, events


# ------------------------------------------------------------------ settings
def test_control_settings_from_params():
    s = ControlSettings.from_params(Params({
        "adaptive.K": [3.0, 1.5], "mpc.K_M": [-5.0, -2.5], "mpc.K_B": 2.0,
        "limits.p_max": 50.0, "mpc.p_margin": 0.1, "limits.delta_min": -300.0,
        "limits.delta_max": 200.0, "limits.saturate": False, "switch.bumpless_tau": 0.5,
        "switch.purge_on_back": False, "switch.qp_fallback": 7}))
    assert s.k == (3.0, 1.5) and s.km == (-5.0, -2.5) and s.kb == 2.0
    assert s.p_max == pytest.approx(50.0 * RAD, rel=1e-15)
    assert s.p_plan == pytest.approx(0.9 * 50.0 * RAD, rel=1e-15)
    assert (s.d_min, s.d_max) == pytest.approx((-300.0 * RAD, 200.0 * RAD), rel=1e-15)
    assert s.saturate is False and s.purge_on_back is False and s.qp_fallback == 7
    assert s.bump_decay == pytest.approx(math.exp(-0.01 / 0.5), rel=1e-15)
    assert ControlSettings.from_params(Params({"switch.bumpless_tau": 0.0})).bump_decay == 0.0


def test_actuate_saturates_only_when_asked():
    s = ControlSettings.from_params(Params({"limits.delta_min": -100.0,
                                            "limits.delta_max": 50.0}))
    lo, hi = -100.0 * RAD, 50.0 * RAD
    assert s.actuate(10.0) == hi and s.actuate(-10.0) == lo and s.actuate(0.3) == 0.3
    assert s.actuate(hi) == hi and s.actuate(lo) == lo
    free = ControlSettings.from_params(Params({"limits.delta_min": -100.0,
                                               "limits.delta_max": 50.0,
                                               "limits.saturate": False}))
    assert free.actuate(10.0) == 10.0 and free.actuate(-10.0) == -10.0


# ------------------------------------------------------------------ adaptive law, learning
def test_adaptive_command_is_eq_6_and_nothing_else_happens():
    ctrl, _ = make()
    assert ctrl.mode == MODE_ADAPTIVE and ctrl.w == W0
    assert (ctrl.ref.phi, ctrl.ref.p) == (0.1, -0.05)
    ctrl.ref.reset(0.12, -0.01)                 # give the tracking error both components
    want, nu_ad = adaptive_delta(ctrl, 0.08, 0.03, 0.25)
    events = []
    delta, got_nu_ad, plan, qp_us = ctrl.command(0.0, 0, 0.08, 0.03, 0.25, events)
    assert delta == pytest.approx(want, rel=1e-14)
    assert got_nu_ad == pytest.approx(nu_ad, rel=1e-14)
    assert plan is None and qp_us == 0.0 and events == [] and ctrl.qp_solves == 0


@pytest.mark.parametrize("kind", ["clmpc", "clmrac", "mrac"])
def test_learn_takes_one_euler_step_of_the_law(kind):
    ctrl, params = make(full_rank=False, controller=kind)
    for i, x in enumerate(np.eye(6)[:3] + 0.01):
        ctrl.stack.offer(x, 0.2 * i)            # some stored data, below full rank
    ctrl.ref.reset(0.12, -0.01)
    ctrl.command(0.0, 0, 0.08, 0.03, 0.25, [])
    e = np.array([0.12 - 0.08, -0.01 - 0.03])
    rate = weight_rate(AdaptiveGains.from_params(params), np.array(W0), basis(0.08, 0.03), e,
                       ctrl.stack, False)
    ctrl.learn()
    np.testing.assert_allclose(ctrl.w, np.array(W0) + 0.01 * rate, rtol=1e-12, atol=1e-15)


def test_baseline_does_not_learn():
    ctrl, _ = make(controller="baseline")
    ctrl.command(0.0, 0, 0.3, 0.2, 0.0, [])
    ctrl.learn()
    assert ctrl.w == W0 and ctrl.mpc is None


def test_advance_steps_the_reference_model():
    ctrl, _ = make(x0=(0.2, 0.1))
    ref_copy = type(ctrl.ref)(ctrl.ref.wn, ctrl.ref.zeta, 0.01)
    ref_copy.reset(0.2, 0.1)
    ref_copy.step(0.5)
    ctrl.advance(0.5)
    assert (ctrl.ref.phi, ctrl.ref.p) == (ref_copy.phi, ref_copy.p)


# ------------------------------------------------------------------ switch to MPC
def test_switch_to_mpc_needs_full_rank():
    ctrl, _ = make(full_rank=False)
    fill_window(ctrl)
    ctrl.command(1.0, 100, 0.1, -0.05, 0.2, [])
    assert ctrl.mode == MODE_ADAPTIVE
    ctrl, _ = make(full_rank=True)
    to_mpc(ctrl)


def test_switch_to_mpc_is_bumpless_and_the_offset_decays():
    ctrl, _ = make(full_rank=True, **{"switch.bumpless_tau": 0.2})
    want, _ = adaptive_delta(ctrl, 0.1, -0.05, 0.2)
    (delta, _, plan, qp_us), events = to_mpc(ctrl)
    assert delta == pytest.approx(want, rel=1e-12)       # δ continuous at the switch
    assert plan is not None and qp_us > 0.0 and ctrl.qp_solves == 1
    assert "switch to MPC" in events[0].text and events[0].t == 1.0 and events[0].step == 100
    # the offset δ_cmd − δ_MPC decays by exp(−Δt/τ) per step
    s = ctrl.settings
    offsets = []
    for k in range(3):
        ctrl.advance(0.2)
        d, nu_ad, _, _ = ctrl.command(1.01 + 0.01 * k, 101 + k, 0.1, -0.05, 0.2, [])
        nu_fb = s.km[0] * 0.1 + s.km[1] * -0.05
        offsets.append(d - (nu_fb + s.kb * ctrl._nu_avail - nu_ad))
    np.testing.assert_allclose(np.array(offsets[1:]) / np.array(offsets[:-1]),
                               math.exp(-0.01 / 0.2), rtol=1e-9)
    assert abs(offsets[0]) > 1e-6


def test_mpc_law_is_eq_12_with_the_bounds_of_eq_14():
    ctrl, _ = make(full_rank=True, **{"switch.bumpless_tau": 0.0, "mpc.dt": 0.02,
                                      "limits.delta_min": -30.0, "limits.delta_max": 40.0})
    to_mpc(ctrl)
    s = ctrl.settings
    solves = ctrl.qp_solves
    for k, (phi, p) in enumerate([(0.15, 0.2), (0.12, 0.25), (0.1, 0.22), (0.05, 0.1)]):
        ctrl.advance(0.2)
        ctrl.learn()
        d, nu_ad, plan, _ = ctrl.command(1.01 + 0.01 * k, 101 + k, phi, p, 0.2, [])
        nu_fb = s.km[0] * phi + s.km[1] * p
        assert nu_ad == pytest.approx(float(np.dot(ctrl.w, basis(phi, p))), rel=1e-14)
        lo = (s.d_min + nu_ad - nu_fb) / s.kb
        hi = (s.d_max + nu_ad - nu_fb) / s.kb
        if plan is not None:                    # a solve: the QP got x, ν(k−1), r and (14)
            x, nu_prev, r, got_lo, got_hi, p_bound = ctrl.mpc.last_args
            assert tuple(x) == (phi, p) and r == 0.2 and p_bound == s.p_plan
            assert (got_lo, got_hi) == pytest.approx((lo, hi), rel=1e-12)
            # the plan in record units (deg): times, the predicted states of (17), the bounds
            t_solve = 1.01 + 0.01 * k
            nu_plan = plan.nu_avail / DEG
            assert nu_plan[0] == pytest.approx(ctrl._nu_avail, rel=1e-12)
            np.testing.assert_allclose(plan.t, t_solve + 0.02 * np.arange(1, 31), rtol=1e-12)
            du = np.diff(nu_plan, prepend=nu_prev)
            want = mpc_predict(ctrl.mpc, np.array([phi, p]), nu_prev, du) * DEG
            np.testing.assert_allclose(plan.phi, want[:, 0], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(plan.p, want[:, 1], rtol=1e-9, atol=1e-9)
            assert (plan.nu_lo, plan.nu_hi) == pytest.approx((lo * DEG, hi * DEG), rel=1e-12)
            assert plan.p_max == pytest.approx(s.p_plan * DEG, rel=1e-15)
            assert plan.solve_us > 0.0 and plan.slack >= -1e-9   # s ≥ 0 to OSQP's tolerance
        nu = ctrl._nu_avail
        assert lo - 1e-12 <= nu <= hi + 1e-12
        assert d == pytest.approx(nu_fb + s.kb * nu - nu_ad, rel=1e-12, abs=1e-12)
        assert s.d_min - 1e-9 <= d <= s.d_max + 1e-9
    assert ctrl.qp_solves == solves + 2         # every second sample (Δt_MPC = 2 Δt)


# ------------------------------------------------------------------ switch back
@pytest.mark.parametrize("purge", [True, False])
def test_switch_back_is_bumpless_resets_the_model_and_purges(purge):
    """τ = 0: the offset lives for the switch sample only, so δ there equals the MPC law's δ
    of the sample before (same measurement, W and ν_avail held)."""
    ctrl, _ = make(full_rank=True, **{"switch.bumpless_tau": 0.0,
                                      "switch.purge_on_back": purge})
    to_mpc(ctrl)
    s = ctrl.settings
    ctrl.advance(0.2)
    d_mpc, _, _, _ = ctrl.command(1.01, 101, 0.1, -0.05, 0.2, [])
    count = ctrl.stack.count
    ctrl.advance(0.2)
    fill_window(ctrl, residual=10.0)            # far above ε_back
    events = []
    d_back, _, plan, _ = ctrl.command(1.02, 102, 0.1, -0.05, 0.2, events)
    assert ctrl.mode == MODE_ADAPTIVE and plan is None
    assert d_back == pytest.approx(d_mpc, rel=1e-12)      # same measurement, same δ
    assert (ctrl.ref.phi, ctrl.ref.p) == (0.1, -0.05)     # the model restarts at x
    assert [(e.kind, e.level) for e in events] == [("switch_back", "WARN")]
    assert "eps_back" in events[0].text
    if purge:
        assert ctrl.stack.count == 0 and events[0].text.endswith("; history stack purged")
    else:
        assert ctrl.stack.count == count and "purged" not in events[0].text
    # the next adaptive δ is eq. (6) again plus the (vanished, τ = 0) offset
    ctrl.advance(0.2)
    want, _ = adaptive_delta(ctrl, 0.1, -0.05, 0.2)
    assert ctrl.command(1.03, 103, 0.1, -0.05, 0.2, [])[0] == pytest.approx(want, rel=1e-12)
    assert s.bump_decay == 0.0


def test_failed_qps_fall_back_after_n_in_a_row_and_keep_the_stack():
    ctrl, _ = make(full_rank=True, **{"switch.qp_fallback": 2, "mpc.dt": 0.01,
                                      "mpc.max_iter": 10, "mpc.eps": 1e-10})
    (_, _, plan, _), events = to_mpc(ctrl, phi=0.5, p=0.6, r=-0.4)
    assert plan is None and ctrl.qp_failures == 1      # OSQP: max iterations reached
    assert [e.kind for e in events] == ["switch_to_mpc", "qp_failure"]
    assert "max iter reached" in events[1].text and events[1].level == "WARN"
    assert (events[1].t, events[1].step) == (1.0, 100)
    count = ctrl.stack.count
    events = []
    ctrl.advance(-0.4)
    ctrl.command(1.01, 101, 0.5, 0.6, -0.4, events)
    assert ctrl.mode == MODE_MPC and ctrl.qp_failures == 2
    assert [e.kind for e in events] == ["qp_failure"]
    ctrl.advance(-0.4)
    events = []
    ctrl.command(1.02, 102, 0.5, 0.6, -0.4, events)
    assert ctrl.mode == MODE_ADAPTIVE and ctrl.qp_failures == 2
    assert ctrl.supervisor.mode == MODE_ADAPTIVE and ctrl.supervisor.last_switch_t == 1.02
    assert [e.kind for e in events] == ["switch_back"]
    assert "2 QP failures in a row" in events[0].text and "kept" in events[0].text
    assert ctrl.stack.count == count                   # the model is not in doubt


def test_no_fallback_when_disabled():
    ctrl, _ = make(full_rank=True, **{"switch.qp_fallback": 0, "mpc.dt": 0.01,
                                      "mpc.max_iter": 10, "mpc.eps": 1e-10})
    to_mpc(ctrl, phi=0.5, p=0.6, r=-0.4)
    for k in range(4):
        ctrl.advance(-0.4)
        ctrl.command(1.01 + 0.01 * k, 101 + k, 0.5, 0.6, -0.4, [])
    assert ctrl.mode == MODE_MPC and ctrl.qp_failures == 5


# ------------------------------------------------------------------ live retune
def test_retune_reaches_only_the_named_blocks():
    ctrl, params = make(full_rank=True)
    new = params.replace({"adaptive.K": [6.0, 3.0], "reference_model.wn": 3.0,
                          "switch.eps_tol": 0.05, "adaptive.gamma_w": 2.0,
                          "mpc.q_phi": 2.0})
    mpc, law_gains, sup_settings = ctrl.mpc, ctrl.law.gains, ctrl.supervisor.settings
    ctrl.retune(new, frozenset())
    assert ctrl.settings.k == (4.0, 2.0) and ctrl.ref.wn == 2.0 and ctrl.mpc is mpc
    ctrl.retune(new, frozenset({"control"}))
    assert ctrl.settings.k == (6.0, 3.0) and ctrl.ref.wn == 2.0
    ctrl.retune(new, frozenset({"reference_model"}))
    assert ctrl.ref.wn == 3.0 and ctrl.supervisor.settings is sup_settings
    ctrl.retune(new, frozenset({"supervisor"}))
    assert ctrl.supervisor.settings.eps_tol == 0.05 and ctrl.law.gains is law_gains
    ctrl.retune(new, frozenset({"adaptive_law"}))
    assert ctrl.law.gains.gamma_w == 2.0 and ctrl.mpc is mpc
    ctrl.retune(new, frozenset({"mpc"}))
    assert ctrl.mpc is not mpc and ctrl.mpc.settings.q_phi == 2.0
    base, _ = make(controller="clmrac")
    base.retune(new, frozenset({"mpc"}))
    assert base.mpc is None


def test_after_switching_back_the_offset_decays_from_the_bumpless_value():
    """τ > 0: at the switch back δ is continuous; then δ − (eq. 6) decays by exp(−Δt/τ)."""
    ctrl, _ = make(full_rank=True, **{"switch.bumpless_tau": 0.3})
    to_mpc(ctrl)
    for k in range(3):
        ctrl.advance(0.2)
        ctrl.command(1.01 + 0.01 * k, 101 + k, 0.1, -0.05, 0.2, [])
    ctrl.advance(0.2)
    fill_window(ctrl, residual=10.0)
    d_back = ctrl.command(1.04, 104, 0.1, -0.05, 0.2, [])[0]
    assert ctrl.mode == MODE_ADAPTIVE and ctrl.supervisor.mode == MODE_ADAPTIVE
    assert (ctrl.ref.phi, ctrl.ref.p) == (0.1, -0.05)
    eq6, _ = adaptive_delta(ctrl, 0.1, -0.05, 0.2)
    offset = d_back - eq6
    assert abs(offset) > 1e-3
    decay = math.exp(-0.01 / 0.3)
    for k in range(3):
        ctrl.advance(0.2)
        eq6, _ = adaptive_delta(ctrl, 0.1, -0.05, 0.2)
        d = ctrl.command(1.05 + 0.01 * k, 105 + k, 0.1, -0.05, 0.2, [])[0]
        offset *= decay
        assert d - eq6 == pytest.approx(offset, rel=1e-9)
