"""What the widgets show is what runs (issue 12), over a real viser server and websocket.

A plain websocket client speaking viser's protocol (``bench/bench_load.py``'s WireClient)
sends what a browser sends while a user types: one value per keystroke. Only the final value
of each edit is applied, a refused value is replaced by the one in use, and after any
sequence of edits every widget shows the accepted value.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Iterator
from typing import Any

import helpers
import pytest
from helpers import bench_module, free_port

from clmpc_app.config import presets
from clmpc_app.core.params import SPEC_BY_KEY, SPECS, ParamSpec
from clmpc_app.core.records import StepRecord
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.commit import MAX_WAIT_S, SETTLE_S, Settler
from clmpc_app.dashboard.controls import (
    conflict_hint,
    control_label,
    log_marks,
    practical_slider,
    slider_label,
    uses_slider,
)
from clmpc_app.runner import Runner
from clmpc_app.support.clock import FakeClock

bench_load = bench_module("bench_load")
SETTLE = 0.3


def wait_for(pred: Callable[[], Any], timeout: float = 5.0) -> Any:
    return helpers.wait_for(pred, timeout, 0.01)


@pytest.fixture(scope="module")
def dash() -> Iterator[Dashboard]:
    runner = Runner(presets.load("paper")).start()
    d = Dashboard(runner, port=free_port())
    d.controls.settler.settle_s = SETTLE
    yield d
    runner.stop()
    d.stop()


@pytest.fixture(name="fresh")
def fresh_fixture(dash: Dashboard) -> Dashboard:
    return fresh(dash)


def fresh(dash: Dashboard) -> Dashboard:
    """``dash`` back on a paused ``paper``, every widget showing it, no message."""
    dash.session.load_preset("paper")
    dash.runner.pause()
    assert dash.runner.wait_applied()
    assert dash.controls.settled()
    dash.controls.sync(dash.runner.params)
    dash.panel.messages.line.content = ""
    return dash


@pytest.fixture
def client(dash: Dashboard) -> Iterator[Any]:
    with bench_load.WireClient(dash.url) as c:
        yield c


@pytest.fixture(scope="module")
def timed_dash() -> Iterator[tuple[Dashboard, FakeClock]]:
    """A dashboard whose settler runs on a fake clock: the tests move its time, so "not
    applied yet" is checked at an exact time, not after a sleep. The production settle
    times (0.6 s, a slider 0.25 s)."""
    clock = FakeClock(settle_timeout=10.0)
    runner = Runner(presets.load("paper")).start()
    d = Dashboard(runner, port=free_port(), commit_clock=clock)
    clock.waiters(1)
    yield d, clock
    runner.stop()
    d.stop()


@pytest.fixture
def timed(timed_dash: tuple[Dashboard, FakeClock]) -> Iterator[tuple[Dashboard, FakeClock,
                                                                     Any]]:
    """The fake-clock dashboard on a fresh ``paper`` with a connected wire client."""
    dash, clock = timed_dash
    clock.advance(MAX_WAIT_S)           # whatever an earlier test left typed is applied now
    fresh(dash)
    with bench_load.WireClient(dash.url) as c:
        yield dash, clock, c


def type_arrived(dash: Dashboard, client: Any, target: str, text: str) -> None:
    """Type ``text`` as :func:`type_into` does, without gaps (the fake clock stands still
    meanwhile), and return once every keystroke that changes the value has reached the
    settler (viser runs the widget callbacks on a thread pool, in no fixed order)."""
    before = dash.controls.settler.touches
    shown, expected = client.values[target], 0
    for value in keystrokes(client, target, text):
        expected += value != shown          # viser calls back only on a change
        shown = value
        send(client, target, value)
    assert wait_for(lambda: dash.controls.settler.touches == before + expected), \
        (dash.controls.settler.touches - before, expected)


def uuid(client: Any, label: str) -> str:
    (found,) = [u for u, p in client.props.items() if p.get("label") == label and
                client.types[u] not in ("GuiFolderMessage", "GuiFormMessage")]
    return found


def keystrokes(client: Any, target: str, text: str) -> list[Any]:
    """What a browser sends while ``text`` is typed: into a number box (a text input since
    issue 22) every prefix, into a slider's box every parseable prefix as a number."""
    if client.types[target] == "GuiTextMessage":
        return [text[:i] for i in range(1, len(text) + 1)]
    out: list[Any] = []
    for i in range(1, len(text) + 1):
        try:
            out.append(float(text[:i]))
        except ValueError:
            continue
    return out


