"""The dashboard's run history (clmpc_app/dashboard/history.py): the whole run kept decimated
and bounded, switch edges and marks never thinned away, views for the charts and the slider."""

from __future__ import annotations

import numpy as np
import pytest

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.records import MODE_ADAPTIVE, MODE_MPC, Event, StepRecord
from clmpc_app.dashboard.history import COL, RunHistory


def record(k: int, mode: int = MODE_ADAPTIVE, events: tuple[Event, ...] = (),
           phi: float = 1.0) -> StepRecord:
    return StepRecord(
        step=k, t=round(k * 0.01, 9), phi=phi, p=2.0, phi_meas=phi, p_meas=2.0, phi_rm=0.5,
        p_rm=1.0, r=30.0, delta=10.0, delta_cmd=12.0, nu_ad=0.0, W=(0.0,) * 6,
        W_true=(1.0,) * 6, mode=mode, rank=6, sigma_min=0.2, residual=0.02, qp_us=0.0,
        delta_min=-600.0, delta_max=600.0, p_max=80.0, stack_points=6, events=events)


def test_the_whole_run_is_kept_at_the_base_spacing_when_it_fits() -> None:
    h = RunHistory(spacing=0.02, capacity=8192)
    for k in range(6001):
        h.push(record(k, phi=k * 0.01))
    assert len(h) == 3001
    whole = h.view(span=None, points=10_000)
    assert whole[0, COL["t"]] == 0.0 and whole[-1, COL["t"]] == pytest.approx(60.0)
    assert np.allclose(np.diff(whole[:, 0]), 0.02)
    assert np.allclose(whole[:, COL["phi"]], whole[:, 0])   # the row is the record's


def test_a_long_run_is_thinned_to_the_capacity_keeping_every_switch_edge() -> None:
    h = RunHistory(spacing=0.02, capacity=256)
    switches = {5003, 5004, 15000, 31234}
    mode = MODE_ADAPTIVE
    for k in range(40000):
        if k in switches:
            mode = MODE_MPC if mode == MODE_ADAPTIVE else MODE_ADAPTIVE
        h.push(record(k, mode))
        assert len(h) <= 256
    assert h.spacing > 0.02
    data = h.view(span=None, points=10_000)
    mpc = data[:, COL["mpc"]]
    edges = data[1:, 0][np.diff(mpc) != 0]
    assert sorted(np.round(edges / 0.01).astype(int)) == sorted(switches)
    # the sample just before each edge is kept too: the edge is one sample wide
    for k in switches:
        before = data[np.isclose(data[:, 0], (k - 1) * 0.01)]
        assert len(before) == 1


def test_view_gives_the_span_ending_at_the_chosen_time_thinned_to_points() -> None:
    h = RunHistory()
    for k in range(6001):
        h.push(record(k))
    live = h.view(span=20.0, points=250)
    assert live[-1, 0] == pytest.approx(60.0) and live[0, 0] >= 40.0 - 1e-9
    assert len(live) <= 252
    back = h.view(t_end=12.345, span=5.0, points=1000)
    assert back[-1, 0] <= 12.345 and back[0, 0] >= 7.345 - 1e-9
    assert back[-1, 0] > 12.3


def test_marks_are_two_pinned_rows_and_listed() -> None:
    h = RunHistory(capacity=128)
    for k in range(20000):
        events = (Event(k * 0.01, k, "full_rank", "full rank"),) if k == 615 else ()
        h.push(record(k, events=events))
    assert [m.kind for m in h.marks] == ["full_rank"]
    data = h.view(span=None, points=50)
    col = data[:, COL["mark_rank"]]
    rows = data[~np.isnan(col)]
    assert len(rows) == 2 and np.all(rows[:, 0] == pytest.approx(6.15))
    assert list(rows[:, COL["mark_rank"]]) == [0.0, 1.0]
    assert np.isnan(data[:, COL["mark_plant"]]).all()


