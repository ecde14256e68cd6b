"""Server-side enforcement of every choice a browser makes, over a real websocket.

A plain websocket client speaking viser's protocol (``bench/bench_load.py``'s WireClient)
sends what a crafted page could: values of the wrong type, options that are not offered, a
preset path, a recording path outside the recordings folder, deep or huge TOML. Each is
refused visibly (the panel's message line), never with a traceback, changes nothing in the
run, and a browser that connects afterwards sees the values in use.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import helpers
import pytest
from helpers import bench_module, free_port

from clmpc_app.config import presets
from clmpc_app.core.params import SPEC_BY_KEY, ParamError
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.controls import MAX_LIST_TEXT, format_list
from clmpc_app.dashboard.session import recording_target
from clmpc_app.runner import Runner

bench_load = bench_module("bench_load")


def wait_for(pred: Callable[[], Any], timeout: float = 5.0) -> Any:
    return helpers.wait_for(pred, timeout, 0.01)


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Path]]:
    out = {name: tmp_path_factory.mktemp(name) for name in ("presets", "recordings",
                                                              "outside")}
    with pytest.MonkeyPatch.context() as mp:    # restores the session's folder afterwards
        mp.setenv("CLMPC_PRESET_DIR", str(out["presets"]))
        yield out


@pytest.fixture(scope="module")
def dash(folders: dict[str, Path]) -> Iterator[Dashboard]:
    runner = Runner(presets.load("paper")).start()
    d = Dashboard(runner, port=free_port(), record_dir=folders["recordings"])
    yield d
    runner.stop()
    d.stop()


@pytest.fixture
def client(dash: Dashboard) -> Iterator[Any]:
    dash.panel.messages.line.content = ""
    with bench_load.capture_faults() as faults, bench_load.WireClient(dash.url) as c:
        yield c
    assert faults == [], faults  # no traceback, no warning, nothing on stderr


def uuid(client: Any, label: str) -> str:
    (found,) = [u for u, p in client.props.items() if p.get("label") == label and
                client.types[u] != "GuiFolderMessage"]
    return found


def control_label(dash: Dashboard, key: str) -> str:
    return str(dash.controls.controls[key].handles[0].label)


def send(client: Any, target: str, value: Any, **extra: Any) -> None:
    client.send("GuiUpdateMessage", uuid=target, updates={"value": value, **extra})


def refused_after(dash: Dashboard, n: int, before: int) -> bool:
    return wait_for(lambda: dash.guard.refused >= before + n)


@pytest.mark.parametrize(("key", "values"), [
    ("adaptive.gamma_w", ["abc", None, [1.0], True, math.nan, math.inf, {"x": 1}]),
    # a number box is a text box (issue 22, item 3): the guard refuses what is not text;
    # text that is not a number is refused when it is applied (test_malformed_number_text)
    ("mpc.horizon", [math.nan, math.inf, -math.inf, 2.5, 3, None]),
    ("mpc.max_iter", [math.nan, math.inf, 4000, [4000]]),
    ("limits.saturate", ["false", 0, None]),
    ("controller", ["evil", 1, None]),
    ("sim.x0", [["a", 1.0], [1.0], None, [math.nan, 0.0], [1.0, 2.0]]),
])
def test_a_value_of_the_wrong_type_is_refused_visibly(dash: Dashboard, client: Any, key: str,
                                                      values: list[Any]) -> None:
    target = uuid(client, control_label(dash, key))
    before, params = dash.guard.refused, dash.runner.params
    shown = dash.controls.controls[key].handles[0].value
    for value in values:
        send(client, target, value)
    assert refused_after(dash, len(values), before), dash.guard.refused - before
    assert dash.runner.params == params
    assert dash.controls.controls[key].handles[0].value == shown  # viser never stored it
    assert wait_for(lambda: "refused" in dash.panel.messages.line.content)
    assert SPEC_BY_KEY[key].symbol in dash.panel.messages.line.content
    # the sender's widget is set back to the value in use
    assert client.pump(lambda c: same(c.values[target], shown), 5.0)
    with bench_load.WireClient(dash.url) as late:  # and a new browser sees that value
        assert same(late.values[uuid(late, control_label(dash, key))], shown)


def same(a: Any, b: Any) -> bool:
    """Equal, numbers approximately (a number box holds text)."""
    return a == b if isinstance(b, str) else a == pytest.approx(b)


@pytest.mark.parametrize(("typed", "why"), [
    ("0.0.1", "cannot read '0.0.1' as a number"), ("1,5", "with a point for decimals"),
    ("1e999", "'1e999' is not a finite number"), ("abc", "cannot read 'abc'"),
    ("nan", "cannot read 'nan'"), ("   ", "the box is empty"),
    ("0.1, 0.2", "cannot read '0.1, 0.2' as a number"),
])
def test_malformed_number_text_is_refused_and_the_value_in_use_comes_back(
        dash: Dashboard, client: Any, typed: str, why: str) -> None:
    """Issue 22, item 3: what viser's number input misread or dropped is refused visibly."""
    control = dash.controls.controls["mpc.eps"]
    target = uuid(client, control_label(dash, "mpc.eps"))
    before = dash.runner.params["mpc.eps"]
    send(client, target, typed)
    enter(client)
    line = lambda: html.unescape(dash.panel.messages.line.content)  # noqa: E731
    assert wait_for(lambda: why in line(), 5.0), line()
    assert "ε_OSQP stays 1e-05" in line()
    assert dash.runner.params["mpc.eps"] == before
    assert wait_for(lambda: control.value() == before)
    assert client.pump(lambda c: c.values[target] == control.handles[0].value, 5.0)