def numbers(control: Any) -> tuple[Any, ...]:
    """What each widget of a control shows, as numbers (a number box holds text)."""
    return tuple(control.value(i) for i in range(len(control.handles)))


def same(a: Any, b: Any) -> bool:
    """A widget value (text or number) equals ``b``, numbers approximately."""
    if isinstance(a, str) and not isinstance(b, str):
        try:
            a = float(a)
        except ValueError:
            return False
    if isinstance(b, str):
        return a == b
    return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)


def type_into(client: Any, target: str, text: str, gap: float = 0.03) -> None:
    """What a browser sends while ``text`` is typed, one message per keystroke."""
    for value in keystrokes(client, target, text):
        send(client, target, value)
        client.drain()
        time.sleep(gap)


def send(client: Any, target: str, value: Any) -> None:
    """Send a widget value; the sender's widget shows it (viser echoes nothing back)."""
    client.send("GuiUpdateMessage", uuid=target, updates={"value": value})
    client.values[target] = value


def changes(records: list[StepRecord], key: str) -> list[str]:
    return [e.text for r in records for e in r.events
            if e.kind == "param_change" and e.text.startswith(f"{key}:")]


def settle(dash: Dashboard) -> None:
    time.sleep(0.05)
    assert dash.controls.settled(10.0)
    assert dash.runner.wait_applied()


# ---------------------------------------------------------------- the commit
def test_a_typed_number_is_applied_once_with_its_final_value(timed: tuple[Any, ...]) -> None:
    dash, clock, client = timed
    runner = dash.runner
    seen: list[StepRecord] = []
    unsubscribe = runner.records.subscribe(seen.append)
    try:
        type_arrived(dash, client, uuid(client, control_label(SPEC_BY_KEY["limits.p_max"])),
                     "40")
        clock.advance(SETTLE_S - 0.001)
        assert runner.params["limits.p_max"] == 80.0  # not yet: the user may type on
        clock.advance(0.001)                          # 0.6 s after the last keystroke
        assert runner.params["limits.p_max"] == 40.0
        clock.advance(MAX_WAIT_S)
        assert dash.controls.settled() and dash.controls.settler.commits == 1
        runner.step()
        assert runner.wait_applied()
    finally:
        unsubscribe()
    assert changes(seen, "limits.p_max") == ["limits.p_max: 80 -> 40 (dashboard)"]
    assert numbers(dash.controls.controls["limits.p_max"]) == (40.0, 40.0)


def test_a_slider_applies_a_click_at_once_and_a_drag_0_25_s_after_it_stops(
        timed: tuple[Any, ...]) -> None:
    dash, clock, client = timed
    control = dash.controls.controls["limits.p_max"]
    target = uuid(client, str(control.handles[1].label))          # its practical slider
    before = dash.controls.settler.touches
    send(client, target, control.slider_value(50.0))               # a click: at once
    assert wait_for(lambda: dash.controls.settler.touches == before + 1)
    assert dash.controls.settled()                                 # no clock move needed
    assert dash.runner.params["limits.p_max"] == pytest.approx(50.0)
    clock.advance(0.1)
    send(client, target, control.slider_value(60.0))               # the drag goes on
    assert wait_for(lambda: dash.controls.settler.touches == before + 2)
    clock.advance(0.249)
    assert dash.runner.params["limits.p_max"] == pytest.approx(50.0)
    clock.advance(0.001)                                           # 0.25 s after it
    assert dash.runner.params["limits.p_max"] == pytest.approx(60.0)
    assert numbers(control) == pytest.approx((60.0, 60.0))


