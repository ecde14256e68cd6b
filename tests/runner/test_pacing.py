"""The :class:`~clmpc_app.runner.pacing.Pacer` alone, with made-up times (no thread, no clock)."""

from __future__ import annotations

import math

import pytest

from clmpc_app.core.params import ParamError
from clmpc_app.runner.pacing import SPEED_FASTEST, Pacer, check_speed


def test_speed_is_validated() -> None:
    assert check_speed(0.1) == 0.1 and check_speed(10) == 10.0
    assert check_speed(SPEED_FASTEST) == SPEED_FASTEST
    for bad in (0.05, 11.0, float("nan"), -1.0, -math.inf, True, "1", None):
        with pytest.raises(ParamError):
            check_speed(bad)  # type: ignore[arg-type]
    with pytest.raises(ParamError):
        Pacer(speed=20.0)


def test_paused_nothing_is_due_and_steps_are_due_at_once() -> None:
    pacer = Pacer()
    assert pacer.due(now=5.0, t=0.0) is None
    pacer.request_steps(3)
    assert not pacer.playing and pacer.budget == 3
    assert [pacer.due(5.0, 0.0), pacer.advanced(5.0, 0.01)] == [0.0, False]
    assert pacer.advanced(5.0, 0.02) is False
    assert pacer.advanced(5.0, 0.03) is True  # the requested steps ran out
    assert pacer.budget == 0 and pacer.due(5.0, 0.03) is None
    with pytest.raises(ValueError):
        pacer.request_steps(0)


def test_real_time_schedule_at_each_speed() -> None:
    for speed in (0.5, 1.0, 4.0):
        pacer = Pacer(speed=speed)
        pacer.play(now=100.0, t=2.0)
        assert pacer.due(100.0, 2.0) == 0.0
        # the sample at t = 2.5 is due 0.5 / speed wall-clock seconds after the anchor
        assert pacer.due(100.0, 2.5) == pytest.approx(0.5 / speed)
        assert pacer.due(100.0 + 0.25 / speed, 2.5) == pytest.approx(0.25 / speed)
        assert pacer.due(100.0 + 0.5 / speed, 2.5) == 0.0
        assert pacer.slips == 0


def test_fastest_is_always_due_and_pause_cancels_steps() -> None:
    pacer = Pacer(speed=SPEED_FASTEST, playing=True)
    assert pacer.due(0.0, 1e6) == 0.0
    pacer.request_steps(5)
    pacer.pause()
    assert pacer.budget == 0 and pacer.due(0.0, 0.0) is None


def test_a_backlog_over_max_lag_is_dropped_and_counted() -> None:
    pacer = Pacer(speed=2.0, max_lag=1.0)
    pacer.play(now=0.0, t=0.0)
    assert pacer.due(now=0.9, t=0.0) == 0.0 and pacer.slips == 0  # 1.8 s behind at 2× : ok
    assert pacer.due(now=1.5, t=0.0) == 0.0 and pacer.slips == 1  # 3 s behind: dropped
    # re-anchored at the present: the next sample is due dt / speed later, not at once
    assert pacer.due(now=1.5, t=0.01) == pytest.approx(0.005)


def test_set_speed_re_anchors_so_no_burst_follows() -> None:
    pacer = Pacer(speed=1.0)
    pacer.play(now=0.0, t=0.0)
    assert pacer.due(now=0.5, t=0.5) == 0.0
    pacer.set_speed(0.1, now=0.5, t=0.5)
    assert pacer.due(now=0.5, t=0.51) == pytest.approx(0.1)
    with pytest.raises(ParamError):
        pacer.set_speed(0.0, now=0.5, t=0.5)
    assert pacer.speed == 0.1


def test_measured_speed_follows_the_samples_taken() -> None:
    pacer = Pacer(speed=2.0)
    pacer.play(now=10.0, t=0.0)
    assert pacer.measured_speed() == 0.0
    for i in range(1, 51):  # 2 simulated seconds per wall second
        pacer.advanced(now=10.0 + i * 0.02, t=i * 0.04)
    assert pacer.measured_speed() == pytest.approx(2.0)
    pacer.pause()
    assert pacer.measured_speed() == 0.0
    pacer.play(now=20.0, t=2.0)  # a new anchor forgets the old samples
    assert pacer.measured_speed() == 0.0


def test_halt_stops_play_and_steps() -> None:
    pacer = Pacer(playing=True)
    pacer.request_steps(2)
    pacer.halt()
    assert not pacer.playing and pacer.budget == 0 and pacer.due(0.0, 0.0) is None
