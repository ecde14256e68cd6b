"""The history-stack inspector in the dashboard, on a real viser server (no browser).

What the view sends is read back from the uPlot and markdown handles (the messages viser
sends to every browser) and compared with the simulation's own history stack and with
Γ λ_min(Σ φφᵀ)/p computed here with numpy.
"""

from __future__ import annotations

import dataclasses
import math
import re
import threading
import tracemalloc
from collections.abc import Iterator

import numpy as np
import pytest
import viser
from helpers import free_port

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.params import Params
from clmpc_app.core.records import MODE_ADAPTIVE, MODE_MPC, StackView, StepRecord
from clmpc_app.dashboard.inspector_view import PHASE_SERIES, InspectorView, nice_ceil

COL = {name: i + 1 for i, name in enumerate(PHASE_SERIES)}   # data[0] is φ
HI, LO = len(PHASE_SERIES) + 1, len(PHASE_SERIES) + 2


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    srv = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield srv
    srv.stop()


@pytest.fixture
def make_view(server: viser.ViserServer) -> Iterator:
    views: list[InspectorView] = []

    def make(params: Params, **kw: float) -> InspectorView:
        view = InspectorView(server.gui, params, **kw)
        views.append(view)
        return view

    yield make
    for view in views:
        view.close()


def paper(**updates: object) -> Params:
    return presets.load("paper").replace(updates)


def points(view: InspectorView, name: str) -> np.ndarray:
    """The (φ, p) pairs of one phase-plane series as sent, sorted by φ then p."""
    data = view.phase.data
    y = np.asarray(data[COL[name]])
    keep = np.isfinite(y)
    pairs = np.column_stack([np.asarray(data[0])[keep], y[keep]])
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))] if len(pairs) else pairs


def stack_points(sim: Simulation) -> np.ndarray:
    n = sim.stack.count
    pairs = np.rad2deg(sim.stack.z[1:3, :n]).T
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


# ---------------------------------------------------------------------- phase plane
def test_phase_plane_holds_exactly_the_stored_points_newest_and_evicted(make_view) -> None:
    params = paper(**{"sim.duration": 30.0})
    sim, view = Simulation(params), make_view(params)
    checked = evictions = 0
    while not sim.done:
        before = sim.stack.z.copy()
        version = sim.stack.version
        view.push(sim.step())
        if sim.stack.version == version or sim.stack.count == 0:
            continue
        assert view.update()
        data = view.phase.data
        assert np.all(np.diff(data[0]) >= 0.0), "uPlot mode 1 needs ascending x"
        np.testing.assert_allclose(points(view, "stored"), stack_points(sim), rtol=1e-12)
        newest = np.rad2deg(sim.stack.z[1:3, sim.stack.newest])
        np.testing.assert_allclose(points(view, "newest"), [newest], rtol=1e-12)
        if sim.stack.replaced:
            evicted = np.rad2deg(before[1:3, sim.stack.newest])
            np.testing.assert_allclose(points(view, "evicted"), [evicted], rtol=1e-12)
            evictions += 1
        checked += 1
    assert checked > 20 and evictions > 3 and sim.stack.full_rank
    # the bounds are ±p_max at every x; the y range holds them
    data = view.phase.data
    assert np.all(data[HI] == 80.0) and np.all(data[LO] == -80.0)
    lo, hi = view.phase.scales["y"]["range"]
    assert lo == -hi and hi > 80.0


def test_trajectory_is_the_recent_decimated_state(make_view) -> None:
    params = paper(**{"sim.duration": 20.0})
    sim, view = Simulation(params), make_view(params, trajectory_s=6.0, trajectory_points=120)
    recs = []
    while not sim.done:
        recs.append(sim.step())
        view.push(recs[-1])
    view.update()
    traj = points(view, "trajectory")
    assert 100 <= len(traj) <= 122
    recent = {(r.phi, r.p) for r in recs if r.t >= 20.0 - 6.0 - 1e-9}
    assert all(tuple(pt) in recent for pt in traj)         # every dot is a recent state
    np.testing.assert_allclose(points(view, "now"), [[recs[-1].phi, recs[-1].p]])
    x = view.phase.data[0]
    assert x[0] == -x[-1] and x[-1] >= np.abs(traj[:, 0]).max()   # symmetric frame


def test_live_p_max_moves_the_bounds_and_the_range(make_view) -> None:
    params = paper(**{"sim.duration": 2.0})
    sim, view = Simulation(params), make_view(params)
    rec = sim.step()
    view.push(rec)
    view.update()
    assert view.phase.scales["y"]["range"] == (-100.0, 100.0)
    view.push(dataclasses.replace(sim.step(), p_max=150.0))
    assert view.update()
    assert np.all(view.phase.data[HI] == 150.0) and np.all(view.phase.data[LO] == -150.0)
    assert view.phase.scales["y"]["range"] == (-200.0, 200.0)


# ---------------------------------------------------------------------- rates and text
def shown_predicted(view: InspectorView) -> float:
    m = re.search(r"predicted \*\*([-0-9.e+]+)\*\* 1/s", view.text)
    assert m, view.text
    return float(m.group(1))