def test_n_p_typed_over_n_c_is_checked_with_its_final_value(fresh: Dashboard,
                                                             client: Any) -> None:
    runner = fresh.runner
    target = uuid(client, control_label(SPEC_BY_KEY["mpc.horizon"]))
    type_into(client, target, "60")  # "6" alone would conflict with N_c = 10
    settle(fresh)
    assert runner.params["mpc.horizon"] == 60
    assert "refused" not in fresh.panel.messages.line.content
    assert fresh.controls.controls["mpc.horizon"].value() == 60
    with bench_load.WireClient(fresh.url) as late:  # the sender shows what it typed
        assert late.values[uuid(late, control_label(SPEC_BY_KEY["mpc.horizon"]))] == "60"


def test_a_conflicting_value_says_what_to_change_first(fresh: Dashboard, client: Any) -> None:
    runner = fresh.runner
    target = uuid(client, control_label(SPEC_BY_KEY["mpc.horizon"]))
    type_into(client, target, "5")
    settle(fresh)
    assert runner.params["mpc.horizon"] == 30
    message = fresh.panel.messages.line.content
    assert "refused" in message and "N_p stays 30" in message
    assert "N_c is 10" in message and "change N_c first" in message
    assert client.pump(lambda c: c.values[target] == "30", 5.0)


def test_a_conflict_with_a_staged_value_names_it_staged(fresh: Dashboard,
                                                        client: Any) -> None:
    runner = fresh.runner
    runner.set_param("mpc.control_horizon", 20, source="test")  # staged for Reset
    assert fresh.controls.controls["mpc.control_horizon"].value() == 20
    type_into(client, uuid(client, control_label(SPEC_BY_KEY["mpc.horizon"])), "15")
    settle(fresh)
    assert runner.params["mpc.horizon"] == 30
    assert "N_c is 20 (staged, applied on Reset): change N_c first" in \
        fresh.panel.messages.line.content


def test_a_refused_value_restores_the_value_in_use_not_a_prefix(fresh: Dashboard,
                                                                client: Any) -> None:
    runner = fresh.runner
    target = uuid(client, control_label(SPEC_BY_KEY["limits.p_max"]))
    type_into(client, target, "2000")  # 2, 20, 200 are valid; 2000 is not
    settle(fresh)
    assert runner.params["limits.p_max"] == 80.0
    assert numbers(fresh.controls.controls["limits.p_max"]) == (80.0, 80.0)
    assert client.pump(lambda c: c.values[target] == "80", 5.0)
    message = fresh.panel.messages.line.content
    assert "refused" in message and "p_max stays 80" in message
    with bench_load.WireClient(fresh.url) as late:
        assert late.values[uuid(late, control_label(SPEC_BY_KEY["limits.p_max"]))] == "80"


def test_enter_applies_at_once(timed: tuple[Any, ...]) -> None:
    dash, clock, client = timed
    t0 = clock.now()
    type_arrived(dash, client, uuid(client, control_label(SPEC_BY_KEY["switch.eps_tol"])),
                 "0.05")
    clock.advance(0.0)                  # the settler has seen every keystroke: still waiting
    assert dash.runner.params["switch.eps_tol"] == 0.03
    assert dash.controls.settler.is_waiting("switch.eps_tol")
    form = next(u for u, t in client.types.items() if t == "GuiFormMessage")
    client.send("GuiFormSubmitMessage", uuid=form)  # what Enter in the form sends
    assert wait_for(lambda: dash.runner.params["switch.eps_tol"] == 0.05, 3.0)
    assert clock.now() == t0                                      # and no time passed


def test_a_checkbox_applies_at_once(timed: tuple[Any, ...]) -> None:
    dash, clock, client = timed
    t0 = clock.now()
    target = uuid(client, control_label(SPEC_BY_KEY["limits.saturate"]))
    client.send("GuiUpdateMessage", uuid=target, updates={"value": False})
    assert wait_for(lambda: dash.runner.params["limits.saturate"] is False, 3.0)
    assert clock.now() == t0 and not dash.controls.settler.waiting()


