"""The history-stack inspector in rerun recordings: ``/learning/stack``, ``/learning/rate``.

Real rerun: each recording is written by the recorder and read back with rerun's own reader.
The expected values are computed here, independently, from the simulation's own history
stack (``Simulation.stack.z``) and weights, with numpy.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from clmpc_app.analysis.inspector import RateTracker
from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.records import MODE_MPC, StepRecord
from clmpc_app.outputs.recording import Recorder, load_blueprint_views, load_recording

STACK, REPLACED, BOUNDS = "/learning/stack", "/learning/stack/replaced", "/learning/stack/bounds"
PREDICTED, OBSERVED = "/learning/rate/predicted", "/learning/rate/observed"
WINDOW = 100          # 1 s at dt = 0.01 s
F32 = dict(rtol=2e-7, atol=1e-5)   # rerun stores 2D positions as float32


@dataclass
class Run:
    """A recorded run and what the test saw of the simulation at every sample."""

    path: Path
    params: object
    records: list[StepRecord]
    stacks: dict[int, tuple[np.ndarray, int, bool]]   # step -> (z[:, :count], newest, replaced)


def _record(path: Path, params, **recorder_kw) -> Run:
    sim = Simulation(params)
    records, stacks = [], {}
    with Recorder.to_file(path, params, **recorder_kw) as rec:
        version = None
        while not sim.done:
            r = sim.step()
            rec.log(r)
            records.append(r)
            if sim.stack.version != version:
                version = sim.stack.version
                n = sim.stack.count
                stacks[r.step] = (sim.stack.z[:, :n].copy(), sim.stack.newest,
                                  bool(sim.stack.replaced))
    return Run(path, params, records, stacks)


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """The paper run with Γ of the MPC phase set apart from Γ_Wb (3 against 6), so that the
    predicted rate shows which Γ it used."""
    params = presets.load("paper").replace({"mpc.gamma": 3.0})
    assert params["adaptive.gamma_wb"] == 6.0
    return _record(tmp_path_factory.mktemp("learning") / "paper.rrd", params)


@pytest.fixture(scope="module")
def loaded(paper: Run):
    return load_recording(paper.path)


def test_stack_frames_are_logged_exactly_when_the_stack_changed(paper, loaded) -> None:
    frames = loaded.stack_frames()
    changed = [r.step for r in paper.records if r.stack is not None]
    assert len(changed) > 50
    assert [f.step for f in frames] == changed == sorted(paper.stacks)
    assert {"step", "sim_time"} <= loaded.timelines[STACK]


def test_stored_points_equal_the_simulations_stack(paper, loaded) -> None:
    frames = loaded.stack_frames()
    for frame in frames:
        z, newest, replaced = paper.stacks[frame.step]
        np.testing.assert_allclose(frame.phi, np.rad2deg(z[1]), **F32)
        np.testing.assert_allclose(frame.p, np.rad2deg(z[2]), **F32)
        assert frame.newest == (newest if z.shape[1] else -1)
        assert frame.replaced == (replaced and z.shape[1] > 0)
    last, sim_z = frames[-1], paper.stacks[max(paper.stacks)][0]
    assert len(last.phi) == sim_z.shape[1] == paper.params["adaptive.stack_size"]
    np.testing.assert_allclose(np.c_[last.phi, last.p], np.rad2deg(sim_z[1:3].T), **F32)
    assert any(f.replaced for f in frames) and any(f.newest >= 0 and not f.replaced
                                                   for f in frames)


def test_the_last_replaced_point_is_the_one_the_replacement_removed(paper, loaded) -> None:
    removed = {f.step: f for f in loaded.stack_frames(REPLACED) if len(f.phi)}
    steps = sorted(paper.stacks)
    expected = {}
    for before, step in itertools.pairwise(steps):
        z, newest, replaced = paper.stacks[step]
        old = paper.stacks[before][0]
        if replaced and z.shape[1] and old.shape[1] == z.shape[1]:
            expected[step] = np.rad2deg(old[1:3, newest])
    assert len(expected) > 50 and set(removed) == set(expected)
    for step, point in expected.items():
        np.testing.assert_allclose([removed[step].phi[0], removed[step].p[0]], point, **F32)
        assert not np.allclose(point, np.rad2deg(paper.stacks[step][0][1:3, paper.stacks[step][1]]))


def test_predicted_rate_is_gamma_lambda_min_over_p(paper, loaded) -> None:
    """Γ λ_min(Σ_j φ(x_j) φ(x_j)ᵀ)/p from the stored regressors, with Γ_Wb in adaptive mode
    and the MPC's Γ in MPC mode; 0 below full rank."""
    predicted = loaded.scalars(PREDICTED)
    assert predicted.names == ("predicted",)
    np.testing.assert_array_equal(predicted.step, np.arange(len(paper.records)))
    steps = sorted(paper.stacks)
    modes_seen = set()
    for k in range(0, len(paper.records), 97):
        z = paper.stacks[max(s for s in steps if s <= k)][0]
        mode = paper.records[k].mode
        if z.shape[1] and np.linalg.matrix_rank(z) == 6:
            gamma = paper.params["mpc.gamma"] if mode == MODE_MPC else \
                paper.params["adaptive.gamma_wb"]
            want = gamma * np.linalg.eigvalsh(z @ z.T)[0] / z.shape[1]
            modes_seen.add(mode)
        else:
            want = 0.0
        assert predicted.values[k, 0] == pytest.approx(want, rel=1e-9, abs=1e-15), k
    assert modes_seen == {0, MODE_MPC}


