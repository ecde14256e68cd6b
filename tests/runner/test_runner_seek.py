"""Run to next event (Runner.run_to_event, Pacer.seek): as fast as possible until a main-run
record carries a switch, switch back or full-rank event, then paused right after it."""

from __future__ import annotations

import threading

import helpers
import pytest

from clmpc_app import run
from clmpc_app.config import presets
from clmpc_app.core.params import ParamError, Params
from clmpc_app.core.records import StepRecord
from clmpc_app.runner import SEEK_KINDS, SPEED_FASTEST, ComparedRecord
from clmpc_app.runner.pacing import Pacer
from clmpc_app.support.clock import FakeClock

wait_for = helpers.wait_for


@pytest.fixture(scope="module")
def paper_events() -> dict[str, list[tuple[float, int]]]:
    """(t, step) of each seek event of the headless paper run."""
    result = run(presets.load("paper"))
    events: dict[str, list[tuple[float, int]]] = {}
    for e in result.trace.events:
        events.setdefault(e.kind, []).append((e.t, e.step))
    return events


def test_pacer_seek_is_due_at_once_while_paused_and_transport_cancels_it() -> None:
    pacer = Pacer(playing=True, speed=2.0)
    pacer.seek()
    assert pacer.seeking and not pacer.playing and pacer.due(0.0, 5.0) == 0.0
    assert pacer.speed == 2.0
    pacer.end_seek()
    assert not pacer.seeking and pacer.due(0.0, 5.0) is None
    for cancel in (pacer.pause, pacer.halt, lambda: pacer.request_steps(1),
                   lambda: pacer.play(0.0, 0.0)):
        pacer.seek()
        cancel()
        assert not pacer.seeking


@pytest.fixture
def clock() -> FakeClock:
    """The runner's time, moved by the test."""
    return FakeClock(settle_timeout=10.0)


def test_seek_stops_right_after_full_rank_then_after_the_switch(make_runner, paper_events,
                                                                clock: FakeClock) -> None:
    runner = make_runner(speed=2.0, compared=("mrac",), clock=clock)
    clock.waiters(1)
    records: list[StepRecord] = []
    compared: list[ComparedRecord] = []
    seeking: list[bool] = []

    def on_record(rec: StepRecord) -> None:
        records.append(rec)
        seeking.append(runner.snapshot().seeking)

    runner.records.subscribe(on_record)
    runner.compared_records.subscribe(compared.append)
    dt = runner.snapshot().dt
    for kind in ("full_rank", "switch_to_mpc"):
        [(t_event, k_event)] = paper_events[kind]
        assert runner.run_to_event() is True
        assert runner.wait_applied(30.0)
        snap = runner.snapshot()
        assert snap.step == k_event + 1 and snap.t == pytest.approx(t_event + dt)
        assert not snap.seeking and not snap.playing and snap.speed == 2.0
        last = records[-1]
        assert last.step == k_event and kind in {e.kind for e in last.events}
        # the compared run took the same sample in the same step
        assert compared[-1].record.step == k_event
    # seeking throughout; the seek has ended when the event's own record is delivered
    stops = {paper_events[k][0][1] for k in ("full_rank", "switch_to_mpc")}
    assert [k for k, s in enumerate(seeking) if not s] == sorted(stops)
    assert len(seeking) == max(stops) + 1
    # Play goes on at the speed that was set: 2 s of simulated time a second
    t0 = runner.snapshot().t
    assert runner.play()
    clock.run_for(0.5, 0.005)
    snap = runner.snapshot()
    assert snap.playing and snap.speed == 2.0
    assert snap.t - t0 == pytest.approx(1.0, abs=dt * 1.01)
    assert snap.measured_speed == pytest.approx(2.0, rel=0.05)


