"""The switch test's boundaries (issue 20 §4): ≤ ε_tol and > ε_back, ‖x‖ ≥ x_min, the dwell
with its 1e-9 s tolerance, the window length and its sliding, and the settings from a preset.

Thresholds sit exactly on values that floats represent exactly (residual 0.5, whose square
0.25 sums and divides without rounding), so "on the boundary" is an exact statement; the
other side is one ulp away (``math.nextafter``). Time is passed to ``decide``, never slept.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from clmpc_app.core.params import Params
from clmpc_app.core.records import MODE_ADAPTIVE, MODE_MPC
from clmpc_app.core.supervisor import Supervisor, SwitchSettings

N = 4          # window samples
DT = 0.01


def fill(sup, residual, x_norm, n=N):
    for _ in range(n):
        sup.push(residual, x_norm)


def in_mpc(n=N, **kw):
    """A supervisor that has just switched to MPC at t = 0 (dwell 0 unless given)."""
    kw.setdefault("dwell", 0.0)
    sup = Supervisor(n, SwitchSettings(**kw))
    fill(sup, 0.0, 20.0, n)
    assert sup.decide(0.0, True) == "to_mpc"
    sup.commit("to_mpc", 0.0)
    return sup


# ------------------------------------------------------------------ ε_tol: rms ≤ ε_tol switches
def test_rms_exactly_eps_tol_switches_and_one_ulp_above_does_not():
    sup = Supervisor(N, SwitchSettings(eps_tol=0.5, eps_back=1.0))
    fill(sup, 0.5, 20.0)
    assert sup.rms == 0.5                       # exact: √(4·0.25/4)
    assert sup.decide(0.0, True) == "to_mpc"
    above = Supervisor(N, SwitchSettings(eps_tol=math.nextafter(0.5, 0.0), eps_back=1.0))
    fill(above, 0.5, 20.0)
    assert above.decide(0.0, True) is None


# ------------------------------------------------------------------ ε_back: rms > ε_back goes back
def test_rms_exactly_eps_back_stays_and_one_ulp_above_goes_back():
    sup = in_mpc(eps_tol=0.1, eps_back=0.5)
    fill(sup, 0.5, 20.0)
    assert sup.rms == 0.5
    assert sup.decide(1.0, True) is None
    sup.settings = SwitchSettings(eps_tol=0.1, eps_back=math.nextafter(0.5, 0.0), dwell=0.0)
    assert sup.decide(1.0, True) == "back"


def test_switch_back_needs_no_excitation_and_no_rank():
    sup = in_mpc(eps_back=0.5)
    fill(sup, 1.0, 0.0)                         # at rest, rank irrelevant
    assert not sup.excited
    assert sup.decide(1.0, False) == "back"
    sup.commit("back", 1.0)
    assert sup.mode == MODE_ADAPTIVE and sup.last_switch_t == 1.0


def test_in_mpc_a_small_residual_proposes_nothing():
    sup = in_mpc()
    fill(sup, 0.0, 20.0)
    assert sup.decide(1.0, True) is None        # already in MPC: no second "to_mpc"


# ------------------------------------------------------------------ x_min: ‖x‖ ≥ x_min is excited
def test_state_norm_exactly_x_min_is_excited_and_one_ulp_below_is_not():
    sup = Supervisor(N, SwitchSettings(x_min=5.0))
    fill(sup, 0.0, 5.0)
    assert sup.excited
    assert sup.decide(0.0, True) == "to_mpc"
    low = Supervisor(N, SwitchSettings(x_min=5.0))
    fill(low, 0.0, 5.0, N - 1)
    low.push(0.0, math.nextafter(5.0, 0.0))
    assert low.ready and not low.excited
    assert low.decide(0.0, True) is None


def test_an_unexcited_sample_blocks_exactly_until_it_leaves_the_window():
    sup = Supervisor(N, SwitchSettings(x_min=5.0))
    fill(sup, 0.0, 20.0)
    sup.push(0.0, 1.0)                          # sample k: unexcited
    for _ in range(N - 1):                      # still inside the last N samples
        sup.push(0.0, 20.0)
        assert not sup.excited and sup.decide(0.0, True) is None
    sup.push(0.0, 20.0)                         # N samples later it has left
    assert sup.excited and sup.decide(0.0, True) == "to_mpc"


def test_a_retuned_x_min_applies_to_the_next_samples():
    sup = Supervisor(N, SwitchSettings(x_min=5.0))
    fill(sup, 0.0, 6.0)
    assert sup.excited
    sup.settings = SwitchSettings(x_min=7.0)
    sup.push(0.0, 6.0)
    assert not sup.excited


# ------------------------------------------------------------------ dwell
@pytest.mark.parametrize("dwell", [0.5, 2.0])
def test_dwell_boundary_is_inclusive_within_a_nanosecond(dwell):
    sup = in_mpc(dwell=dwell, eps_back=0.5)
    t0 = 3.0
    sup.commit("back", t0)                      # back in adaptive mode at t0
    fill(sup, 0.0, 20.0)
    assert sup.decide(t0 + dwell - 1e-6, True) is None
    assert sup.decide(t0 + dwell - 1e-10, True) == "to_mpc"   # time-step rounding tolerated
    assert sup.decide(t0 + dwell, True) == "to_mpc"
    sup.commit("to_mpc", t0 + dwell)
    fill(sup, 1.0, 20.0)
    assert sup.decide(t0 + 2 * dwell - 1e-6, True) is None    # the dwell also holds "back"
    assert sup.decide(t0 + 2 * dwell, True) == "back"


def test_dwell_tolerance_itself_is_inclusive():
    """t − t_switch exactly equal to dwell − 1e-9 (the same float expression) may switch."""
    sup = in_mpc(dwell=1.0, eps_back=0.5)
    fill(sup, 1.0, 20.0)
    assert sup.decide(1.0 - 1e-9, True) == "back"
    assert sup.decide(math.nextafter(1.0 - 1e-9, 0.0), True) is None


def test_first_switch_needs_no_dwell_and_commit_of_nothing_changes_nothing():
    sup = Supervisor(N, SwitchSettings(dwell=100.0))
    assert sup.last_switch_t == -math.inf
    fill(sup, 0.0, 20.0)
    sup.commit(None, 0.5)
    assert sup.mode == MODE_ADAPTIVE and sup.last_switch_t == -math.inf
    assert sup.decide(0.0, True) == "to_mpc"
    sup.commit("to_mpc", 0.0)
    assert sup.mode == MODE_MPC and sup.last_switch_t == 0.0


# ------------------------------------------------------------------ the window
@pytest.mark.parametrize("n", [2, 3, 7])
def test_no_decision_before_the_window_is_full(n):
    sup = Supervisor(n, SwitchSettings())
    for k in range(n - 1):
        sup.push(0.0, 20.0)
        assert not sup.ready and math.isnan(sup.rms) and not sup.excited
        assert sup.decide(10.0 + k, True) is None
    sup.push(0.0, 20.0)
    assert sup.ready and sup.rms == 0.0
    assert sup.decide(20.0, True) == "to_mpc"


def test_window_has_at_least_two_samples():
    assert Supervisor(0, SwitchSettings()).n == 2
    assert Supervisor(1, SwitchSettings()).n == 2
    assert Supervisor(2, SwitchSettings()).n == 2
    assert Supervisor(5.9, SwitchSettings()).n == 5


def test_rms_is_that_of_exactly_the_last_n_residuals():
    """The running sum against a numpy RMS of the last N residuals, for random residuals and
    several passes of the once-per-window refresh."""
    rng = np.random.default_rng(20)
    n = 7
    sup = Supervisor(n, SwitchSettings())
    res = rng.normal(scale=0.3, size=60) * rng.choice([1.0, 10.0], size=60)
    for k, r in enumerate(res):
        sup.push(float(r), 20.0)
        if k + 1 < n:
            assert math.isnan(sup.rms)
        else:
            expected = math.sqrt(float(np.mean(res[k + 1 - n: k + 1] ** 2)))
            assert sup.rms == pytest.approx(expected, rel=1e-12)


def test_a_large_residual_blocks_until_it_leaves_the_window():
    sup = Supervisor(N, SwitchSettings(eps_tol=0.03))
    fill(sup, 0.0, 20.0)
    sup.push(1.0, 20.0)
    for _ in range(N - 1):
        sup.push(0.0, 20.0)
        assert sup.rms == 0.5 and sup.decide(0.0, True) is None   # √(1/4)
    sup.push(0.0, 20.0)
    assert sup.rms == 0.0 and sup.decide(0.0, True) == "to_mpc"


# ------------------------------------------------------------------ settings from a preset
def test_settings_from_params_and_switch_only_for_clmpc():
    values = {"switch.eps_tol": 0.04, "switch.x_min": 3.0, "switch.dwell": 1.5,
              "switch.switch_back": False, "switch.eps_back": 0.7}
    s = SwitchSettings.from_params(Params(values))
    assert (s.enabled, s.eps_tol, s.x_min, s.dwell, s.switch_back, s.eps_back) == (
        True, 0.04, 3.0, 1.5, False, 0.7)
    assert not SwitchSettings.from_params(Params({"switch.enabled": False})).enabled
    assert Params()["controller"] == "clmpc"
    for other in ("clmrac", "mrac", "baseline"):
        assert not SwitchSettings.from_params(Params({"controller": other})).enabled