def enter(client: Any) -> None:
    """What Enter in a box sends: the controls' form is submitted."""
    form = next(u for u, t in client.types.items() if t == "GuiFormMessage")
    client.send("GuiFormSubmitMessage", uuid=form)


def test_a_number_still_being_typed_waits_for_enter(dash: Dashboard, client: Any) -> None:
    """"1e" on the way to "1e-5", after a pause longer than the quiet time, is kept in the
    box and not refused; Enter refuses it and puts the value in use back."""
    control = dash.controls.controls["mpc.eps"]
    target = uuid(client, control_label(dash, "mpc.eps"))
    send(client, target, "1e")
    assert wait_for(lambda: "finish the number" in dash.panel.messages.line.content, 5.0)
    assert control.handles[0].value == "1e" and dash.runner.params["mpc.eps"] == 1e-5
    enter(client)
    assert wait_for(lambda: "cannot read '1e'" in html.unescape(
        dash.panel.messages.line.content), 5.0)
    assert wait_for(lambda: control.handles[0].value == "1e-05", 5.0)


def test_scientific_notation_and_a_pair_are_read_exactly(dash: Dashboard, client: Any) -> None:
    send(client, uuid(client, control_label(dash, "mpc.eps")), "2.5e-6")
    send(client, uuid(client, control_label(dash, "plant.noise")), "0.1, 0.2")
    send(client, uuid(client, control_label(dash, "mpc.max_iter")), " 5e3 ")
    assert wait_for(lambda: dash.runner.params["mpc.eps"] == 2.5e-6)
    assert wait_for(lambda: dash.runner.params["plant.noise"] == (0.1, 0.2))
    assert wait_for(lambda: dash.runner.params["mpc.max_iter"] == 5000)
    assert wait_for(lambda: dash.controls.controls["mpc.max_iter"].handles[0].value == "5000")
    for key in ("mpc.eps", "plant.noise", "mpc.max_iter"):
        dash.runner.set_param(key, presets.load("paper")[key], source="test")


