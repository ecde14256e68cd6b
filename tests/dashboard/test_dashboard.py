"""In-process tests of the dashboard (no browser): controls from the spec, plots, scene,
recording wiring, server lifecycle and ``clmpc serve`` signals."""

from __future__ import annotations

import math
import re
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
import viser
from helpers import bench_module, free_port, port_is_free, wait_for

from clmpc_app.config import presets
from clmpc_app.core.params import GROUPS, SPEC_BY_KEY, SPECS, Params
from clmpc_app.core.records import MODE_ADAPTIVE, MODE_MPC, Event, StepRecord
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.app import exposure_warning
from clmpc_app.dashboard.controls import ON_RESET, format_list, parse_list, uses_slider
from clmpc_app.dashboard.scene import MESH_FILE, load_obj, roll_wxyz, static_path
from clmpc_app.dashboard.status_view import info_text, speed_label, status_text
from clmpc_app.runner import SPEED_FASTEST, Runner, Snapshot

ROOT = Path(__file__).resolve().parents[2]
STATUS_RE = re.compile(r"^t = \d+\.\d{2} s · (adaptive|MPC)$")






@pytest.fixture(scope="module")
def dash(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Dashboard]:
    with pytest.MonkeyPatch.context() as mp:    # restores the session's folder afterwards
        mp.setenv("CLMPC_PRESET_DIR", str(tmp_path_factory.mktemp("presets")))
        runner = Runner(presets.load("paper")).start()
        d = Dashboard(runner, port=free_port())
        yield d
        runner.stop()
        d.stop()


@pytest.fixture
def fresh(dash: Dashboard) -> Dashboard:
    """The shared dashboard, paused at t = 0 with the paper's values."""
    dash.session.load_preset("paper")
    dash.runner.pause()
    assert dash.runner.wait_applied()
    # the UI thread has started the new run's panel (it clears the events list then), so an
    # event the test shows now is not cleared after it under a busy machine
    assert wait_for(lambda: dash._new_run is None, 10.0)
    dash.controls.sync(dash.runner.params)
    return dash


def record(t: float, mode: int = MODE_ADAPTIVE, **kw: float) -> StepRecord:
    values = dict(phi=1.0, p=2.0, phi_meas=1.0, p_meas=2.0, phi_rm=0.5, p_rm=1.0, r=30.0,
                  delta=10.0, delta_cmd=12.0, nu_ad=0.0, W=np.zeros(6), W_true=np.ones(6),
                  mode=mode, rank=6, sigma_min=0.2, residual=0.02, qp_us=0.0,
                  delta_min=-600.0, delta_max=600.0, p_max=80.0, stack_points=6)
    values.update(kw)
    return StepRecord(step=int(round(t / 0.01)), t=t, **values)  # type: ignore[arg-type]


# ---------------------------------------------------------------- controls from the spec
def test_every_spec_but_text_has_a_control(dash: Dashboard) -> None:
    expected = {s.key for s in SPECS if s.kind != "text"}
    assert set(dash.controls.controls) == expected


def test_labels_hints_and_widgets_follow_the_spec(dash: Dashboard) -> None:
    params = dash.runner.params
    for key, control in dash.controls.controls.items():
        spec = SPEC_BY_KEY[key]
        for handle in control.handles:
            assert handle.label.startswith(spec.symbol)
            assert handle.label.endswith(ON_RESET) is (not spec.live)
            assert handle.hint == spec.help
        (first,) = control.handles[:1]
        if spec.kind in ("float", "int"):
            if uses_slider(spec):
                assert isinstance(first, viser.GuiSliderHandle), key
                assert first.min == spec.lo and first.max == spec.hi
            else:       # a number box, read strictly on the server (issue 22, item 3)
                assert isinstance(first, viser.GuiTextHandle), key
                assert control.value() == params[key]
        elif spec.kind == "bool":
            assert isinstance(first, viser.GuiCheckboxHandle)
        elif spec.kind == "choice":
            assert isinstance(first, viser.GuiDropdownHandle)
            assert tuple(first.options) == spec.choices
        elif spec.kind == "vector":
            if spec.length == 2:
                assert isinstance(first, viser.GuiTextHandle)
                assert control.value() == params[key]
            else:
                assert len(control.handles) == spec.length
        else:
            assert isinstance(first, viser.GuiTextHandle)
    labels = {SPEC_BY_KEY[k].symbol: c.handles[0].label for k, c in dash.controls.controls.items()}
    assert labels["ε_tol"] == "ε_tol [rad/s²]"
    assert labels["N_p"] == "N_p (on Reset)"
    assert labels["K"] == "K [1/s², 1/s]"