def test_compared_records_fill_the_row_of_the_same_sample() -> None:
    h = RunHistory()
    for k in range(100):
        h.push(record(k, phi=1.0))
        h.push_compared("mrac", record(k, phi=-2.0))
    data = h.view(span=None)
    assert np.all(data[:, COL["phi.mrac"]] == -2.0)
    assert np.isnan(data[:, COL["phi.clmrac"]]).all()   # not compared: a gap
    h.push(record(100))
    h.push_compared("mrac", record(99, phi=5.0))        # late: ignored, never misplaced
    assert np.isnan(h.view(span=None)[-1, COL["phi.mrac"]])


def test_row_at_and_clear() -> None:
    params = presets.load("paper").replace({"sim.x0": (10.0, -5.0)})
    h = RunHistory()
    h.clear(params)
    (row,) = h.view()
    assert row[COL["phi"]] == 10.0 and row[COL["p"]] == -5.0   # never empty
    for k in range(500):
        h.push(record(k, phi=float(k)))
    assert h.row_at(2.0)[COL["phi"]] == 200.0
    assert h.row_at(2.011)[COL["phi"]] == 200.0      # the kept row at or before
    h.clear(params)
    assert len(h) == 0 and h.marks == [] and h.view()[0, COL["phi"]] == 10.0


def test_a_real_run_keeps_its_switch_and_full_rank_at_their_times() -> None:
    sim = Simulation(presets.load("paper"))
    h = RunHistory()
    events = []
    while not sim.done:
        rec = sim.step()
        h.push(rec)
        events += rec.events
    switch = next(e.t for e in events if e.kind == "switch_to_mpc")
    full = next(e.t for e in events if e.kind == "full_rank")
    marks = {m.kind: m.t for m in h.marks}
    assert marks["switch_to_mpc"] == switch and marks["full_rank"] == full
    data = h.view(span=None, points=200)
    first_mpc = data[data[:, COL["mpc"]] == 1.0][0, 0]
    assert first_mpc == pytest.approx(switch)
    assert len(h) * h._buf.shape[1] * 8 < 4_000_000   # bounded memory


# ---------------------------------------------------------------- the charts' fixed ranges
def test_nice_ranges_cover_the_data_on_a_1_2_5_grid() -> None:
    from clmpc_app.dashboard.plots import nice_range

    for lo, hi in [(-3.0, 47.0), (-80.0, 80.0), (-650.0, 620.0), (0.0, 0.0), (22.5, 22.6)]:
        a, b = nice_range(lo, hi)
        assert a < lo and b > hi and b - a >= 1.0
        assert np.isfinite(_grid(a, b)), (a, b)     # both ends on one 1-2-5 step


def _grid(a: float, b: float) -> float:
    import math
    span = b - a
    for m in (1.0, 2.0, 5.0):
        for k in range(-3, 5):
            step = m * 10.0 ** k
            if abs(a / step - round(a / step)) < 1e-9 and abs(b / step - round(b / step)) < 1e-9 \
                    and span / step <= 12:
                return step
    return math.nan


def test_a_fast_chart_range_only_grows_during_a_run_and_refits_for_a_new_one() -> None:
    from clmpc_app.dashboard.plots import _Chart, _fit_ranges

    chart = _Chart(handle=None, columns=("phi",), ranged={"y": (1,)}, ranges={"y": (-1.0, 1.0)})
    t = np.arange(3.0)
    first = _fit_ranges(chart, (t, np.array([0.0, 10.0, np.nan])), grow=True)
    assert first["y"][0] <= 0.0 and first["y"][1] >= 10.0     # NaN ignored, data covered
    chart.ranges = first
    assert _fit_ranges(chart, (t, np.array([1.0, 2.0, 3.0])), grow=True) == first
    wider = _fit_ranges(chart, (t, np.array([-50.0, 2.0, 3.0])), grow=True)
    assert wider["y"][0] <= -50.0 and wider["y"][1] >= 10.0
    refit = _fit_ranges(chart, (t, np.array([1.0, 2.0, 3.0])), grow=False)
    assert refit["y"][1] < first["y"][1]                       # a new run fits again
    assert _fit_ranges(chart, (t, np.full(3, np.nan)), grow=True) == chart.ranges