def test_seek_for_chosen_kinds_and_bad_kinds(make_runner, paper_events) -> None:
    runner = make_runner()
    assert runner.run_to_event(("switch_to_mpc",))
    assert runner.wait_applied(30.0)
    assert runner.snapshot().step == paper_events["switch_to_mpc"][0][1] + 1
    for bad, why in (((), "no event kind"), (("switch",), "unknown event kind 'switch'")):
        with pytest.raises(ParamError, match=why):
            runner.run_to_event(bad)
    assert not runner.snapshot().seeking
    assert set(SEEK_KINDS) == {"switch_to_mpc", "switch_back", "full_rank"}


def _long_quiet_run() -> Params:
    """Ten minutes without a switch: a seek for the switch runs until it is cancelled."""
    return presets.load("paper").replace({"sim.duration": 600.0, "switch.enabled": False})


@pytest.mark.parametrize("how", ["pause", "step", "reset", "play"])
def test_transport_cancels_a_seek(make_runner, how: str, clock: FakeClock) -> None:
    runner = make_runner(_long_quiet_run(), clock=clock)
    clock.waiters(1)
    started = threading.Event()
    runner.records.subscribe(lambda rec: rec.step == 500 and started.set())
    assert runner.run_to_event(("switch_to_mpc",))
    assert started.wait(30.0) and runner.snapshot().seeking
    {"pause": runner.pause, "step": runner.step, "reset": runner.reset,
     "play": runner.play}[how]()
    assert runner.wait_applied()
    snap = runner.snapshot()
    assert not snap.seeking and snap.playing == (how == "play")
    if how == "play":
        return
    assert runner.snapshot().measured_speed == 0.0
    k = runner.snapshot().step
    clock.run_for(1.0, 0.1)              # a second later: paused, not a sample more
    assert runner.snapshot().step == k and runner.snapshot().measured_speed == 0.0
    assert k < snap.n_samples // 2
    if how == "reset":
        assert snap.generation == 1 and k == 0


def test_a_seek_without_the_event_ends_with_the_run(make_runner) -> None:
    runner = make_runner(presets.load("paper").replace({"sim.duration": 3.0}))
    assert runner.run_to_event()         # full rank comes at 6.7 s: after the end
    assert runner.wait_applied(30.0)
    snap = runner.snapshot()
    assert snap.finished and not snap.seeking and snap.step == snap.n_samples


def test_a_seek_is_refused_when_finished_or_failed(make_runner) -> None:
    runner = make_runner(presets.load("paper").replace({"sim.duration": 0.2}),
                         playing=True, speed=SPEED_FASTEST)
    assert wait_for(lambda: runner.snapshot().finished)
    assert runner.run_to_event() is False and not runner.snapshot().seeking
    runner.reset()
    assert runner.run_to_event() is True            # a pending rebuild: seeks from t = 0
    assert runner.wait_applied()
    assert runner.snapshot().finished

    diverging = presets.load("paper").replace({"sim.phi_limit": 10.0, "sim.x0": (30.0, 0.0)})
    runner = make_runner(diverging, playing=True)
    assert wait_for(lambda: runner.error is not None)
    assert runner.run_to_event() is False and not runner.snapshot().seeking


def test_a_live_change_during_a_seek_does_not_cancel_it(make_runner, paper_events) -> None:
    runner = make_runner()
    changed = threading.Event()
    records: list[StepRecord] = []

    def change(rec: StepRecord) -> None:
        records.append(rec)
        if rec.step == 100 and not changed.is_set():
            changed.set()
            runner.set_param("limits.p_max", 90.0, "test")

    runner.records.subscribe(change)
    assert runner.run_to_event(("full_rank",))
    assert runner.wait_applied(30.0)
    assert changed.is_set() and runner.sim_params["limits.p_max"] == 90.0
    snap = runner.snapshot()
    assert snap.step == records[-1].step + 1 > 101 and not snap.seeking
    assert [e.kind for r in records for e in r.events if e.kind in SEEK_KINDS] == ["full_rank"]
    assert "full_rank" in {e.kind for e in records[-1].events}