def test_only_a_value_may_be_set_and_buttons_only_pressed(dash: Dashboard, client: Any) -> None:
    slider = uuid(client, control_label(dash, "adaptive.gamma_w"))
    before, generation = dash.guard.refused, dash.runner.snapshot().generation
    send(client, slider, 3.0, label="hijacked")
    client.send("GuiUpdateMessage", uuid=slider, updates={"label": "hijacked"})
    client.send("GuiUpdateMessage", uuid=slider, updates=[1, 2])
    send(client, client.button("Reset"), False)
    send(client, uuid(client, "Speed"), "11×")
    assert refused_after(dash, 5, before)
    assert dash.runner.params["adaptive.gamma_w"] == 6.0
    assert dash.runner.snapshot().generation == generation and dash.runner.snapshot().speed == 1.0
    assert dash.controls.controls["adaptive.gamma_w"].handles[0].label == control_label(
        dash, "adaptive.gamma_w")


def test_a_button_group_takes_only_one_of_its_buttons(dash: Dashboard, client: Any) -> None:
    view = uuid(client, "View: 20 s")
    before = dash.guard.refused
    for value in ("Everything", True, None, ["Whole run"]):
        send(client, view, value)
    assert refused_after(dash, 4, before)
    assert dash.timeline.view.span == 20.0
    send(client, view, "Whole run")
    assert wait_for(lambda: dash.timeline.view.span is None)
    send(client, view, "Last 20 s")
    assert wait_for(lambda: dash.timeline.view.span == 20.0)


def test_a_valid_value_still_reaches_the_simulation(dash: Dashboard, client: Any) -> None:
    send(client, uuid(client, control_label(dash, "adaptive.gamma_w")), 4)  # int to a float
    assert wait_for(lambda: dash.runner.params["adaptive.gamma_w"] == 4.0)
    dash.session.load_preset("paper")