def test_folders_follow_the_groups(dash: Dashboard) -> None:
    folders = dash.controls.folders
    assert list(folders) == [g for g in GROUPS if any(
        s.group == g and s.kind != "text" for s in SPECS)]
    assert all(f.label == g for g, f in folders.items())
    # where a browser puts each control: the folder its create message names
    with bench_module("bench_load").WireClient(dash.url) as client:
        folder_of = {client.props[u]["label"]: u for u, kind in client.types.items()
                     if kind == "GuiFolderMessage"}
        for key, control in dash.controls.controls.items():
            label = control.handles[0].label
            (uuid,) = [u for u, p in client.props.items()
                       if p.get("label") == label and client.types[u] != "GuiFolderMessage"]
            assert client.containers[uuid] == folder_of[SPEC_BY_KEY[key].group], key


def test_widget_value_reaches_the_simulation_at_the_next_step(fresh: Dashboard) -> None:
    runner, control = fresh.runner, fresh.controls.controls["adaptive.gamma_w"]
    control.handles[0].value = 3.5
    result = fresh.controls.submit("adaptive.gamma_w")
    assert result is not None and result.live == ("adaptive.gamma_w",)
    runner.step()
    assert runner.wait_applied()
    assert runner.sim_params["adaptive.gamma_w"] == 3.5


def test_vector_widgets_reach_the_simulation(fresh: Dashboard) -> None:
    runner, controls = fresh.runner, fresh.controls.controls
    controls["adaptive.K"].handles[0].value = (5.0, 2.5)
    fresh.controls.submit("adaptive.K")
    controls["plant.W"].handles[2].value = 3.0
    fresh.controls.submit("plant.W")
    runner.step()
    assert runner.wait_applied()
    assert runner.sim_params["adaptive.K"] == (5.0, 2.5)
    assert runner.sim_params["plant.W"][2] == 3.0


def test_invalid_widget_value_is_refused_visibly_and_put_back(fresh: Dashboard) -> None:
    control = fresh.controls.controls["switch.eps_tol"]
    control.handles[0].value = 0.9
    assert fresh.controls.submit("switch.eps_tol") is None
    assert control.value() == pytest.approx(0.03)
    assert fresh.runner.params["switch.eps_tol"] == 0.03
    message = fresh.panel.messages.line.content
    assert "refused" in message and "eps_back" in message


def test_bad_toml_in_a_list_widget_is_refused(fresh: Dashboard) -> None:
    control = fresh.controls.controls["command.segments"]
    control.handles[0].value = "[[5, 10, 30"
    assert fresh.controls.submit("command.segments") is None
    assert "cannot read" in fresh.panel.messages.line.content
    assert parse_list(control.spec, control.handles[0].value) == [list(s) for s in
                                                                  fresh.runner.params[
                                                                      "command.segments"]]


def test_rebuild_only_widget_waits_for_reset_and_says_so(fresh: Dashboard) -> None:
    runner = fresh.runner
    fresh.controls.controls["mpc.horizon"].handles[0].value = 25
    result = fresh.controls.submit("mpc.horizon")
    assert result is not None and result.on_reset == ("mpc.horizon",)
    assert "applied on Reset" in fresh.panel.messages.line.content
    runner.step()
    assert runner.wait_applied() and runner.sim_params["mpc.horizon"] == 30
    assert "on Reset: mpc.horizon" in info_text(runner.snapshot())
    runner.reset()
    assert runner.wait_applied() and runner.sim_params["mpc.horizon"] == 25


def test_list_widgets_round_trip() -> None:
    for key in ("command.segments", "plant.changes"):
        spec = SPEC_BY_KEY[key]
        value = spec.default if key == "command.segments" else ((40.0, (1.0,) * 6),)
        from clmpc_app.core.params import coerce

        assert coerce(key, parse_list(spec, format_list(spec, value))) == value


def test_preset_load_and_plant_change_update_the_widgets(fresh: Dashboard) -> None:
    runner, controls = fresh.runner, fresh.controls.controls
    runner.set_param("adaptive.gamma_w", 2.0, source="test")
    assert controls["adaptive.gamma_w"].value() == 2.0
    fresh.session.load_preset("paper")
    assert controls["adaptive.gamma_w"].value() == 6.0
    assert fresh.panel.plant_change.perturb_plant()
    assert controls["plant.W"].value() == pytest.approx(-0.8)
    assert fresh.panel.plant_change.restore_plant()
    assert controls["plant.W"].value() == pytest.approx(0.8)


