"""What a reviewer sees in a recording (issue 23): the default blueprint read back view by
view, the aircraft in 3D (mesh once, one roll per sample), the state lanes (one state change
per switch), the run summary, the compared runs' ghosts.

Real rerun, no mocks: files written by ``clmpc run --record`` (in process) or the recorder,
read back with rerun's reader (:func:`clmpc_app.outputs.recording.load_recording`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from clmpc_app.analysis import metrics
from clmpc_app.analysis.aircraft import roll_quaternions, roll_wxyz
from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation, run
from clmpc_app.core.records import COLUMNS
from clmpc_app.outputs.recording import Recorder, load_blueprint_views, load_recording
from clmpc_app.outputs.recording.layout import SERIES, TABS, blueprint
from clmpc_app.outputs.recording.scene import AIRCRAFT, COMMAND, DIAL, GHOST


@pytest.fixture(scope="module")
def plant_change(tmp_path_factory: pytest.TempPathFactory):
    """The plant_change preset (switch, plant change, switch back, switch again) recorded
    with --record, --metrics and --export."""
    out = tmp_path_factory.mktemp("review")
    rrd, js, npz = out / "pc.rrd", out / "pc.json", out / "pc.npz"
    assert main(["run", "plant_change", "--record", str(rrd), "--metrics", str(js),
                 "--export", str(npz), "--quiet"]) == 0
    with np.load(npz) as data:
        export = {k: data[k] for k in COLUMNS}
    return rrd, load_recording(rrd), json.loads(js.read_text()), export


def _by_kind(views, kind):
    return [v for v in views if v.kind == kind]


def test_blueprint_has_each_view_with_its_entities(plant_change) -> None:
    views = load_blueprint_views(plant_change[0])
    by_origin = {(v.kind, v.origin): v for v in views if v.origin != "/"}
    # the top row: what the run was and how it did, the aircraft, the lanes, the events
    assert by_origin[("TextDocument", "/summary")].name == "Run summary"
    assert ("3D", "/scene") in by_origin
    assert ("StateTimeline", "/state") in by_origin
    assert ("TextLog", "/events") in by_origin
    assert ("TextDocument", "/params") in by_origin
    assert ("TextDocument", "/plant") in by_origin     # beside it, the plant in words
    assert ("2D", "/mpc/prediction") in by_origin and ("2D", "/learning/stack") in by_origin
    for v in by_origin.values():
        assert v.contents == ("$origin/**",), v
    plots = {v.contents: v.name for v in _by_kind(views, "TimeSeries")}
    # σ_min(Z) has a view (and so an axis) of its own, not the rank's
    assert ("/learning/sigma_min",) in plots
    assert ("/learning/rank", "/learning/stack_points") in plots
    assert ("/weights/W", "/weights/W_true") in plots
    assert ("/roll/angle",) in plots and ("/roll/rate", "/roll/rate_limits") in plots
    assert ("/switch/residual", "/switch/thresholds") in plots
    plotted = {path for contents in plots for path in contents}
    # every per-sample series is plotted, except the 0/1 mode (a state lane shows it) and the
    # measured state (φ and p in one entity: no one axis fits; it is in the data)
    assert plotted == {s.path for s in SERIES} - {"/mode", "/roll/measured"}
    assert len(views) == 18


def test_blueprint_styling_legends_and_tabs() -> None:
    from clmpc_app.outputs.recording.layout import W_TRUE_ALPHA, static_styling

    styling = dict(static_styling())
    w, w_true = styling["/weights/W"], styling["/weights/W_true"]
    # W* is a wide translucent band behind the thin W of the same hue
    width = w.as_component_batches()
    assert W_TRUE_ALPHA < 255
    w_widths = [c for c in width if c.component_descriptor().component == "SeriesLines:widths"]
    t_widths = [c for c in w_true.as_component_batches()
                if c.component_descriptor().component == "SeriesLines:widths"]
    assert min(t_widths[0].as_arrow_array().to_pylist()) > \
        3 * max(w_widths[0].as_arrow_array().to_pylist())
    bp = blueprint()
    tabs = bp.root_container.contents[1]
    assert [c.name for c in tabs.contents] == list(TABS)


def test_aircraft_mesh_once_and_one_roll_per_sample(plant_change) -> None:
    _, rec, _, export = plant_change
    n = len(export["t"])
    for entity in (AIRCRAFT, GHOST):
        static = rec.static[entity]
        assert static["Asset3D:media_type"] == ["model/obj"]
        assert len(static["Asset3D:blob"][0]) > 1000
        assert rec.static_rows[entity]["Asset3D:blob"] == 1, "the mesh is logged once"
    assert rec.static_rows[DIAL]["LineStrips3D:strips"] == 1
    for entity, column in ((AIRCRAFT, "phi"), (GHOST, "phi_rm"), (COMMAND, "r")):
        steps, quats = rec.transforms(entity)
        np.testing.assert_array_equal(steps, np.arange(n))
        np.testing.assert_allclose(quats, roll_quaternions(export[column]), atol=1e-7)
    # the dashboard's pose, reordered: (w, x, y, z) -> (x, y, z, w)
    w, x, y, z = roll_wxyz(float(export["phi"][2500]))
    np.testing.assert_allclose(rec.transforms(AIRCRAFT)[1][2500], [x, y, z, w], atol=1e-7)


def test_one_state_change_per_switch(plant_change) -> None:
    _, rec, m, export = plant_change
    assert m["switch_times"] and m["switch_back_times"], "the preset switches back"
    mode = rec.states("/state/mode")
    expected = sorted([(0.0, "adaptive")] + [(t, "MPC") for t in m["switch_times"]]
                      + [(t, "adaptive") for t in m["switch_back_times"]])
    assert [(round(s.t, 6), s.state) for s in mode] == [(round(t, 6), s) for t, s in expected]
    # the step lane agrees with the contract's /mode series, which stays
    changes = np.flatnonzero(np.diff(export["mode"])) + 1
    assert [s.step for s in mode[1:]] == changes.tolist()
    rank = rec.states("/state/rank")
    assert rank[0].state == "rank 0 of 6"
    full = [s for s in rank if s.state == "full rank"]
    assert full and full[0].t == pytest.approx(m["t_full_rank"])
    plant = rec.states("/state/plant")
    assert [s.state for s in plant] == ["plant 1", "plant 2 (W* changed)"]
    assert plant[1].t == pytest.approx(44.0)
    assert "StateConfiguration:values" in rec.static["/state/mode"]
    np.testing.assert_array_equal(rec.scalars("/mode").values[:, 0], export["mode"])


def test_summary_shows_the_metrics_and_parameters(plant_change) -> None:
    _, rec, m, _ = plant_change
    text = rec.static["/summary"]["TextDocument:text"][0]
    assert rec.static["/summary"]["TextDocument:media_type"] == ["text/markdown"]
    assert text.startswith("# plant_change · clmpc · run 1")
    assert "**complete**" in text
    assert f"switches to MPC at {', '.join(f'{t:.2f} s' for t in m['switch_times'])}" in text
    assert f"| RMS(φ − r) | {m['rms_cmd']:.3f} deg |" in text
    assert f"| ‖W − W*‖ at the end | {m['w_err_final']:.3f} |" in text
    assert f"QP {m['qp_solves']} solves" in text
    assert "p_max (deg/s) 80" in text and "plant changes 1" in text
    assert "being recorded" not in text, "the placeholder is replaced at close"


def test_recorder_streams_the_same_metrics_into_its_summary(tmp_path: Path) -> None:
    """Without ``set_metrics`` (the dashboard's recordings) the summary's metrics are
    streamed from the recorded samples: they equal metrics.compute of the run."""
    params = presets.load("paper").replace({"sim.duration": 30.0})
    with Recorder.to_file(tmp_path / "s.rrd", params) as rec:
        result = run(params, on_record=rec.log)
    m = metrics.compute(result)
    text = load_recording(tmp_path / "s.rrd").static["/summary"]["TextDocument:text"][0]
    assert f"| RMS after it | {m['rms_cmd_post']:.3f} deg |" in text
    assert f"| full rank at | {m['t_full_rank']:.2f} s |" in text
    assert f"QP {m['qp_solves']} solves, {m['qp_failures']} failures" in text
    assert f"switches to MPC at {m['switch_times'][0]:.2f} s" in text


def test_file_started_mid_run_opens_with_the_lanes(tmp_path: Path) -> None:
    params = presets.load("paper").replace({"sim.duration": 9.0})
    sim = Simulation(params)
    rec = Recorder(params)
    for _ in range(700):                        # past full rank (6.73 s)
        rec.log(sim.step())
    rec.start_file(tmp_path / "mid.rrd")
    for _ in range(20):
        rec.log(sim.step())
    rec.close("test")
    loaded = load_recording(tmp_path / "mid.rrd")
    assert [(s.step, s.state) for s in loaded.states("/state/mode")] == [(700, "adaptive")]
    assert loaded.states("/state/rank")[0].state == "full rank"
    assert loaded.transforms(AIRCRAFT)[0][0] == 700
    assert "**interrupted**" in loaded.static["/summary"]["TextDocument:text"][0]


def test_compared_runs_get_their_ghosts(tmp_path: Path) -> None:
    rrd = tmp_path / "cmp.rrd"
    assert main(["run", "paper", "--compare", "clmrac,mrac", "--duration", "2", "--record",
                 str(rrd), "--quiet"]) == 0
    rec = load_recording(rrd)
    for ctrl in ("clmrac", "mrac"):
        ghost = f"/scene/compare/{ctrl}"
        assert rec.static_rows[ghost]["Asset3D:blob"] == 1
        steps, quats = rec.transforms(ghost)
        np.testing.assert_array_equal(steps, np.arange(201))
        phi = rec.scalars(f"/compare/{ctrl}/roll/angle").column("phi")
        np.testing.assert_allclose(quats, roll_quaternions(phi), atol=1e-7)
        assert [s.state for s in rec.states(f"/state/compare/{ctrl}/mode")] == ["adaptive"]
    assert len(rec.transforms(AIRCRAFT)[0]) == 201
    text = rec.static["/summary"]["TextDocument:text"][0]
    assert "Compared on the same plant" in text and "clmrac" in text
