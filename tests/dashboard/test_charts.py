"""The charts' data (clmpc_app/dashboard/plots.py) on a real viser server: what is drawn is
the run history, the compared runs and the MPC plan ahead of now, exactly."""

from __future__ import annotations

import inspect
from collections.abc import Iterator

import numpy as np
import pytest
import viser
from helpers import free_port

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.records import MODE_MPC
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.history import COL, RunHistory
from clmpc_app.dashboard.plan_view import overlay_of
from clmpc_app.dashboard.plots import Charts, View


@pytest.fixture
def charts() -> Iterator[tuple[Charts, RunHistory]]:
    server = viser.ViserServer(port=free_port(), verbose=False)
    history = RunHistory()
    tab = server.gui.add_tab_group().add_tab("Plots")
    yield Charts(server.gui, tab, history), history
    server.stop()


def _series(chart, name: str) -> np.ndarray:
    """The data of the series called ``name`` (a column or a plan column) of ``chart``."""
    names = (*chart.columns, *chart.plan)
    return chart.handle.data[1 + names.index(name)]


def test_the_plan_is_drawn_ahead_of_now_as_the_overlay_says(charts) -> None:
    ch, history = charts
    sim = Simulation(presets.load("paper"))
    rec = None
    while rec is None or rec.mode != MODE_MPC or rec.prediction is None or rec.t < 25.0:
        rec = sim.step()
        history.push(rec)
    plan = overlay_of(rec)
    assert plan is not None
    ch.set_plan(plan)
    assert ch.update(View())
    angle, rate, delta = ch.fast
    t = angle.handle.data[0]
    ahead = t > rec.t + 1e-9
    np.testing.assert_allclose(t[ahead], plan.t[1:])
    np.testing.assert_allclose(_series(angle, "plan_phi")[ahead], plan.phi[1:])
    np.testing.assert_allclose(_series(rate, "plan_p")[ahead], plan.p[1:])
    np.testing.assert_allclose(_series(delta, "plan_nu")[ahead], plan.nu_avail[1:])
    assert np.all(_series(delta, "plan_nu_lo")[ahead] == plan.nu_lo)
    dots = _series(rate, "plan_p_active")[ahead]
    np.testing.assert_array_equal(~np.isnan(dots), plan.p_active[1:])
    # before now: the history, and the plan only from the current state on
    phi = _series(angle, "phi")
    assert np.isnan(phi[ahead]).all() and not np.isnan(phi[~ahead]).any()
    past_plan = _series(angle, "plan_phi")[~ahead]
    assert np.isnan(past_plan[:-1]).all() and past_plan[-1] == pytest.approx(rec.phi)
    # every auto scale has a fixed range that holds what it shows
    lo, hi = angle.ranges["y"]
    shown = np.concatenate([_series(angle, n) for n in ("phi", "r", "plan_phi")])
    shown = shown[np.isfinite(shown)]
    assert lo <= shown.min() and shown.max() <= hi
    # looking back (the time slider): no plan
    ch.update(View(20.0, 12.0))
    assert np.isnan(_series(ch.fast[0], "plan_phi")).all()


def test_compared_runs_get_their_own_series(charts) -> None:
    ch, history = charts
    main = Simulation(presets.load("paper"))
    other = Simulation(presets.load("paper").replace({"controller": "mrac"}))
    ch.set_compared("clmpc", ("mrac",))
    for _ in range(300):
        a, b = main.step(), other.step()
        history.push(a)
        history.push_compared("mrac", b)
    ch.update(View(span=None))
    angle = ch.fast[0]
    assert "phi.mrac" in angle.columns
    labels = [s["label"] for s in angle.handle.series]
    assert "φ · clmpc" in labels and "φ · mrac" in labels
    rows = history.view(span=None, points=250)
    np.testing.assert_allclose(_series(angle, "phi.mrac"), rows[:, COL["phi.mrac"]])


def test_chart_bandwidth_stays_under_one_megabyte_per_second(charts) -> None:
    """One second of a real-time run in MPC, with the plan drawn, at the dashboard's chart
    rate: what the charts send stays under 1 MB (a chart sent whole, or too many points per
    update, would exceed it)."""
    ch, history = charts
    defaults = inspect.signature(Dashboard).parameters
    plot_hz, slow_every = defaults["plot_hz"].default, defaults["slow_every"].default
    sim = Simulation(presets.load("paper"))
    rec = None
    while rec is None or rec.mode != MODE_MPC or rec.t < 30.0:
        rec = sim.step()
        history.push(rec)
    steps_per_tick = round(1.0 / (plot_hz * sim.params["sim.dt"]))
    before = ch.bytes_sent
    for _ in range(int(plot_hz)):
        for _ in range(steps_per_tick):
            rec = sim.step()
            history.push(rec)
        ch.set_plan(overlay_of(rec))
        assert ch.update(View(), slow_every=slow_every)
    assert 0 < ch.bytes_sent - before < 1_000_000