def test_save_preset_validates_the_name(fresh: Dashboard) -> None:
    panel = fresh.panel
    assert panel.presets.save_preset("paper") is None
    assert "built-in" in panel.messages.line.content
    for bad in ("../evil", "ok\n", "/tmp/x", ""):
        assert panel.presets.save_preset(bad) is None
        assert "not allowed" in panel.messages.line.content
    assert not list(presets.user_dir().glob("*"))
    assert panel.presets.save_preset("my-tuning") == presets.user_dir() / "my-tuning.toml"
    assert "my-tuning" in panel.presets.preset.options and panel.presets.preset.value == "my-tuning"
    assert (presets.user_dir() / "my-tuning.toml").is_file()
    assert panel.presets.load_preset("my-tuning")
    assert fresh.runner.params["name"] == "my-tuning"


# ---------------------------------------------------------------- status, events, plots
def test_status_line_format() -> None:
    snap = Snapshot(27.7412, 2774, MODE_MPC, True, 1.0, 1.0, 0, False, False, None, (), 0,
                    6001, 0.01, "paper")
    assert status_text(snap) == "t = 27.74 s · MPC"
    assert STATUS_RE.match(status_text(snap))
    assert speed_label(0.25) == "0.25×" and speed_label(1.0) == "1×"
    assert speed_label(SPEED_FASTEST) == "max"


