"""In-process tests of :mod:`clmpc_app.runner` (the thread): transport, parameter updates,
subscriptions, failures. The pacer, the staging and the topics alone: tests/runner/test_pacing.py,
tests/runner/test_staging.py, tests/runner/test_topics.py."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import pytest

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.params import ParamError
from clmpc_app.core.records import Event, StepRecord
from clmpc_app.runner import SPEED_FASTEST, ParamsChanged, Rebuilt, Runner, check_speed
from clmpc_app.support.clock import FakeClock


def wait_for(pred: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


@pytest.fixture
def clock() -> FakeClock:
    """The runner's time, moved by the test (nothing here waits for the wall clock)."""
    return FakeClock(settle_timeout=10.0)


def test_live_value_reaches_the_simulation_at_the_next_step(make_runner) -> None:
    runner = make_runner()
    records: list[StepRecord] = []
    runner.records.subscribe(records.append)
    result = runner.set_param("limits.p_max", 55.0)
    assert result.live == ("limits.p_max",) and result.on_reset == ()
    runner.step()
    assert runner.wait_applied()
    assert records[-1].p_max == pytest.approx(55.0)
    assert runner.sim_params["limits.p_max"] == 55.0


def test_live_value_while_playing_changes_every_later_step(make_runner) -> None:
    runner = make_runner(playing=True, speed=SPEED_FASTEST)
    records: list[StepRecord] = []
    runner.records.subscribe(records.append)
    assert wait_for(lambda: len(records) > 50)
    runner.set_param("limits.p_max", 42.0)
    n = len(records)
    assert wait_for(lambda: len(records) > n + 20)
    later = records[n + 1:]
    assert later and all(r.p_max == pytest.approx(42.0) for r in later)


def test_pause_stops_time(make_runner, clock: FakeClock) -> None:
    runner = make_runner(playing=True, clock=clock)
    clock.waiters(1)
    clock.run_for(0.205, 0.05)
    assert runner.snapshot().t == pytest.approx(0.21)   # every sample due by 0.2 s, no more
    runner.pause()
    assert runner.wait_applied()
    t1 = runner.snapshot().t
    clock.run_for(1.0, 0.1)                  # the runner's thread saw a second pass
    snap = runner.snapshot()
    assert snap.t == t1 and not snap.playing and snap.measured_speed == 0.0


def test_step_advances_exactly_one_sample(make_runner, clock: FakeClock) -> None:
    runner = make_runner(clock=clock)
    clock.waiters(1)
    k0 = runner.snapshot().step
    runner.step()
    assert runner.wait_applied()
    clock.run_for(1.0, 0.1)                  # paused: time passing takes no other sample
    snap = runner.snapshot()
    assert snap.step == k0 + 1 and snap.t == pytest.approx(0.01) and not snap.playing
    n = runner.step_mpc_interval()
    assert n == 5 and runner.wait_applied()
    assert runner.snapshot().step == k0 + 1 + n


def test_step_while_playing_pauses_then_steps(make_runner, clock: FakeClock) -> None:
    runner = make_runner(playing=True, clock=clock)
    clock.waiters(1)
    clock.advance(0.105)
    assert runner.snapshot().step == 11
    runner.step()
    assert runner.wait_applied()
    k = runner.snapshot().step
    assert k == 12
    clock.run_for(1.0, 0.1)
    assert runner.snapshot().step == k and not runner.snapshot().playing


@pytest.mark.parametrize("playing", [True, False])
def test_reset_restarts_at_zero_with_current_params(make_runner, playing: bool) -> None:
    runner = make_runner(playing=True, speed=5.0)
    assert wait_for(lambda: runner.snapshot().t > 0.5)
    if not playing:
        runner.pause()
    runner.set_params({"adaptive.gamma_w": 3.0, "mpc.horizon": 20})
    generation = runner.snapshot().generation
    runner.reset()
    assert runner.wait_applied()
    snap = runner.snapshot()
    assert snap.generation == generation + 1
    assert snap.playing is playing
    assert snap.t < 0.2 if playing else snap.t == 0.0
    assert runner.sim_params["adaptive.gamma_w"] == 3.0
    assert runner.sim_params["mpc.horizon"] == 20
    assert snap.pending == ()