@pytest.mark.parametrize(("duration", "mode"), [(12.0, MODE_ADAPTIVE), (30.0, MODE_MPC)])
def test_predicted_rate_is_gamma_lambda_min_over_p(make_view, duration: float,
                                                   mode: int) -> None:
    """Γ λ_min(Σ φφᵀ)/p from the stored regressors, computed here with numpy (Γ = Γ_Wb in
    adaptive mode, Γ of eq. 18 in MPC mode: different values here, so a mix-up shows)."""
    params = paper(**{"sim.duration": duration, "adaptive.gamma_wb": 5.0, "mpc.gamma": 3.0})
    sim, view = Simulation(params), make_view(params)
    while not sim.done:
        rec = sim.step()
        view.push(rec)
    assert rec.mode == mode
    view.update()
    z = sim.stack.z[:, : sim.stack.count]
    gamma = 5.0 if mode == MODE_ADAPTIVE else 3.0
    want = gamma * np.linalg.eigvalsh(z @ z.T)[0] / z.shape[1]
    assert want > 0.0
    assert view.predicted == pytest.approx(want, rel=1e-9)
    assert view.rate.data[1][-1] == pytest.approx(want, rel=1e-9)
    assert shown_predicted(view) == pytest.approx(want, rel=5e-3)


def test_predicted_rate_follows_the_mode_and_live_gains(make_view) -> None:
    """The switch to MPC changes Γ without any change of the stack; so does a live Γ_Wb."""
    params = paper(**{"adaptive.gamma_wb": 5.0, "mpc.gamma": 3.0})
    view = make_view(params)
    base = dataclasses.replace(Simulation(params).step(), stack=None)
    stack = StackView((1.0,) * 6, (2.0,) * 6, 5, False, 0.6)   # λ_min 0.6 over 6 points
    view.push(dataclasses.replace(base, stack=stack, mode=MODE_ADAPTIVE))
    assert view.predicted == pytest.approx(5.0 * 0.1)
    view.push(dataclasses.replace(base, step=1, t=0.01, mode=MODE_MPC))
    assert view.predicted == pytest.approx(3.0 * 0.1)
    view.push(dataclasses.replace(base, step=2, t=0.02, mode=MODE_ADAPTIVE))
    view.set_params(params.replace({"adaptive.gamma_wb": 2.0}))
    view.push(dataclasses.replace(base, step=3, t=0.03, mode=MODE_ADAPTIVE))
    assert view.predicted == pytest.approx(2.0 * 0.1)
    view.set_params(params.replace({"adaptive.stack_average": False}))
    view.push(dataclasses.replace(base, step=4, t=0.04, mode=MODE_ADAPTIVE))
    assert view.predicted == pytest.approx(5.0 * 0.6)
    view.update()
    assert shown_predicted(view) == pytest.approx(3.0)


def test_observed_rate_is_the_slope_of_ln_weight_error(make_view) -> None:
    """With W − W* decaying as e^{−0.4 t}, the observed rate is 0.4 1/s."""
    params = paper(**{"sim.duration": 10.0})
    sim, view = Simulation(params), make_view(params, fit_s=1.0)
    base = sim.step()
    for k in range(500):
        t = k * 0.01
        w = tuple(wt + 0.5 * math.exp(-0.4 * t) for wt in base.W_true)
        view.push(dataclasses.replace(base, step=k, t=t, W=w, stack=None))
    view.update()
    assert view.observed == pytest.approx(0.4, rel=1e-6)
    observed = np.asarray(view.rate.data[2])
    assert np.isnan(observed[0])                  # the fit's first second: no value yet
    assert observed[-1] == pytest.approx(0.4, rel=1e-6)
    lo, hi = view.rate.scales["y"]["range"]
    assert lo <= 0.0 and hi >= 0.4


def test_text_follows_rank_sigma_mod_and_stored_points(make_view) -> None:
    params = paper(**{"sim.duration": 20.0})
    sim, view = Simulation(params), make_view(params)
    view.push(sim.step())
    view.update()
    assert "rank 0/6" in view.text and "σ-mod on (κ = 0.01)" in view.text
    assert "stored 0/10" in view.text and "observed −d/dt ln‖W − W*‖ **—**" in view.text
    assert view.markdown.content == view.text
    while not sim.done:
        view.push(sim.step())
    view.update()
    assert "rank 6/6" in view.text and "σ-mod off" in view.text and "stored 10/10" in view.text
    assert f"σ_min(Z) = {sim.stack.sigma_min:.3g}" in view.text
    no_kappa = paper(**{"adaptive.kappa": 0.0})
    view.clear(no_kappa)
    view.update()
    assert "rank 0/6" in view.text and "σ-mod off (κ = 0)" in view.text