def test_observed_rate_is_the_least_squares_slope_of_ln_weight_error(paper, loaded) -> None:
    observed = loaded.scalars(OBSERVED)
    assert observed.names == ("observed",)
    t = np.array([r.t for r in paper.records])
    err = np.array([np.linalg.norm(np.subtract(r.W, r.W_true)) for r in paper.records])
    assert np.isnan(observed.values[: WINDOW - 1, 0]).all()
    for k in range(WINDOW - 1, len(t), 37):
        win = slice(k - WINDOW + 1, k + 1)
        slope = np.polyfit(t[win] - t[win][0], np.log(err[win]), 1)[0]
        assert observed.values[k, 0] == pytest.approx(-slope, rel=1e-9, abs=1e-12), k


@pytest.mark.slow
def test_a_plant_change_restarts_the_fit_and_a_purge_empties_the_stack(tmp_path: Path) -> None:
    """The flipped W*₀ of the paper's plant change: the observed rate starts a new 1 s fit at
    the change; the switch back purges the stack, so the stack frame and the last replaced
    point are empty there, and the stack fills again afterwards."""
    params = presets.load("paper")
    w = list(params["plant.W"])
    w[0] = -w[0]
    params = params.replace({"plant.changes": ((35.0, tuple(w)),), "sim.duration": 45.0})
    run = _record(tmp_path / "change.rrd", params)
    loaded = load_recording(run.path)
    change = next(r.step for r in run.records if any(e.kind == "plant_change" for e in r.events))
    purge = next(r.step for r in run.records if any(e.kind == "switch_back" for e in r.events))
    assert change < purge
    observed = loaded.scalars(OBSERVED).values[:, 0]
    assert np.isfinite(observed[change - 1])
    assert np.isnan(observed[change:change + WINDOW - 1]).all()
    t = np.array([r.t for r in run.records])
    err = np.array([np.linalg.norm(np.subtract(r.W, r.W_true)) for r in run.records])
    k = change + WINDOW - 1
    slope = np.polyfit(t[change:k + 1] - t[change], np.log(err[change:k + 1]), 1)[0]
    assert observed[k] == pytest.approx(-slope, rel=1e-9)
    frames = {f.step: f for f in loaded.stack_frames()}
    assert len(frames[purge].phi) == 0 and frames[purge].newest == -1
    replaced = {f.step: f for f in loaded.stack_frames(REPLACED)}
    assert len(replaced[purge].phi) == 0
    assert len(loaded.stack_frames()[-1].phi) >= 6