def test_reset_subscribers_see_the_rebuild(make_runner) -> None:
    runner = make_runner()
    seen: list[Rebuilt] = []
    runner.rebuilds.subscribe(seen.append)
    records: list[StepRecord] = []
    runner.records.subscribe(records.append)
    runner.reset()
    runner.step()
    assert runner.wait_applied()
    assert [m.generation for m in seen] == [1] and seen[0].params == runner.params
    assert any("restarted at t = 0" in e.text for e in records[0].events)


def test_rebuild_only_values_wait_for_reset(make_runner) -> None:
    runner = make_runner(playing=True, speed=SPEED_FASTEST)
    result = runner.set_param("adaptive.stack_size", 20)
    assert result.live == () and result.on_reset == ("adaptive.stack_size",)
    assert wait_for(lambda: runner.snapshot().step > 200)
    assert runner.sim_params["adaptive.stack_size"] == 10
    assert runner.pending == {"adaptive.stack_size": 20}
    assert runner.snapshot().pending == ("adaptive.stack_size",)
    assert runner.params["adaptive.stack_size"] == 20
    runner.reset()
    assert runner.wait_applied()
    assert runner.sim_params["adaptive.stack_size"] == 20 and runner.pending == {}


def test_rebuild_only_value_set_back_is_no_longer_pending(make_runner) -> None:
    runner = make_runner()
    runner.set_param("mpc.horizon", 25)
    assert runner.pending == {"mpc.horizon": 25}
    assert runner.set_param("mpc.horizon", 30).on_reset == ()
    assert runner.pending == {}


@pytest.mark.parametrize(("key", "value"), [
    ("switch.eps_tol", -1.0),                # out of range
    ("switch.eps_tol", 0.9),                 # must stay below eps_back = 0.5
    ("adaptive.gamma_w", "fast"),            # wrong type
    ("mpc.horizon", 2.5),                    # not an integer
    ("mpc.control_horizon", 50),             # exceeds the horizon
    ("switch.eps", 0.1),                     # unknown key
    ("plant.W", [1.0, 2.0]),                 # wrong length
])
def test_invalid_value_is_refused_and_changes_nothing(make_runner, key: str,
                                                      value: object) -> None:
    runner = make_runner()
    before = runner.params
    with pytest.raises(ParamError):
        runner.set_param(key, value)
    assert runner.params == before
    runner.step()
    assert runner.wait_applied()
    assert runner.sim_params == before and runner.error is None


def test_speed_is_validated() -> None:
    assert check_speed(0.1) == 0.1 and check_speed(10) == 10.0
    assert check_speed(SPEED_FASTEST) == SPEED_FASTEST
    for bad in (0.05, 11.0, float("nan"), -1.0, True):
        with pytest.raises(ParamError):
            check_speed(bad)  # type: ignore[arg-type]


def test_real_time_pacing(make_runner, clock: FakeClock) -> None:
    """At speed s the sample at simulated time t is taken once s·(clock time) reaches it —
    not before; the measured speed is s."""
    runner = make_runner(playing=True, clock=clock)
    clock.waiters(1)
    dt = runner.snapshot().dt
    clock.advance(dt / 2)                      # half a sample: no time is a sample's own
    for _ in range(100):
        clock.advance(dt)
        snap = runner.snapshot()               # t: the next sample, the first not yet due
        assert snap.t - dt <= clock.now() < snap.t
    assert snap.t == pytest.approx(1.01) and snap.measured_speed == pytest.approx(1.0, rel=0.01)
    t0, w0 = snap.t, clock.now()               # the clock stands still: nothing runs now
    runner.set_speed(4.0)                      # re-anchored: the sample at t0 is due at w0
    assert runner.wait_applied()
    clock.advance(dt / 8)
    for _ in range(300):
        clock.advance(dt / 4)
        snap = runner.snapshot()
        assert snap.t - dt <= t0 + 4.0 * (clock.now() - w0) < snap.t
    assert snap.t - t0 == pytest.approx(3.01)
    assert snap.measured_speed == pytest.approx(4.0, rel=0.01)
    assert snap.slips == 0


