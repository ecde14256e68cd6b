"""Time under the test's control: :class:`clmpc_app.support.clock.FakeClock`, and the debounce
of the dashboard's typed values (:class:`clmpc_app.dashboard.commit.Settler`) driven by it.

Nothing here sleeps: the settler's thread waits on the fake clock, the test moves the clock,
and :meth:`FakeClock.advance` returns once that thread has done what the new time made due.
So "not applied at 0.249 s, applied at 0.25 s" is checked exactly, whatever the load.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest

from clmpc_app.dashboard.commit import MAX_WAIT_S, SETTLE_S, SLIDER_SETTLE_S, Settler
from clmpc_app.support.clock import MONOTONIC, Clock, FakeClock


class Recorder:
    """A settler whose commits are recorded with the fake time they happened at."""

    def __init__(self, clock: FakeClock, **kw: float) -> None:
        self.clock = clock
        self.done: list[tuple[str, float]] = []
        self.settler = Settler(self._commit, clock=clock, **kw)
        clock.waiters(1)                      # its thread waits on the clock

    def _commit(self, key: str, client: object) -> None:
        self.done.append((key, self.clock.now()))


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock(100.0, settle_timeout=10.0)


@pytest.fixture
def rec(clock: FakeClock) -> Iterator[Recorder]:
    r = Recorder(clock)
    yield r
    r.settler.close()


def test_the_production_clock_is_the_monotonic_one() -> None:
    import time

    assert isinstance(MONOTONIC, Clock)
    a = MONOTONIC.now()
    assert a <= time.monotonic() <= MONOTONIC.now()
    cond = threading.Condition()
    with cond:
        MONOTONIC.wait(cond, -1.0)            # a deadline already passed returns at once
        MONOTONIC.wait(cond, 0.0)


def test_a_fake_clock_stands_still_and_never_goes_back(clock: FakeClock) -> None:
    assert isinstance(clock, Clock)
    assert clock.now() == clock.now() == 100.0
    assert clock.advance(0.5) == 100.5 and clock.advance_to(101.0) == 101.0
    with pytest.raises(ValueError):
        clock.advance(-0.1)
    with pytest.raises(ValueError):
        clock.advance_to(100.0)
    assert clock.run_for(1.0, 0.3) == pytest.approx(102.0)


def test_advance_wakes_a_waiting_thread_and_waits_for_it() -> None:
    clock = FakeClock(settle_timeout=5.0)
    cond = threading.Condition()
    seen: list[float] = []
    stop = False

    def worker() -> None:
        with cond:
            while not stop:
                seen.append(clock.now())
                clock.wait(cond, 10.0)

    th = threading.Thread(target=worker, daemon=True)
    th.start()
    clock.waiters(1)
    assert seen == [0.0]
    clock.advance(2.0)                        # returns after the worker saw 2.0
    assert seen[-1] == 2.0
    clock.advance(0.0)                        # a new epoch even without time passing
    assert seen[-1] == 2.0 and len(seen) >= 3
    with cond:
        stop = True
        cond.notify_all()
    th.join(5.0)
    assert not th.is_alive()
    clock.advance(1.0)                        # a thread that ended is not waited for


def test_a_thread_that_never_comes_back_is_reported() -> None:
    clock = FakeClock(settle_timeout=0.2)
    cond = threading.Condition()
    release = threading.Event()

    def worker() -> None:
        with cond:
            clock.now()
            clock.wait(cond, 1.0)
        release.wait(10.0)                     # busy elsewhere, not waiting on the clock

    th = threading.Thread(target=worker, name="stuck-worker", daemon=True)
    th.start()
    clock.waiters(1)
    with pytest.raises(TimeoutError, match="stuck-worker"):
        clock.advance(1.0)
    release.set()
    th.join(5.0)


# ---------------------------------------------------------------- the settler's deadlines
def test_the_settle_times_are_the_documented_ones() -> None:
    # README, "Controls": 0.6 s after the last keystroke, a slider in 0.25 s
    assert (SETTLE_S, SLIDER_SETTLE_S, MAX_WAIT_S) == (0.6, 0.25, 2.0)


def test_a_slider_value_is_applied_exactly_0_25_s_after_it_arrived(rec: Recorder,
                                                                  clock: FakeClock) -> None:
    rec.settler.touch("limits.p_max", settle_s=SLIDER_SETTLE_S)
    clock.advance_to(100.249)
    assert rec.done == [] and rec.settler.is_waiting("limits.p_max")
    clock.advance_to(100.25)                  # due at exactly 0.25 s: applied then
    assert rec.done == [("limits.p_max", 100.25)]
    assert not rec.settler.is_waiting("limits.p_max") and rec.settler.commits == 1
    clock.advance(10.0)
    assert len(rec.done) == 1                 # once


def test_a_sliders_first_value_is_applied_at_once_and_a_drag_when_it_stops(
        rec: Recorder, clock: FakeClock) -> None:
    """Issue 22: a click or an arrow key on a slider lands at once (leading edge); values
    that follow within the settle time are debounced as before (trailing edge)."""
    key = "limits.p_max"
    rec.settler.touch(key, settle_s=SLIDER_SETTLE_S, leading=True)
    assert rec.settler.idle(5.0)              # due now: no clock move needed
    assert rec.done == [(key, 100.0)]
    clock.advance_to(100.1)
    rec.settler.touch(key, settle_s=SLIDER_SETTLE_S, leading=True)   # the drag goes on
    clock.advance_to(100.349)
    assert rec.done == [(key, 100.0)] and rec.settler.is_waiting(key)
    clock.advance_to(100.35)                  # 0.25 s after its last value
    assert rec.done == [(key, 100.0), (key, 100.35)]
    clock.advance_to(100.5)          # quiet for 0.4 s since its last value: a new gesture
    rec.settler.touch(key, settle_s=SLIDER_SETTLE_S, leading=True)
    assert rec.settler.idle(5.0)
    assert rec.done[-1] == (key, 100.5) and len(rec.done) == 3
    clock.advance_to(100.6)          # 0.1 s later: debounced again
    rec.settler.touch(key, settle_s=SLIDER_SETTLE_S, leading=True)
    clock.advance_to(100.849)
    assert len(rec.done) == 3
    clock.advance_to(100.85)
    assert rec.done[-1] == (key, 100.85) and len(rec.done) == 4
    clock.advance_to(101.0)
    assert len(rec.done) == 4
    rec.settler.touch("mpc.eps")              # a typed value has no leading edge
    assert rec.settler.is_waiting("mpc.eps")
    clock.advance_to(101.599)
    assert rec.done[-1][0] == key
    clock.advance_to(101.6)
    assert rec.done[-1] == ("mpc.eps", 101.6)


def test_a_typed_number_is_applied_0_6_s_after_the_last_keystroke(rec: Recorder,
                                                                 clock: FakeClock) -> None:
    rec.settler.touch("limits.p_max")         # "4"
    clock.advance_to(100.4)
    rec.settler.touch("limits.p_max")         # "40": the quiet time starts again
    clock.advance_to(100.6)
    assert rec.done == []                     # 0.6 s after the first keystroke: not yet
    clock.advance_to(100.999)
    assert rec.done == []
    clock.advance_to(101.0)                   # 0.4 + 0.6
    assert rec.done == [("limits.p_max", 101.0)]
    assert rec.settler.touches == 2 and rec.settler.commits == 1


def test_a_slider_never_waits_longer_than_a_typed_number(clock: FakeClock) -> None:
    r = Recorder(clock, settle_s=0.1)         # a settler configured quicker than a slider
    try:
        r.settler.touch("x", settle_s=SLIDER_SETTLE_S)
        clock.advance_to(100.1)
        assert r.done == [("x", 100.1)]
    finally:
        r.settler.close()


def test_a_long_drag_is_applied_at_the_latest_after_max_wait(rec: Recorder,
                                                            clock: FakeClock) -> None:
    for i in range(10):                       # a value every 0.2 s, never quiet for 0.25 s
        clock.advance_to(100.0 + 0.2 * i)
        rec.settler.touch("limits.p_max", settle_s=SLIDER_SETTLE_S)
    clock.advance_to(101.999)
    assert rec.done == []
    clock.advance_to(102.0)                   # 2.0 s after the first unapplied value
    assert rec.done == [("limits.p_max", 102.0)]


def test_keys_settle_independently_in_deadline_order(rec: Recorder,
                                                     clock: FakeClock) -> None:
    rec.settler.touch("a")
    rec.settler.touch("b", settle_s=SLIDER_SETTLE_S)
    clock.advance_to(100.3)
    assert rec.done == [("b", 100.3)] and rec.settler.waiting() == {"a"}
    clock.advance_to(100.6)
    assert [k for k, _ in rec.done] == ["b", "a"]


def test_flush_applies_at_once_without_time_passing(rec: Recorder, clock: FakeClock) -> None:
    rec.settler.touch("a")
    rec.settler.touch("b")
    clock.advance(0.0)
    assert rec.done == []
    rec.settler.flush(("a",))
    clock.advance(0.0)                        # the settler has handled the flush
    assert rec.done == [("a", 100.0)] and rec.settler.waiting() == {"b"}
    rec.settler.flush()
    assert rec.settler.idle(5.0) and rec.done == [("a", 100.0), ("b", 100.0)]