def test_a_refused_value_by_the_simulation_is_shown_back(fresh: Dashboard) -> None:
    """The runner's Staging takes the running value back when the simulation refuses a
    live value; the widgets follow (the notice says so)."""
    runner = fresh.runner
    control = fresh.controls.controls["adaptive.gamma_w"]
    control.handles[0].value = 7.0
    fresh.controls.submit("adaptive.gamma_w")
    runner._staging.refused({"adaptive.gamma_w": 7.0}, runner.sim_params)  # as _apply_live
    runner.notices.publish(_refusal_event())
    assert wait_for(lambda: control.value() == runner.params["adaptive.gamma_w"])


def _refusal_event() -> Any:
    from clmpc_app.core.records import Event

    return Event(0.0, 0, "error", "refused by the simulation: adaptive.gamma_w: test", "WARN")


# ---------------------------------------------------------------- the invariant
def _random_text(rng: random.Random, spec: ParamSpec) -> str:
    lo = spec.lo if spec.lo is not None else -10.0
    hi = spec.hi if spec.hi is not None else 10.0
    pick = rng.random()
    if pick < 0.2:  # out of range
        value = hi * 2 + 1 if hi > 0 else lo * 2 - 1
    elif spec.slider is not None and pick < 0.7:
        value = rng.uniform(*spec.slider)
    else:
        value = rng.uniform(lo, min(hi, lo + 50.0))
    if spec.kind == "int":
        return str(int(round(value)))
    return f"{value:.3g}" if abs(value) < 1e4 else str(int(value))


@pytest.mark.slow
def test_after_any_sequence_of_edits_every_widget_shows_the_value_in_use(
        fresh: Dashboard, client: Any) -> None:
    rng = random.Random(12)
    keys = ("limits.p_max", "mpc.horizon", "mpc.control_horizon", "switch.eps_tol",
            "switch.eps_back", "adaptive.gamma_w", "adaptive.kappa", "limits.delta_min",
            "limits.delta_max", "adaptive.stack_size", "switch.dwell")
    for _ in range(40):
        spec = SPEC_BY_KEY[rng.choice(keys)]
        control = fresh.controls.controls[spec.key]
        index = rng.randrange(len(control.handles))
        target = uuid(client, str(control.handles[index].label))
        if index == 1:  # the practical slider: one value, as a drag sends
            send(client, target, control.slider_value(rng.uniform(*(spec.slider or (0, 1)))))
        else:
            type_into(client, target, _random_text(rng, spec), gap=0.0)
        if rng.random() < 0.3:
            settle(fresh)
    settle(fresh)
    assert fresh.controls.disagreeing() == {}
    # every browser shows it too: this one, and one that connects now
    params = fresh.runner.params
    expected = {uuid(client, str(h.label)): v for k in keys for h, v in zip(
        fresh.controls.controls[k].handles,
        fresh.controls.controls[k].widget_values(params[k]), strict=True)}
    assert client.pump(lambda c: all(same(c.values[u], v) for u, v in
                                     expected.items()), 5.0)
    with bench_load.WireClient(fresh.url) as late:
        for u_label, v in ((str(h.label), v) for k in keys for h, v in zip(
                fresh.controls.controls[k].handles,
                fresh.controls.controls[k].widget_values(params[k]), strict=True)):
            assert same(late.values[uuid(late, u_label)], v), u_label


# ---------------------------------------------------------------- practical slider ranges
def test_practical_ranges_are_inside_the_bounds_and_hold_the_default() -> None:
    ranged = [s for s in SPECS if s.slider is not None]
    assert {s.key for s in ranged} >= {"switch.eps_tol", "switch.eps_back", "limits.p_max",
                                       "mpc.gamma"}
    for spec in ranged:
        lo, hi = spec.slider
        assert spec.lo is not None and spec.hi is not None
        assert spec.lo <= lo < hi <= spec.hi, spec.key
        assert lo <= spec.default <= hi, spec.key
        assert not spec.log or lo > 0, spec.key
    assert SPEC_BY_KEY["switch.eps_tol"].slider == (0.005, 0.2)
    assert SPEC_BY_KEY["switch.eps_back"].slider == (0.1, 2.0)
    assert SPEC_BY_KEY["limits.p_max"].slider == (10.0, 200.0)
    assert SPEC_BY_KEY["mpc.gamma"].slider == (0.0, 20.0)


