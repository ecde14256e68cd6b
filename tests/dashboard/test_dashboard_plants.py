"""The dashboard on a plant other than the paper's: controls, charts, inspector and 3D legend
take the plant's length, names and units, and follow a preset load to another plant; and
``clmpc serve wing_rock_tarn_hsu`` serves a real viser page."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from helpers import free_port, wait_for

from clmpc_app.config import presets
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.app import SCENE_LEGEND
from clmpc_app.runner import Runner

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def tarn(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Dashboard]:
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CLMPC_PRESET_DIR", str(tmp_path_factory.mktemp("presets")))
        runner = Runner(presets.load(str(ROOT / "presets" / "wing_rock_tarn_hsu.toml"))).start()
        d = Dashboard(runner, port=free_port())
        yield d
        runner.stop()
        d.stop()


def series_labels(chart) -> list[str]:
    return [s.get("label") for s in chart.spec[2]]


def test_the_dashboard_takes_the_plants_length_names_and_units(tarn: Dashboard) -> None:
    w = tarn.controls.controls["plant.W"]
    assert len(w.handles) == 5
    assert [h.label for h in w.handles][2] == "W*₂ · φ²φ′"
    assert len(tarn.controls.controls["adaptive.w0"].handles) == 5
    weights, learning = tarn.charts.slow
    labels = series_labels(weights)
    assert "W₃ · φφ′²" in labels and sum(1 for x in labels if x and x.startswith("W*")) == 5
    assert learning.spec[3]["rank"]["range"] == (0.0, 5.5)
    angle, rate, _ = tarn.charts.fast
    assert angle.spec[0] == "Roll angle" and rate.spec[0] == "Roll rate dφ/dτ"
    assert rate.spec[4][1]["label"] == "deg/τ"
    assert "φ′" in series_labels(rate)
    assert tarn.scene_legend.content == SCENE_LEGEND      # the same aircraft and words


def test_a_run_on_the_plant_draws_and_the_inspector_counts_to_m(tarn: Dashboard) -> None:
    runner = tarn.runner
    runner.pause()
    runner.step(1200)                                    # 12 τ: past full rank (about 9 τ)
    assert runner.wait_applied(30.0)
    assert wait_for(lambda: tarn.history.latest is not None and tarn.history.latest.t > 11.0,
                    30.0)
    assert runner.error is None
    assert tarn.history.m == 5
    view = tarn.history.view(points=50)
    assert view.shape[1] == tarn.history.width
    assert wait_for(lambda: tarn.charts.update() or len(tarn.charts.slow[0].handle.data[0]) > 1,
                    10.0)
    assert wait_for(lambda: len(tarn.charts.slow[0].handle.data[0]) > 1, 10.0)
    data = tarn.charts.slow[0].handle.data
    assert len(data) == 1 + 10 + 1 + 2                   # t, W, W*, mpc band, two marks
    np.testing.assert_allclose(data[6][-1], runner.params["plant.W"][0])   # W*₀ dotted
    assert wait_for(lambda: "rank 5/5" in tarn.inspector._status(), 10.0)


def test_a_preset_load_to_the_paper_rebuilds_for_six_weights(tarn: Dashboard) -> None:
    tarn.session.load_params(presets.load("paper"), "paper loaded")
    assert tarn.runner.wait_applied(30.0)
    assert wait_for(lambda: tarn._new_run is None, 10.0)
    assert wait_for(lambda: len(tarn.controls.controls["plant.W"].handles) == 6, 10.0)
    assert tarn.controls.controls["plant.W"].handles[5].label == "W*₅ · φ³"
    # the UI thread rebuilds the charts after it has taken the new run
    assert wait_for(lambda: len([x for x in series_labels(tarn.charts.slow[0])
                                 if x and x.startswith("W*")]) == 6, 10.0)
    assert wait_for(lambda: tarn.charts.fast[1].spec[0] == "Roll rate", 10.0)
    tarn.runner.step(100)
    assert tarn.runner.wait_applied(30.0) and tarn.runner.error is None
    tarn.session.load_params(presets.load(str(ROOT / "presets" / "wing_rock_tarn_hsu.toml")),
                             "back")
    assert tarn.runner.wait_applied(30.0)
    assert wait_for(lambda: len(tarn.controls.controls["plant.W"].handles) == 5, 10.0)


@pytest.mark.slow
def test_clmpc_serve_wing_rock_tarn_hsu() -> None:
    """A real ``clmpc serve`` of the preset by name: the page is served, the run is on the
    plant, and SIGINT stops it cleanly."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "clmpc_app", "serve", "wing_rock_tarn_hsu", "--port", str(port),
         "--paused"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        seen = []
        while time.monotonic() < deadline and not any("clmpc dashboard:" in x for x in seen):
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
            seen.append(line)
        assert any(f"http://127.0.0.1:{port}/" in x for x in seen), "".join(seen)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as resp:
            assert resp.status == 200
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
        assert proc.returncode == 0, "".join(seen) + out
        assert "Traceback" not in "".join(seen) + out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_plugins_names_reach_the_3d_legend_as_text() -> None:
    """A plant's title and state names come from a plugin file: never markup on the page."""
    from clmpc_app.core.plant_model import Model3D, PlantModel, StateInfo
    from clmpc_app.dashboard.app import scene_legend

    class Crafted(PlantModel):
        states = (StateInfo("phi", "<i>θ</i>", "[angle](javascript:alert(1))", "deg", "rad"),
                  StateInfo("p", "ω", "rate", "deg/s", "rad/s"))
        model3d = Model3D(mesh="pendulum.obj", title="<img src=x onerror=alert(1)>")

    text = scene_legend(Crafted())
    assert not re.search(r"(?<!\\)[<\[\]]", text), text   # every <, [ and ] escaped
    assert "grey \\<img src\\=x onerror\\=alert\\(1\\)\\>" in text
    assert "\\<i\\>θ\\<\\/i\\>_rm" in text