def test_a_run_that_falls_behind_drops_the_backlog(make_runner, clock: FakeClock) -> None:
    runner = make_runner(playing=True, clock=clock, max_lag=1.0)
    clock.waiters(1)
    clock.advance(0.995)                      # about 1 s behind: still caught up
    assert runner.snapshot().t == pytest.approx(1.0) and runner.snapshot().slips == 0
    clock.advance(1.5)                        # more than max_lag: re-anchored, no burst
    snap = runner.snapshot()
    assert snap.slips == 1 and snap.t == pytest.approx(1.01)
    clock.advance(0.495)                      # and real time again from there
    assert runner.snapshot().t == pytest.approx(1.5) and runner.snapshot().slips == 1


def test_concurrent_updates_never_corrupt_state(make_runner) -> None:
    runner = make_runner(playing=True, speed=SPEED_FASTEST)
    errors: list[BaseException] = []
    last: dict[str, float] = {}
    keys = ("adaptive.gamma_w", "adaptive.gamma_wb", "limits.p_max", "switch.dwell")

    def hammer(key: str, base: float) -> None:
        try:
            for i in range(200):
                value = base + (i % 17) * 0.1
                runner.set_param(key, value, source=f"thread {key}")
                last[key] = value
                if i % 50 == 0:
                    runner.snapshot()
        except BaseException as exc:
            errors.append(exc)

    def transport() -> None:
        try:
            for i in range(20):
                (runner.pause if i % 2 else runner.play)()
                runner.step()
                with pytest.raises(ParamError):
                    runner.set_param("switch.eps_tol", 5.0)
                time.sleep(0.002)
            runner.play()
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=hammer, args=(k, 2.0 + j)) for j, k in enumerate(keys)]
    threads += [threading.Thread(target=hammer, args=("adaptive.gamma_w", 3.0)),
                threading.Thread(target=transport)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(30)
    assert not errors
    assert runner.wait_applied()
    runner.pause()
    runner.step()
    assert runner.wait_applied()
    assert runner.alive and runner.error is None
    sim, accepted = runner.sim_params, runner.params
    for key in keys:
        assert sim[key] == accepted[key]
    for key in keys[1:]:
        assert sim[key] == pytest.approx(last[key])
    k = runner.snapshot().step
    runner.step()
    assert runner.wait_applied() and runner.snapshot().step == k + 1


def test_subscriber_failure_pauses_reports_and_reset_recovers(make_runner,
                                                              clock: FakeClock) -> None:
    runner = make_runner(playing=True, clock=clock)
    clock.waiters(1)
    notices: list[Event] = []
    runner.notices.subscribe(notices.append)

    failed: list[int] = []

    def broken(rec: StepRecord) -> None:   # fails once; it stays subscribed
        if rec.step == 20 and not failed:
            failed.append(rec.step)
            raise RuntimeError("disk full")

    runner.records.subscribe(broken)
    clock.advance(0.505)
    snap = runner.snapshot()
    assert snap.step == 21                   # paused right after the record of step 20
    assert "disk full" in (snap.error or "") and not snap.playing and runner.alive
    assert notices and notices[-1].level == "ERROR" and "disk full" in notices[-1].text
    assert runner.play() is False
    runner.reset()
    assert runner.wait_applied()
    assert runner.error is None and runner.snapshot().t < 0.2
    assert runner.play() is True
    clock.advance(0.505)
    assert runner.snapshot().t == pytest.approx(0.51) and runner.error is None
    assert len(runner.records) >= 1   # broken still gets records


class ExplodingOnce(Simulation):
    """A simulation whose first run fails at its first step (a fault in the core)."""

    armed = True

    def step(self) -> StepRecord:
        if ExplodingOnce.armed:
            ExplodingOnce.armed = False
            raise FloatingPointError("boom")
        return super().step()


@pytest.mark.patches_core  # a Python subclass of the (maybe compiled) Simulation
def test_simulation_exception_pauses_without_killing_the_thread(make_runner) -> None:
    ExplodingOnce.armed = True
    runner = make_runner(simulation=ExplodingOnce)
    runner.play()
    assert wait_for(lambda: runner.error is not None)
    assert "simulation error at t = 0.00 s" in (runner.error or "") and runner.alive
    runner.reset()
    runner.step()
    assert runner.wait_applied() and runner.error is None and runner.snapshot().step == 1


def test_divergence_pauses_with_the_message(make_runner, clock: FakeClock) -> None:
    params = presets.load("paper").replace({"sim.phi_limit": 10.0, "sim.x0": (30.0, 0.0)})
    runner = make_runner(params, playing=True, clock=clock)
    clock.waiters(1)
    clock.advance(0.5)
    assert runner.error is not None
    snap = runner.snapshot()
    assert snap.diverged and not snap.playing and "divergence" in (snap.error or "")


def test_finished_run_pauses_and_play_restarts(make_runner) -> None:
    params = presets.load("paper").replace({"sim.duration": 0.2})
    runner = make_runner(params, playing=True, speed=SPEED_FASTEST)
    assert wait_for(lambda: runner.snapshot().finished)
    snap = runner.snapshot()
    assert not snap.playing and snap.step == snap.n_samples == 21
    assert runner.play()
    assert runner.wait_applied()
    assert runner.snapshot().generation == snap.generation + 1


def test_load_rebuilds_with_the_new_parameters(make_runner) -> None:
    runner = make_runner(presets.load("paper").replace({"adaptive.gamma_w": 1.0}),
                         playing=True, speed=5.0)
    assert wait_for(lambda: runner.snapshot().t > 0.3)
    seen: list[ParamsChanged] = []
    runner.param_changes.subscribe(seen.append)
    records: list[StepRecord] = []
    runner.records.subscribe(records.append)
    runner.set_param("adaptive.gamma_wb", 2.0)  # staged, then dropped by the load
    runner.load(presets.load("paper"), reason="preset 'paper' loaded")
    assert runner.wait_applied()
    assert runner.snapshot().t < 0.3 and runner.sim_params["adaptive.gamma_w"] == 6.0
    assert runner.sim_params["adaptive.gamma_wb"] == 6.0
    assert [(m.params["name"], m.source) for m in seen] == [("paper", "dashboard"),
                                                             ("paper", "preset")]
    assert wait_for(lambda: any(r.step == 0 for r in records))
    first = next(r for r in records if r.step == 0)
    assert [e.kind for e in first.events] == ["preset_load"]
    assert "preset 'paper' loaded: restarted at t = 0" in first.events[0].text


def test_a_failing_subscriber_of_any_topic_is_reported_and_kept(make_runner) -> None:
    runner = make_runner()
    notices: list[Event] = []
    runner.notices.subscribe(notices.append)
    calls: list[str] = []

    def broken(message: object) -> None:
        calls.append(type(message).__name__)
        raise RuntimeError("subscriber bug")

    runner.param_changes.subscribe(broken)
    runner.set_param("adaptive.gamma_w", 3.0)
    assert calls == ["ParamsChanged"] and runner.error is not None
    runner.set_param("adaptive.gamma_w", 4.0)
    assert calls == ["ParamsChanged"] * 2   # still subscribed
    assert "param_changes subscriber" in runner.error and "subscriber bug" in runner.error
    assert notices[-1].level == "ERROR"
    runner.rebuilds.subscribe(broken)
    runner.reset()
    runner.step()
    assert runner.wait_applied()
    assert calls[-1] == "Rebuilt" and "rebuilds subscriber" in (runner.error or "")
    assert len(runner.rebuilds) == 1 and len(runner.param_changes) == 1


def test_unsubscribe_stops_delivery(make_runner, clock: FakeClock) -> None:
    runner = make_runner(clock=clock)
    clock.waiters(1)
    got: list[StepRecord] = []
    unsubscribe = runner.records.subscribe(got.append)
    runner.play()
    clock.advance(0.195)
    assert [r.step for r in got] == list(range(20))
    unsubscribe()
    clock.advance(0.5)                        # 50 more samples taken, none delivered
    assert runner.snapshot().step == 70 and len(got) == 20


def test_stop_ends_the_thread() -> None:
    runner = Runner(presets.load("paper"), playing=True).start()
    assert runner.alive
    runner.stop()
    assert not runner.alive