def test_a_ranged_number_has_a_box_for_any_valid_value_and_a_practical_slider(
        dash: Dashboard) -> None:
    import viser

    for key, control in dash.controls.controls.items():
        spec = SPEC_BY_KEY[key]
        if not practical_slider(spec):
            continue
        box, slider = control.handles
        assert not uses_slider(spec)
        assert isinstance(box, viser.GuiTextHandle) and isinstance(slider,
                                                                   viser.GuiSliderHandle)
        assert control.value() == dash.runner.params[key]      # a strict number box
        assert slider.label == slider_label(spec)
        lo, hi = spec.slider
        if spec.log:
            assert slider.min == pytest.approx(math.log10(lo), abs=0.01)
            assert slider.max == pytest.approx(math.log10(hi), abs=0.01)
        else:
            assert (slider.min, slider.max) == (lo, hi)
    p_max = dash.controls.controls["limits.p_max"].handles[1]
    # a pixel-size step of a 300 px track is about (200 - 10) / 300 < 1 deg/s
    assert (p_max.max - p_max.min) / 300 < 1.0


def test_log_slider_maps_decades_and_clips() -> None:
    runner = Runner(presets.load("paper"))
    d = Dashboard(runner, port=free_port())
    try:
        control = d.controls.controls["switch.eps_tol"]
        assert control.slider_value(0.01) == pytest.approx(-2.0)
        assert control.from_slider(-2.0) == pytest.approx(0.01)
        assert control.from_slider(control.slider_value(0.03)) == pytest.approx(0.03, rel=0.03)
        assert control.slider_value(5.0) == control.handles[1].max  # outside: at the end
        assert control.slider_value(0.0) == control.handles[1].min
        # the decades between are bare ticks: their labels would overlap (issue 22)
        assert list(log_marks(0.005, 0.2)) == [(pytest.approx(-2.30103), "0.005"),
                                                (-2.0, None), (-1.0, None),
                                                (pytest.approx(-0.69897), "0.2")]
        # a value set with the slider is applied and shown in the box
        control.handles[1].value = -1.0
        control.last = 1
        d.controls.submit("switch.eps_tol")
        assert runner.params["switch.eps_tol"] == pytest.approx(0.1)
        assert control.value() == pytest.approx(0.1)
        # a valid value outside the slider range is accepted through the box
        control.handles[0].value = 0.4
        control.last = 0
        d.controls.submit("switch.eps_tol")
        assert runner.params["switch.eps_tol"] == 0.4
        assert control.handles[1].value == control.handles[1].max
    finally:
        d.stop()


# ---------------------------------------------------------------- pieces
def test_conflict_hint_names_the_partner_key() -> None:
    params = presets.load("paper")
    message = "mpc.control_horizon = 10 must not exceed mpc.horizon = 5"
    assert conflict_hint("mpc.horizon", message, params) == \
        " N_c is 10: change N_c first."
    assert conflict_hint("limits.p_max", "limits.p_max = 2000 is out of range", params) == ""


def test_settler_applies_the_last_value_once_after_the_quiet_time() -> None:
    applied: list[tuple[str, float]] = []
    box = {"v": 0.0}
    clock = FakeClock(settle_timeout=10.0)
    settler = Settler(lambda key, client: applied.append((key, box["v"])), settle_s=0.25,
                      max_wait_s=5.0, clock=clock)
    try:
        clock.waiters(1)
        for v in (4.0, 40.0, 400.0):       # keystrokes at 0, 0.125 and 0.25 s
            box["v"] = v
            settler.touch("p", None)
            clock.advance(0.125)
        clock.advance_to(0.499)             # 0.25 s after the last keystroke: not yet
        assert applied == []
        clock.advance_to(0.5)
        assert applied == [("p", 400.0)]
        box["v"] = 1.0
        settler.touch("p", None)
        settler.flush()
        assert settler.idle(5.0)           # flush does not wait for the quiet time
        assert applied[-1] == ("p", 1.0) and clock.now() == 0.5
    finally:
        settler.close()