def test_clear_empties_the_view_with_the_new_bounds(make_view) -> None:
    params = paper(**{"sim.duration": 15.0})
    sim, view = Simulation(params), make_view(params)
    while not sim.done:
        view.push(sim.step())
    view.update()
    assert len(points(view, "stored")) == 10
    new = paper(**{"limits.p_max": 120.0, "adaptive.stack_size": 20, "sim.x0": [10.0, 5.0]})
    view.clear(new)
    assert view.update()
    for name in ("trajectory", "stored", "newest", "evicted"):
        assert len(points(view, name)) == 0, name
    np.testing.assert_allclose(points(view, "now"), [[10.0, 5.0]])
    assert np.all(view.phase.data[HI] == 120.0)
    assert np.all(np.isnan(view.rate.data[1])) and np.all(np.isnan(view.rate.data[2]))
    assert "rank 0/6" in view.text and "stored 0/20" in view.text


@pytest.mark.parametrize("controller", ["mrac", "baseline"])
def test_controller_without_a_stack_says_so_and_stays_empty(make_view, controller: str) -> None:
    params = paper(**{"controller": controller, "sim.duration": 5.0})
    sim, view = Simulation(params), make_view(params)
    while not sim.done:
        view.push(sim.step())
    view.update()
    assert view.text == f"**History stack** · no history stack ({controller})"
    for name in PHASE_SERIES:
        assert len(points(view, name)) == 0, name
    assert np.all(np.isnan(view.rate.data[1]))
    assert not view.update()


# ---------------------------------------------------------------------- traffic and memory
def test_update_sends_only_what_changed(make_view) -> None:
    params = paper(**{"sim.duration": 5.0})
    sim, view = Simulation(params), make_view(params)
    assert not view.update()                      # the initial frame went with the handles
    for _ in range(50):
        view.push(sim.step())
    assert view.update()
    sent = view.bytes_sent
    assert not view.update() and view.bytes_sent == sent
    view.push(sim.step())
    assert view.update() and view.bytes_sent > sent


def test_pushes_on_a_runner_thread_while_the_ui_thread_updates(make_view) -> None:
    params = paper(**{"sim.duration": 20.0})
    sim, view = Simulation(params), make_view(params)
    records = []
    while not sim.done:
        records.append(sim.step())
    errors: list[BaseException] = []
    updated = threading.Semaphore(0)

    def runner() -> None:
        try:
            for i, rec in enumerate(records):
                view.push(rec)
                if i % 400 == 399:  # let the UI thread in at least once per 400 pushes
                    assert updated.acquire(timeout=30.0), "the UI thread stopped updating"
                if i == 1000:
                    view.clear(params)      # a Reset from the runner thread, mid-stream
                    for again in records[: i + 1]:
                        view.push(again)
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=runner)
    thread.start()
    updates = 0
    while thread.is_alive():
        if view.update():
            updates += 1
            updated.release()
    thread.join()
    view.update()
    assert not errors and updates >= len(records) // 400
    np.testing.assert_allclose(points(view, "stored"), stack_points(sim), rtol=1e-12)
    assert view.rate.data[0][-1] == pytest.approx(20.0)
    assert np.all(np.diff(view.rate.data[0]) > 0.0)


def _synthetic(n: int) -> Iterator[StepRecord]:
    """n records of a long run: a new 10-point stack every 50 samples, W converging."""
    base = Simulation(paper(**{"sim.duration": 1.0})).step()
    rng = np.random.default_rng(0)
    for k in range(n):
        t = k * 0.01
        stack = None
        if k % 50 == 0:
            phi, p = rng.uniform(-45, 45, 10), rng.uniform(-80, 80, 10)
            stack = StackView(tuple(phi.tolist()), tuple(p.tolist()), k % 10, k > 0, 0.01)
        yield dataclasses.replace(
            base, step=k, t=t, phi=30 * math.sin(t), p=30 * math.cos(t), rank=6,
            W=tuple(w + math.exp(-0.01 * (t % 100)) for w in base.W_true), stack=stack)


@pytest.mark.slow
def test_memory_and_bytes_are_bounded_after_40000_pushes(make_view) -> None:
    view = make_view(paper())
    records = _synthetic(40_000)
    for _ in range(10_000):
        view.push(next(records))
    view.update()
    tracemalloc.start()
    try:
        start, _ = tracemalloc.get_traced_memory()
        for i, rec in enumerate(records):
            view.push(rec)
            if i % 5000 == 0:
                view.update()
        view.update()
        grown = tracemalloc.get_traced_memory()[0] - start
    finally:
        tracemalloc.stop()
    # a leak of one float per push would keep ~1 MB here
    assert grown < 256 * 1024, f"{grown} bytes kept by 30 000 more pushes"
    phase, rate = view.phase.data, view.rate.data
    assert len(phase[0]) <= 2 + 122 + 10 + 3 and len(rate[0]) <= 202
    assert rate[0][-1] == pytest.approx(399.99) and rate[0][0] >= 399.99 - 20.0
    per_update = sum(a.nbytes for a in phase) + sum(a.nbytes for a in rate)
    assert per_update < 16 * 1024


def test_nice_ceil() -> None:
    assert [nice_ceil(v) for v in (88.0, 100.0, 0.0355, 1.6, 7.0, 0.0)] == [
        100.0, 100.0, 0.05, 2.0, 7.5, 1.0]