def test_panel_update_shows_time_mode_and_play_state(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    runner.step(7)
    assert runner.wait_applied()
    panel.update(runner.snapshot())
    assert panel.status_view.status.content == "t = 0.07 s · adaptive"
    assert panel.transport.play.label == "Play" and "adaptive" in panel.status_view.mode.content
    snap = runner.snapshot()
    panel.update(Snapshot(30.0, 3000, MODE_MPC, True, 1.0, 1.0, 0, False, False, None, (),
                          snap.generation, 6001, 0.01, "paper"))
    assert panel.status_view.status.content == "t = 30.00 s · MPC"
    assert panel.transport.play.label == "Pause" and "MPC" in panel.status_view.mode.content
    panel.update(runner.snapshot())


def test_switch_events_are_logged(fresh: Dashboard) -> None:
    log = fresh.panel.event_log
    log.on_event(Event(26.92, 2692, "switch_to_mpc", "switch to MPC: residual ok"))
    log.on_event(Event(33.20, 3320, "switch_back", "switch back to adaptive", "WARN"))
    content = log.events.content
    assert content.index("switch back to adaptive") < content.index("switch to MPC")


# ---------------------------------------------------------------- scene
def test_mesh_is_a_delta_wing_fighter_with_parts() -> None:
    parts = load_obj(static_path(MESH_FILE))
    assert {"fuselage", "wings", "fin", "canopy", "navlight_left", "navlight_right"} <= set(parts)
    for v, f in parts.values():
        assert v.shape[1] == 3 and f.shape[1] == 3 and f.max() < len(v)
    wings = parts["wings"][0]
    assert wings[:, 1].max() > 0.8 and wings[:, 1].min() < -0.8  # a wide delta


def test_positive_roll_lowers_the_right_wing() -> None:
    w, x, _, _ = roll_wxyz(30.0)
    angle = 2 * math.atan2(x, w)
    right_wing = np.array([0.0, -1.0, 0.0])
    rot = np.array([[1, 0, 0], [0, math.cos(angle), -math.sin(angle)],
                    [0, math.sin(angle), math.cos(angle)]])
    assert (rot @ right_wing)[2] == pytest.approx(-0.5)


def test_scene_sends_only_moved_angles(fresh: Dashboard) -> None:
    scene = fresh.scene
    scene.update(10.0, 5.0, 30.0)
    wxyz = tuple(scene.aircraft.wxyz)
    scene.update(10.01, 5.0, 30.0)
    assert tuple(scene.aircraft.wxyz) == wxyz
    scene.update(12.0, 5.0, 30.0)
    assert tuple(scene.aircraft.wxyz) == pytest.approx(roll_wxyz(12.0))
    assert scene.label.text == "r = 30°"


# ---------------------------------------------------------------- recording wiring
class FakeRecorder:
    """A :class:`~clmpc_app.dashboard.recorder_link.RunRecorder` that keeps what it gets."""

    instances: ClassVar[list[FakeRecorder]] = []

    def __init__(self, path: Path, params: Params) -> None:
        self.path: Path | None = path
        self.files = [path]
        self.params = params
        self.records: list[StepRecord] = []
        self.events: list[Event] = []
        self.runs = 0
        self.closed = False
        self.failure: str | None = None
        FakeRecorder.instances.append(self)

    def log(self, rec: StepRecord) -> None:
        self.records.append(rec)

    def log_event(self, event: Event) -> None:
        self.events.append(event)

    def new_run(self, params: Mapping[str, Any]) -> None:
        self.runs += 1

    def set_params(self, params: Mapping[str, Any]) -> None:
        self.params = params  # type: ignore[assignment]

    def flush(self) -> None:
        pass

    def close(self, reason: str | None = None) -> None:
        self.closed = True


def test_record_toggle_feeds_and_closes_a_recorder(fresh: Dashboard, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    runner, panel = fresh.runner, fresh.panel
    monkeypatch.setattr(panel.recording, "recorder_factory", FakeRecorder)
    monkeypatch.setattr(panel.recording, "record_dir", tmp_path)
    assert panel.recording.start_recording(tmp_path / "s.rrd")
    rec = FakeRecorder.instances[-1]
    runner.step(3)
    assert runner.wait_applied()
    runner.reset()
    runner.step(2)
    assert runner.wait_applied()
    runner.set_param("switch.eps_tol", 0.04)
    panel.recording.stop_recording()
    assert rec.closed and len(rec.records) == 5 and rec.runs == 1
    assert rec.params["switch.eps_tol"] == 0.04
    runner.step()
    assert runner.wait_applied() and len(rec.records) == 5
    assert not panel.recording.start_recording(tmp_path / "s.txt")
    assert "cannot record" in panel.messages.line.content and panel.recording.record.value is False
    assert not panel.recording.start_recording(tmp_path.parent / "s.rrd")
    assert "recordings are written to" in panel.messages.line.content


# ---------------------------------------------------------------- server lifecycle
def test_exposure_warning_only_for_non_loopback_hosts() -> None:
    assert exposure_warning("127.0.0.1") is None and exposure_warning("localhost") is None
    assert "0.0.0.0" in (exposure_warning("0.0.0.0") or "")


def test_dashboard_stops_cleanly_and_frees_its_port() -> None:
    port = free_port()
    runner = Runner(presets.load("paper"), playing=True).start()
    d = Dashboard(runner, port=port)
    assert d.port == port
    with urllib.request.urlopen(d.url, timeout=10) as resp:
        assert resp.status == 200
    assert not port_is_free(port)
    runner.stop()
    d.stop()
    assert port_is_free(port)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_clmpc_serve_stops_on_signal_and_frees_its_port(sig: signal.Signals) -> None:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "clmpc_app", "serve", "--port", str(port), "--paused"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        line = ""
        while time.monotonic() < deadline and "clmpc dashboard:" not in line:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
        assert f"http://127.0.0.1:{port}/" in line and "paused" in line
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as resp:
            assert resp.status == 200
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0, out
        assert "stopped" in out and "Traceback" not in out
        assert port_is_free(port)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_record_toggle_with_the_rerun_recorder(fresh: Dashboard, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    recording = pytest.importorskip("clmpc_app.outputs.recording")
    runner, panel = fresh.runner, fresh.panel
    monkeypatch.setattr(panel.recording, "record_dir", tmp_path)
    path = tmp_path / "session.rrd"
    assert panel.recording.start_recording(path)
    runner.step(50)
    assert runner.wait_applied()
    runner.reset()
    runner.step(20)
    assert runner.wait_applied()
    # the UI says plainly where the new run goes (the UI thread follows at 10 Hz)
    deadline = time.monotonic() + 5.0
    while not panel.recording.record_file.value.endswith("session-run2.rrd") and \
            time.monotonic() < deadline:
        time.sleep(0.02)
    assert panel.recording.record_file.value == str(tmp_path / "session-run2.rrd")
    assert "new run: recording to session-run2.rrd" in panel.messages.line.content
    panel.recording.stop_recording()
    assert "session.rrd and 1 run files up to session-run2.rrd" in panel.messages.line.content
    assert panel.recording.record_file.value == str(path)
    assert runner.error is None
    files = sorted(tmp_path.glob("session*.rrd"))
    assert [f.name for f in files] == ["session-run2.rrd", "session.rrd"]
    assert "/roll/angle" in recording.load_recording(path).entities
    assert panel.recording.start_recording(path)
    assert panel.recording.record_file.value.endswith("session-2.rrd")  # never overwritten
    panel.recording.stop_recording()
    assert (tmp_path / "session-2.rrd").is_file()
    assert panel.recording.start_recording(panel.recording.record_file.value)
    assert panel.recording.record_file.value.endswith("session-3.rrd")
    panel.recording.stop_recording()