def test_settler_applies_during_a_long_drag() -> None:
    clock = FakeClock(settle_timeout=10.0)
    applied: list[float] = []
    settler = Settler(lambda key, client: applied.append(clock.now()), settle_s=0.2,
                      max_wait_s=0.5, clock=clock)
    try:
        clock.waiters(1)
        for i in range(27):                # a value every 0.05 s for 1.3 s
            clock.advance_to(round(0.05 * i, 10))
            settler.touch("slider", None)
        assert applied == [0.5, 1.0]       # not only after the drag: every max_wait_s
        clock.advance(0.2)
        assert applied == [0.5, 1.0, 1.5] and settler.idle(5.0)
    finally:
        settler.close()


# ---------------------------------------------------------------- start, end and Reset
def test_the_end_shows_the_last_sample_and_is_announced_to_every_browser() -> None:
    from clmpc_app.dashboard.status_view import info_text, status_text
    from clmpc_app.runner import SPEED_FASTEST

    runner = Runner(presets.load("paper").replace({"sim.duration": 0.5})).start()
    d = Dashboard(runner, port=free_port())
    try:
        with bench_load.WireClient(d.url) as c:
            runner.set_speed(SPEED_FASTEST)
            runner.play()
            assert wait_for(lambda: runner.snapshot().finished, 10.0)
            snap = runner.snapshot()
            assert snap.t == pytest.approx(0.51)  # the next sample's time ...
            assert status_text(snap).startswith("t = 0.50 s")  # ... is not shown
            assert "end of the run: Play restarts at t = 0" in info_text(snap)
            assert c.pump(lambda c: any(n.get("title") == "End of the run"
                                        for n in c.notifications), 5.0)
            assert c.pump(lambda c: (c.status() or "").startswith("t = 0.50 s"), 5.0)
    finally:
        runner.stop()
        d.stop()


def test_reset_clears_the_events_and_puts_the_aircraft_back_at_x0(fresh: Dashboard) -> None:
    from clmpc_app.dashboard.scene import roll_wxyz

    runner = fresh.runner
    fresh.panel.plant_change.perturb_plant()
    runner.step(300)
    assert wait_for(lambda: runner.snapshot().step >= 300, 10.0)
    assert wait_for(lambda: "Plant change" in fresh.panel.event_log.events.content or
                    "plant.W" in fresh.panel.event_log.events.content, 5.0)
    assert wait_for(lambda: abs(fresh.scene.aircraft.wxyz[1]) > 0.01, 5.0)  # it rolled
    fresh.panel.transport.reset_run()
    assert runner.wait_applied()
    assert wait_for(lambda: "plant.W" not in fresh.panel.event_log.events.content, 5.0)
    assert wait_for(lambda: tuple(fresh.scene.aircraft.wxyz) == pytest.approx(
        roll_wxyz(presets.load("paper")["sim.x0"][0])), 5.0)
    fresh.panel.plant_change.restore_plant()


# ---------------------------------------------------------------- comparison scope
def test_a_parameter_of_one_controller_says_so_while_comparing(fresh: Dashboard,
                                                               client: Any) -> None:
    runner = fresh.runner
    runner.set_compared(["mrac"])
    try:
        assert runner.wait_applied()
        send(client, uuid(client, control_label(SPEC_BY_KEY["mpc.q_phi"])), "7")
        settle(fresh)
        assert runner.params["mpc.q_phi"] == 7.0
        assert wait_for(lambda: "means nothing for mrac" in fresh.panel.messages.line.content)
        fresh.panel.messages.line.content = ""
        send(client, uuid(client, control_label(SPEC_BY_KEY["limits.p_max"])), "70")
        settle(fresh)
        assert runner.params["limits.p_max"] == 70.0   # committed: its message is set
        assert "means nothing" not in fresh.panel.messages.line.content   # reaches every run
    finally:
        runner.set_compared([])