@pytest.mark.parametrize("text", [
    "[" * 600 + "]" * 600,                                   # RecursionError in tomllib
    "[[5, 10, [[[[[[30]]]]]]]]",                             # deeper than a list needs
    "[" + "[5.0, 10.0, 30.0], " * (MAX_LIST_TEXT // 18) + "]",  # over the size limit
    "x" * 200_000,                                           # over any text limit
])
def test_deep_or_huge_toml_is_refused_before_it_is_stored(dash: Dashboard, client: Any,
                                                          text: str) -> None:
    spec = SPEC_BY_KEY["command.segments"]
    label = control_label(dash, spec.key)
    target = uuid(client, label)
    accepted = format_list(spec, dash.runner.params[spec.key])
    before = dash.guard.refused
    send(client, target, text)
    assert refused_after(dash, 1, before)
    assert dash.controls.controls[spec.key].handles[0].value == accepted
    assert wait_for(lambda: "refused" in dash.panel.messages.line.content)
    assert client.pump(lambda c: c.values[target] == accepted, 5.0)
    with bench_load.WireClient(dash.url) as late:
        assert late.values[uuid(late, label)] == accepted


@pytest.mark.parametrize("text", [
    "[{ t = 40, W = [1, 2",                                  # not TOML
    "[{ t = 40, W = [" + "1" * 5000 + ", 0, 0, 0, 0, 0] }]",  # an int Python cannot convert
])
def test_malformed_toml_is_refused_and_the_widget_restored(dash: Dashboard, client: Any,
                                                           text: str) -> None:
    spec = SPEC_BY_KEY["plant.changes"]
    label = control_label(dash, spec.key)
    target = uuid(client, label)
    accepted = format_list(spec, dash.runner.params[spec.key])
    send(client, target, text)  # passes the guard, not the parser
    assert wait_for(lambda: "cannot read" in dash.panel.messages.line.content)
    assert dash.runner.params[spec.key] == presets.load("paper")[spec.key]
    assert wait_for(lambda: dash.controls.controls[spec.key].handles[0].value == accepted)
    with bench_load.WireClient(dash.url) as late:
        assert late.values[uuid(late, label)] == accepted


def test_an_unlisted_preset_path_is_refused(dash: Dashboard, client: Any,
                                            folders: dict[str, Path]) -> None:
    evil = folders["outside"] / "evil.toml"
    evil.write_text('name = "evil"\n[adaptive]\ngamma_w = 1.0\n')
    assert presets.load(str(evil))["name"] == "evil"  # loadable, were it allowed
    target = uuid(client, "Preset")
    before, generation = dash.guard.refused, dash.runner.snapshot().generation
    for value in (str(evil), "../outside/evil", "paper\n", "evil"):
        send(client, target, value)
    assert refused_after(dash, 4, before)
    # and without the guard (a callback that was handed the value anyway)
    assert not dash.panel.presets.load_preset(str(evil))
    assert "not one of the listed presets" in dash.panel.messages.line.content
    assert dash.runner.wait_applied()    # a load it had asked for would be in effect now
    assert dash.runner.params["name"] == "paper"
    assert dash.runner.snapshot().generation == generation
    other = next(n for n in presets.builtin_names() if n != "paper")
    send(client, target, other)  # a listed one loads
    assert wait_for(lambda: dash.runner.params["name"] == other)
    assert dash.runner.snapshot().generation == generation + 1 or dash.runner.wait_applied()
    dash.session.load_preset("paper")


def test_a_recording_outside_the_recordings_folder_is_refused(
        dash: Dashboard, client: Any, folders: dict[str, Path]) -> None:
    outside, inside = folders["outside"], folders["recordings"]
    file_box, toggle = uuid(client, "Recording file"), uuid(client, "Record")
    link = inside / "link.rrd"
    link.symlink_to(outside / "target.rrd")
    recording, line = dash.panel.recording, dash.panel.messages.line
    for text in (str(outside / "x.rrd"), f"{inside}/../outside/x.rrd", "../x.rrd",
                 "sub/x.rrd", "x.txt", ".hidden.rrd", "x.partial.rrd", "link.rrd", ""):
        send(client, file_box, text)
        assert wait_for(lambda t=text: recording.record_file.value == t)
        send(client, toggle, True)
        assert wait_for(lambda: "recordings are written to" in line.content), text
        assert wait_for(lambda: recording.record.value is False) and recording.recorder is None
        line.content = ""
    assert not [p for p in outside.iterdir() if p.suffix == ".rrd"]
    assert not (outside / "target.rrd").exists()
    assert client.pump(lambda c: c.values[toggle] is False, 5.0)
    send(client, file_box, "ok.rrd")
    assert wait_for(lambda: dash.panel.recording.record_file.value == "ok.rrd")
    send(client, toggle, True)
    assert wait_for(lambda: dash.panel.recording.recorder is not None)
    dash.panel.recording.stop_recording()
    assert (inside / "ok.rrd").is_file()


def test_a_saved_preset_stays_in_the_user_preset_folder(dash: Dashboard, client: Any,
                                                         folders: dict[str, Path]) -> None:
    name_box = uuid(client, "Preset name")
    for name in ("../evil", "/tmp/evil", "a/b", "o k", "a\nb", "x" * 65, ".hidden"):
        send(client, name_box, name)
        assert wait_for(lambda n=name: dash.panel.presets.save_name.value == n)
        client.click(client.button("Save preset"))
        assert wait_for(lambda: "not allowed" in dash.panel.messages.line.content), name
        dash.panel.messages.line.content = ""
    assert list(folders["presets"].iterdir()) == []
    send(client, name_box, "tuned")
    assert wait_for(lambda: dash.panel.presets.save_name.value == "tuned")
    client.click(client.button("Save preset"))
    assert wait_for(lambda: (folders["presets"] / "tuned.toml").is_file())


def test_recording_target_rules(tmp_path: Path) -> None:
    assert recording_target("a.rrd", tmp_path) == tmp_path / "a.rrd"
    assert recording_target(str(tmp_path / "b.RRD"), tmp_path) == tmp_path / "b.RRD"
    for bad in ("../a.rrd", "/etc/a.rrd", "a.rrd.txt", ".a.rrd", "a.partial.rrd", " ",
                "x\0.rrd"):
        with pytest.raises(ParamError, match="recordings are written to"):
            recording_target(bad, tmp_path)
