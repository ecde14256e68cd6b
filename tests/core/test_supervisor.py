"""The switch test (eq. 11) on scripted residual and state traces."""

from clmpc_app.core.records import MODE_ADAPTIVE, MODE_MPC
from clmpc_app.core.supervisor import Supervisor, SwitchSettings

DT = 0.01


def drive(sup, residuals, x_norms, full_rank=True, t0=0.0):
    """Feed traces sample by sample; apply decisions; return (t, decision) pairs."""
    log = []
    for i, (res, xn) in enumerate(zip(residuals, x_norms, strict=True)):
        t = t0 + i * DT
        sup.push(res, xn)
        rank = full_rank(t) if callable(full_rank) else full_rank
        d = sup.decide(t, rank)
        if d is not None:
            sup.commit(d, t)
            log.append((round(t, 6), d))
    return log


def make(**kw):
    return Supervisor(100, SwitchSettings(**kw))


def test_small_residual_with_excitation_and_full_rank_switches_once_window_is_full():
    sup = make()
    log = drive(sup, [0.01] * 300, [20.0] * 300)
    assert log == [(0.99, "to_mpc")]
    assert sup.mode == MODE_MPC


def test_no_switch_without_excitation():
    sup = make()
    assert drive(sup, [0.0] * 500, [2.0] * 500) == []
    # one unexcited sample anywhere in the window blocks the switch
    xn = [20.0] * 500
    xn[50] = 1.0
    sup = make()
    assert drive(sup, [0.0] * 500, xn)[0] == (1.5, "to_mpc")


def test_no_switch_without_full_rank():
    sup = make()
    assert drive(sup, [0.0] * 400, [20.0] * 400, full_rank=False) == []
    sup = make()
    log = drive(sup, [0.0] * 400, [20.0] * 400, full_rank=lambda t: t >= 3.0)
    assert log == [(3.0, "to_mpc")]


def test_no_switch_above_eps_tol():
    sup = make(eps_tol=0.03)
    assert drive(sup, [0.031] * 400, [20.0] * 400) == []
    assert sup.rms > 0.03


def test_switch_back_above_eps_back_respects_dwell_and_needs_no_excitation():
    sup = make(dwell=2.0, eps_back=0.5)
    res = [0.0] * 150 + [1.0] * 600
    xn = [20.0] * 150 + [0.0] * 600
    log = drive(sup, res, xn)
    assert log[0] == (0.99, "to_mpc")
    # residual exceeds 0.5 RMS once half the window is 1.0 (t ≈ 2.0 s) but dwell lasts to 2.99
    assert log[1] == (2.99, "back")
    assert sup.mode == MODE_ADAPTIVE


def test_dwell_blocks_an_early_second_switch():
    sup = make(dwell=5.0)
    res = [0.0] * 120 + [2.0] * 700 + [0.0] * 1200
    log = drive(sup, res, [20.0] * len(res))
    assert log == [(0.99, "to_mpc"), (5.99, "back"), (10.99, "to_mpc")]


def test_switch_back_disabled_or_switch_disabled():
    sup = make(switch_back=False)
    log = drive(sup, [0.0] * 150 + [5.0] * 500, [20.0] * 650)
    assert [d for _, d in log] == ["to_mpc"]
    sup = make(enabled=False)
    assert drive(sup, [0.0] * 300, [20.0] * 300) == []


def test_rms_is_nan_until_window_full_then_exact():
    sup = make()
    for _ in range(99):
        sup.push(0.1, 10.0)
        assert sup.rms != sup.rms  # NaN
    sup.push(0.1, 10.0)
    assert abs(sup.rms - 0.1) < 1e-12
    for _ in range(1000):
        sup.push(0.2, 10.0)
    assert abs(sup.rms - 0.2) < 1e-12