def test_bounds_follow_p_max(tmp_path: Path) -> None:
    params = presets.load("paper").replace({"sim.duration": 3.0})
    sim = Simulation(params)
    with Recorder.to_file(tmp_path / "pmax.rrd", params) as rec:
        while not sim.done:
            if sim.k == 150:
                sim.set_params({"limits.p_max": 60.0})
            rec.log(sim.step())
    loaded = load_recording(tmp_path / "pmax.rrd")
    rows = sorted(loaded.rows[BOUNDS], key=lambda r: r["step"])
    assert [r["step"] for r in rows] == [0, 150]
    for row, p_max in zip(rows, (80.0, 60.0), strict=True):
        levels = sorted(-pt[1] for strip in row["LineStrips2D:strips"] for pt in strip)
        assert levels == [-p_max] * 2 + [p_max] * 2


def test_a_file_started_mid_run_opens_with_the_current_stack(tmp_path: Path) -> None:
    params = presets.load("paper").replace({"sim.duration": 16.0})
    sim = Simulation(params)
    rec = Recorder(params)
    while sim.k < 1200:
        rec.log(sim.step())
    n = sim.stack.count
    z = sim.stack.z[:, :n].copy()
    assert n >= 6
    rec.start_file(tmp_path / "mid.rrd")
    first = sim.step()
    rec.log(first)
    rec.close()
    loaded = load_recording(tmp_path / "mid.rrd")
    frame = loaded.stack_frames()[0]
    assert frame.step == first.step
    if first.stack is None:   # else the sample's own change follows at the same step
        np.testing.assert_allclose(np.c_[frame.phi, frame.p], np.rad2deg(z[1:3].T), **F32)
    assert [r["step"] for r in loaded.rows[BOUNDS]] == [first.step]


@pytest.mark.parametrize("controller", ["mrac", "baseline"])
def test_controllers_without_a_stack_log_rates_but_no_stack(tmp_path: Path, controller) -> None:
    params = presets.load("paper").replace({"controller": controller, "sim.duration": 3.0})
    run = _record(tmp_path / f"{controller}.rrd", params)
    loaded = load_recording(run.path)
    assert not {STACK, REPLACED, BOUNDS} & loaded.entities
    assert loaded.stack_frames() == []
    np.testing.assert_array_equal(loaded.scalars(PREDICTED).values, 0.0)
    assert len(loaded.scalars(OBSERVED).step) == len(run.records)


@pytest.mark.slow
def test_compared_runs_get_the_inspector_under_compare(tmp_path: Path) -> None:
    rrd = tmp_path / "cmp.rrd"
    assert main(["run", "paper", "--duration", "25", "--compare", "clmrac,mrac",
                 "--record", str(rrd), "--quiet"]) == 0
    loaded = load_recording(rrd)
    params = presets.load("paper").replace({"sim.duration": 25.0, "controller": "clmrac"})
    sim, tracker, views, rates = Simulation(params), RateTracker(params), [], []
    while not sim.done:
        r = sim.step()
        if r.stack is not None:
            views.append((r.step, np.rad2deg(sim.stack.z[1:3, :sim.stack.count]).T))
        rates.append(tracker.push(r))
    frames = loaded.stack_frames(f"/compare/clmrac{STACK}")
    assert [f.step for f in frames] == [s for s, _ in views]
    for frame, (_, points) in zip(frames, views, strict=True):
        np.testing.assert_allclose(np.c_[frame.phi, frame.p].reshape(-1, 2), points, **F32)
    predicted = loaded.scalars(f"/compare/clmrac{PREDICTED}").values[:, 0]
    observed = loaded.scalars(f"/compare/clmrac{OBSERVED}").values[:, 0]
    np.testing.assert_allclose(predicted, [p for p, _ in rates], rtol=1e-12)
    np.testing.assert_allclose(observed, [np.nan if o is None else o for _, o in rates],
                               rtol=1e-9, atol=1e-12)
    assert loaded.stack_frames(f"/compare/mrac{STACK}") == []
    assert f"/compare/mrac{OBSERVED}" in loaded.entities
    assert loaded.stack_frames(), "the main run (clmpc) has its own stack"


def test_default_blueprint_shows_the_stack_and_the_rates(paper) -> None:
    views = load_blueprint_views(paper.path)
    assert any(v.kind == "2D" and v.origin == STACK and "$origin/**" in v.contents
               for v in views)
    rate = [v for v in views if v.kind == "TimeSeries" and PREDICTED in v.contents]
    assert len(rate) == 1 and OBSERVED in rate[0].contents
