"""The side panel a user can trust (issue 12), over a real viser server and a real Runner:
the learning summary against a headless run, the "modified" mark and Revert, a plant change
that Reset undoes, waiting for a browser, Play at the end, Run to next event.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any

import helpers
import pytest
from helpers import bench_module, dashboard_on, free_port

import clmpc_app
from clmpc_app.analysis import metrics
from clmpc_app.config import lessons, presets
from clmpc_app.core.params import PAPER_W
from clmpc_app.core.records import MODE_ADAPTIVE, MODE_MPC, Event, StepRecord
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.event_log import event_text
from clmpc_app.dashboard.lesson_panel import SOURCE as LESSON_SOURCE
from clmpc_app.dashboard.preset_view import modified_html
from clmpc_app.dashboard.session import change_text, modified, plant_change_text
from clmpc_app.dashboard.status_view import WAITING, info_text
from clmpc_app.dashboard.summary import MAX_SWITCHES, LearningSummary
from clmpc_app.runner import SPEED_FASTEST, Runner

bench_load = bench_module("bench_load")


def wait_for(pred: Callable[[], Any], timeout: float = 10.0) -> Any:
    return helpers.wait_for(pred, timeout, 0.01)


@pytest.fixture(scope="module")
def dash() -> Iterator[Dashboard]:
    with dashboard_on("paper") as (_runner, d):
        yield d


@pytest.fixture
def fresh(dash: Dashboard) -> Dashboard:
    """The shared dashboard: paper loaded, paused at t = 0, speed 1×, plant change not kept."""
    dash.runner.pause()
    dash.runner.set_speed(1.0)
    dash.session.keep_plant_change = False
    dash.session.load_preset("paper")
    assert dash.runner.wait_applied()
    dash.panel.messages.line.content = ""
    dash.panel.presets.refresh_modified()
    return dash


@pytest.fixture(scope="module")
def headless() -> tuple[clmpc_app.RunResult, dict[str, Any]]:
    result = clmpc_app.run(presets.load("paper"))
    return result, metrics.compute(result)


def record(t: float, mode: int = MODE_ADAPTIVE, events: tuple[Event, ...] = (),
           **kw: Any) -> StepRecord:
    values: dict[str, Any] = dict(
        phi=1.0, p=2.0, phi_meas=1.0, p_meas=2.0, phi_rm=0.5, p_rm=1.0, r=30.0, delta=10.0,
        delta_cmd=12.0, nu_ad=0.0, W=(0.0,) * 6, W_true=(3.0, 4.0, 0.0, 0.0, 0.0, 0.0),
        mode=mode, rank=6, sigma_min=0.2, residual=0.02, qp_us=0.0, delta_min=-600.0,
        delta_max=600.0, p_max=80.0, stack_points=6)
    values.update(kw)
    return StepRecord(step=int(round(t / 0.01)), t=t, events=events, **values)


# ---------------------------------------------------------------- the learning summary
@pytest.mark.slow
def test_summary_numbers_equal_a_headless_run_of_paper(
        dash: Dashboard, headless: tuple[clmpc_app.RunResult, dict[str, Any]]) -> None:
    result, m = headless
    runner, panel = dash.runner, dash.panel
    dash.session.load_preset("paper")
    runner.set_speed(SPEED_FASTEST)
    runner.play()
    try:
        assert wait_for(lambda: runner.snapshot().finished, 120.0)
    finally:
        runner.pause()
        runner.set_speed(1.0)
    s = panel.status_view.summary.state()
    (full,) = [e for e in result.trace.events if e.kind == "full_rank"]
    assert s.full_rank_t == full.t == m["t_full_rank"]
    assert [w.t for w in s.switches if w.to_mpc] == m["switch_times"]
    assert [w.t for w in s.switches if not w.to_mpc] == m["switch_back_times"]
    assert s.w_err == pytest.approx(m["w_err_final"], rel=1e-12)
    assert s.last_to_mpc is not None
    assert s.last_to_mpc.w_err == pytest.approx(m["w_err_at_switch"], rel=1e-12)
    cols = result.columns
    assert s.sigma_min == pytest.approx(cols["sigma_min"][-1], rel=1e-12)
    assert s.residual == pytest.approx(cols["residual"][-1], rel=1e-12)
    text = panel.status_view.summary.text()
    switch = m["switch_times"][0]
    assert f"full rank at {full.t:.2f} s" in text
    assert f"to MPC {switch:.2f} s" in text
    assert (f"‖W − W\\*‖ {m['w_err_at_switch']:.2f} at the switch ({switch:.2f} s) → "
            f"{m['w_err_final']:.2f} now") in text
    tol = presets.load("paper")["switch.eps_tol"]
    sign = "<" if cols["residual"][-1] < tol else ">"
    assert f"residual {cols['residual'][-1]:.3f} {sign} ε\\_tol {tol:.3f}" in text
    panel.update(runner.snapshot())
    assert panel.status_view.learning.content == text


def test_summary_is_cleared_by_reset_and_by_a_preset_load(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    runner.step(50)
    assert runner.wait_applied()
    assert wait_for(lambda: panel.status_view.summary.state().t == pytest.approx(0.49))
    panel.update(runner.snapshot())
    learning = panel.status_view.learning
    assert "rank" in learning.content and "no samples" not in learning.content
    panel.transport.reset_run()
    assert runner.wait_applied()
    assert panel.status_view.summary.state().t is None
    panel.update(runner.snapshot())
    assert "no samples yet" in panel.status_view.learning.content
    runner.step(5)
    assert runner.wait_applied()
    assert wait_for(lambda: panel.status_view.summary.state().t == pytest.approx(0.04))
    panel.presets.load_preset("chirp")
    assert runner.wait_applied()
    assert panel.status_view.summary.state().t is None


def test_summary_text_before_full_rank_in_mpc_and_with_many_switches() -> None:
    params = presets.load("paper")
    s = LearningSummary(params)
    assert "no samples yet" in s.text()
    s.push(record(1.0, rank=3, residual=math.nan, sigma_min=0.0))
    text = s.text()
    assert "rank 3/6, not yet full" in text and "window is filling" in text
    assert "‖W − W\\*‖ 5.00 now" in text and "switches: none yet" in text
    s.push(record(6.5, rank=6, residual=0.05,
                  events=(Event(6.5, 650, "full_rank", "history stack full rank (6)"),)))
    assert "full rank at 6.50 s" in s.text() and "residual 0.050 > ε\\_tol 0.030" in s.text()
    s.push(record(20.0, MODE_MPC, residual=0.02, W=(3.0, 3.0, 0, 0, 0, 0),
                  events=(Event(20.0, 2000, "switch_to_mpc", "switch to MPC"),)))
    text = s.text()
    assert "residual 0.020 < ε\\_tol 0.030 · < ε\\_back 0.5" in text
    assert "1.00 at the switch (20.00 s) → 1.00 now" in text
    assert "switches: to MPC 20.00 s" in text
    s.push(record(30.0, MODE_ADAPTIVE, rank=2,
                  events=(Event(30.0, 3000, "switch_back", "switch back to adaptive"),)))
    assert "full rank at 6.50 s (rank now 2/6)" in s.text()
    for k in range(MAX_SWITCHES):
        kind = "switch_to_mpc" if k % 2 == 0 else "switch_back"
        s.push(record(40.0 + k, events=(Event(40.0 + k, 4000 + k, kind, kind),)))  # type: ignore[arg-type]
    state = s.state()
    assert len(state.switches) == MAX_SWITCHES and state.earlier == 2
    assert "switches (2 earlier): to MPC 40.00 s" in s.text()
    s.clear(params.replace({"controller": "clmrac"}))
    s.push(record(1.0))
    assert "no switch to MPC (controller clmrac)" in s.text()


# ---------------------------------------------------------------- "modified" and Revert
def test_modified_mark_appears_after_a_change_and_goes_after_revert(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    assert "as loaded" in panel.presets.modified_mark.content
    assert not panel.presets.revert_one.visible and not panel.presets.revert_all.visible
    runner.set_param("limits.p_max", 40.0, source="dashboard")
    panel.presets.refresh_modified()
    mark = panel.presets.modified_mark.content
    assert "<b>paper</b> · " in mark and "modified: 1" in mark
    assert "p_max (limits.p_max) 80 → 40" in mark        # the symbol first (issue 22)
    assert panel.presets.revert_key.options == ("p_max (limits.p_max)",)
    assert panel.presets.chosen_key() == "limits.p_max"
    assert panel.presets.revert_one.visible and panel.presets.revert_all.visible
    assert panel.presets.revert("limits.p_max")
    assert runner.params["limits.p_max"] == 80.0
    assert "reverted p_max (limits.p_max) 40 → 80" in panel.messages.line.content
    assert fresh.controls.controls["limits.p_max"].value() == 80.0  # widget synced
    assert "as loaded" in panel.presets.modified_mark.content
    assert not panel.presets.revert_one.visible
    assert runner.wait_applied()
    assert runner.sim_params["limits.p_max"] == 80.0  # live: applied at the next step


def test_revert_all_and_names_and_vectors_in_the_diff(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    runner.set_params({"adaptive.gamma_w": 2.0, "adaptive.K": (4.0, 3.0)}, source="dashboard")
    panel.presets.refresh_modified()
    assert panel.presets.modified_keys() == ("adaptive.K", "adaptive.gamma_w")
    assert "K₁ (adaptive.K[1]) 2 → 3" in panel.presets.modified_mark.content
    assert "modified: 2" in panel.presets.modified_mark.content
    assert panel.presets.revert(None)
    assert modified(fresh.session.base, runner.params) == {}
    assert panel.presets.modified_keys() == ()
    assert not panel.presets.revert("adaptive.K")  # not modified any more
    assert "not modified" in panel.messages.line.content


def test_reverting_a_rebuild_only_key_waits_for_reset(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    runner.set_param("mpc.horizon", 60, source="dashboard")
    panel.transport.reset_run()  # the run now uses N_p = 60
    assert runner.wait_applied() and runner.sim_params["mpc.horizon"] == 60
    panel.presets.refresh_modified()
    assert "N_p (mpc.horizon) 30 → 60" in panel.presets.modified_mark.content
    assert panel.presets.revert("mpc.horizon")
    assert runner.params["mpc.horizon"] == 30
    snap = runner.snapshot()
    assert snap.pending == ("mpc.horizon",)
    assert "on Reset: mpc.horizon" in panel.messages.line.content
    assert "on Reset: mpc.horizon" in info_text(snap)
    assert "as loaded" in panel.presets.modified_mark.content
    panel.transport.reset_run()
    assert runner.wait_applied() and runner.sim_params["mpc.horizon"] == 30


def test_a_conflicting_single_revert_is_refused_and_revert_all_works(
        fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    runner.set_param("mpc.horizon", 40, source="dashboard")
    runner.set_param("mpc.control_horizon", 35, source="dashboard")
    panel.presets.refresh_modified()
    assert panel.presets.modified_keys() == ("mpc.horizon", "mpc.control_horizon")
    assert not panel.presets.revert("mpc.horizon")  # N_p 30 < N_c 35
    assert "refused" in panel.messages.line.content and "Revert all" in panel.messages.line.content
    assert runner.params["mpc.horizon"] == 40
    assert panel.presets.revert(None)
    assert (runner.params["mpc.horizon"], runner.params["mpc.control_horizon"]) == (30, 10)
    assert panel.presets.modified_keys() == ()


def test_the_diff_ignores_the_name_and_follows_a_saved_preset(
        fresh: Dashboard, tmp_path: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CLMPC_PRESET_DIR", str(tmp_path))
    runner, panel = fresh.runner, fresh.panel
    base = fresh.session.base
    assert modified(base, base.replace({"name": "other", "description": "x"})) == {}
    runner.set_param("limits.p_max", 40.0, source="dashboard")
    assert panel.presets.save_preset("tight")
    assert "<b>tight</b> · as loaded" in panel.presets.modified_mark.content
    assert fresh.session.base["limits.p_max"] == 40.0


# ---------------------------------------------------------------- the plant change
def test_plant_change_twice_is_once_and_restore_goes_back(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    assert panel.plant_change.perturb_plant()
    assert runner.params["plant.W"][0] == -PAPER_W[0]
    assert "plant change: W*₀ 0.8 → −0.8" in panel.messages.line.content
    assert runner.wait_applied() and runner.sim_params["plant.W"][0] == -PAPER_W[0]
    assert not panel.plant_change.perturb_plant()
    assert runner.params["plant.W"][0] == -PAPER_W[0]  # not flipped back
    assert "already changed" in panel.messages.line.content
    assert runner.wait_applied() and runner.sim_params["plant.W"][0] == -PAPER_W[0]
    panel.update(runner.snapshot())
    assert "Reset restores W*" in panel.status_view.info.content
    assert panel.plant_change.restore_plant()
    assert runner.params["plant.W"] == PAPER_W
    assert "W* restored: W*₀ −0.8 → 0.8" in panel.messages.line.content
    assert runner.wait_applied()
    assert not panel.plant_change.restore_plant() and "already" in panel.messages.line.content


def reset_and_step(dash: Dashboard) -> list[StepRecord]:
    """Press Reset (the panel's) and take two samples; return the new run's records."""
    seen: list[StepRecord] = []
    unsubscribe = dash.runner.records.subscribe(seen.append)
    try:
        dash.panel.transport.reset_run()
        dash.runner.step(2)
        assert dash.runner.wait_applied()
        assert wait_for(lambda: len(seen) >= 2)
    finally:
        unsubscribe()
    return seen


def test_reset_undoes_the_plant_change_by_default(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    assert "restores the preset's W*" in panel.transport.reset.hint
    panel.plant_change.perturb_plant()
    runner.step(10)
    assert runner.wait_applied()
    assert wait_for(lambda: panel.status_view.summary.state().t == pytest.approx(0.09))
    seen = reset_and_step(fresh)
    assert runner.params["plant.W"] == PAPER_W
    assert runner.sim_params["plant.W"] == PAPER_W
    assert seen[0].t == 0.0 and seen[0].W_true == PAPER_W
    texts = [e.text for e in seen[0].events]
    assert "Reset restored the preset's W* (W*₀ −0.8 → 0.8)" in texts, texts
    assert "Keep plant change" in panel.messages.line.content


def test_with_keep_checked_the_next_run_has_the_changed_plant(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    with bench_load.WireClient(fresh.url) as client:  # tick the checkbox as a browser does
        box = client.find("GuiCheckboxMessage", "Keep plant change on Reset")
        client.send("GuiUpdateMessage", uuid=box, updates={"value": True})
        assert wait_for(lambda: fresh.session.keep_plant_change, 5.0)
    panel.plant_change.perturb_plant()
    panel.update(runner.snapshot())
    assert "Reset keeps the plant change" in panel.status_view.info.content
    try:
        seen = reset_and_step(fresh)
    finally:
        panel.plant_change.keep_plant.value = False
    assert seen[0].t == 0.0 and seen[0].W_true[0] == -PAPER_W[0]
    assert runner.params["plant.W"][0] == -PAPER_W[0]


def test_plant_change_events_name_the_elements_not_a_vector() -> None:
    old, new = PAPER_W, (-0.8, *PAPER_W[1:])
    assert plant_change_text(old, new) == "W*₀ 0.8 → −0.8"
    raw = "plant.W: [0.8, 6.2314, 2.1918, -0.6245, 0.0095, 0.0214] -> " \
          "[-0.8, 6.2314, 2.1918, -0.6245, 0.0095, 0.0214] (plant change)"
    assert event_text(Event(30.0, 3000, "plant_change", raw)) == \
        "W* (plant.W): W*₀ 0.8 → −0.8 (plant change)"
    scheduled = "plant change: W* -> [1, 2] (scheduled)"
    assert event_text(Event(1.0, 100, "plant_change", scheduled)) == scheduled
    assert change_text("plant.W", old, new) == "W*₀ (plant.W[0]) 0.8 → −0.8"
    assert change_text("adaptive.K", (1.0, 2.0), (3.0, 4.0)) == \
        "K (adaptive.K): K₀ 1 → 3, K₁ 2 → 4"
    assert event_text(Event(2.0, 200, "param_change", "limits.p_max: 80 -> 40 (dashboard)")) \
        == "p_max (limits.p_max): 80 → 40 (dashboard)"


def test_a_plant_change_in_the_event_list_is_readable(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    panel.plant_change.perturb_plant()
    runner.step(1)
    assert wait_for(lambda: "W*₀ 0.8 → −0.8" in panel.event_log.events.content)
    assert "6.2314" not in panel.event_log.events.content


# ---------------------------------------------------------------- loads move the base
def test_sweep_and_lesson_loads_move_the_base_and_edits_do_not(fresh: Dashboard) -> None:
    runner, session, panel = fresh.runner, fresh.session, fresh.panel
    run = presets.load("paper").replace({"switch.eps_tol": 0.02, "name": "sweep-run-3"})
    runner.load(run, reason="sweep 'demo' run 3 loaded", source="sweep")  # as sweep_browser
    assert session.base == run
    panel.presets.refresh_modified()
    assert "<b>sweep-run-3</b> · as loaded" in panel.presets.modified_mark.content
    runner.set_param("limits.p_max", 50.0, source="dashboard")
    assert session.base["limits.p_max"] == 80.0
    lesson = lessons.load("lesson_4_constraints")
    assert lesson is not None
    fresh.lesson.open(lesson)  # the Lesson panel's own load
    assert runner.wait_applied()
    assert session.base == lesson.steps[0].params == runner.params
    runner.set_params({"limits.p_max": 50.0}, source=f"{LESSON_SOURCE} step 3")  # as Next
    assert session.base["limits.p_max"] == 50.0 and session.modified() == {}
    runner.set_param("adaptive.gamma_w", 3.0, source="dashboard")
    assert set(session.modified()) == {"adaptive.gamma_w"}
    fresh.lesson.close()


def test_load_params_makes_any_whole_load_the_base(fresh: Dashboard) -> None:
    params = presets.load("chirp")
    fresh.session.load_params(params, "custom loader", source="somewhere")
    assert fresh.session.base == params
    assert fresh.runner.params == params


# ---------------------------------------------------------------- start, end, seeking
def test_waiting_for_a_browser_is_said_in_the_info_line(fresh: Dashboard) -> None:
    panel = fresh.panel
    panel.status_view.set_waiting(True)
    assert panel.status_view.info.content.startswith(WAITING)
    assert "the run starts when the first browser connects" in panel.status_view.info.content
    panel.status_view.set_waiting(False)
    info = panel.status_view.info
    assert WAITING not in info.content and "paused" in info.content


def test_play_at_the_end_restarts_visibly_in_every_browser() -> None:
    runner = Runner(presets.load("paper").replace({"sim.duration": 0.3})).start()
    d = Dashboard(runner, port=free_port())
    try:
        with bench_load.WireClient(d.url) as a, bench_load.WireClient(d.url) as b:
            d.panel.plant_change.perturb_plant()
            runner.set_speed(SPEED_FASTEST)
            runner.play()
            assert wait_for(lambda: runner.snapshot().finished)
            assert d.panel.transport.toggle_play()
            for c in (a, b):
                assert c.pump(lambda c: any(n.get("title") == "Restarted at t = 0"
                                            for n in c.notifications), 5.0)
            assert runner.params["plant.W"] == PAPER_W  # a new run: the plant change undone
    finally:
        runner.stop()
        d.stop()


def test_run_to_next_event_pauses_after_full_rank(fresh: Dashboard) -> None:
    runner, panel = fresh.runner, fresh.panel
    hint = panel.transport.to_event.hint
    assert "full rank" in hint and "switch to MPC" in hint
    seen: list[StepRecord] = []
    unsubscribe = runner.records.subscribe(seen.append)
    try:
        assert panel.transport.run_to_event()
        assert wait_for(lambda: any(e.kind == "full_rank" for r in seen for e in r.events)
                        and not runner.snapshot().seeking, 60.0)
    finally:
        unsubscribe()
    snap = runner.snapshot()
    (hit,) = [r for r in seen if any(e.kind == "full_rank" for e in r.events)]
    assert not snap.playing and seen[-1] is hit and snap.t == pytest.approx(hit.t + snap.dt)
    assert panel.status_view.summary.state().full_rank_t == hit.t
    seeking = type(snap)(**{**{f: getattr(snap, f) for f in snap.__slots__}, "seeking": True})
    assert info_text(seeking).startswith("seeking the next event…")


def test_modified_html_escapes_and_caps_the_list() -> None:
    text = modified_html("<x>", {"limits.p_max": (80.0, 40.0)})
    assert "&lt;x&gt;" in text and "<x>" not in text and "modified: 1" in text
    keys = ["limits.p_max", "limits.delta_min", "limits.delta_max", "mpc.q_phi", "mpc.r_du",
            "adaptive.gamma_w", "adaptive.gamma_wb", "adaptive.kappa", "switch.eps_tol",
            "switch.eps_back"]
    text = modified_html("paper", {k: (1.0, 2.0) for k in keys})
    assert "modified: 10" in text and "… and 2 more" in text and "switch.eps_back" not in text
