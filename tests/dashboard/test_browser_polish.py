"""Issue 22 (dashboard polish) in the system Chromium (``/usr/bin/chromium``) through
Playwright: what a first-time user stumbles on. One dashboard and one page for the file
(browser tests are slow); each test leaves the run paused. Skips when Chromium or Playwright
is missing, except in CI.
"""

from __future__ import annotations

import itertools
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import helpers
import pytest
from helpers import wait_for

from clmpc_app.config import lessons, presets
from clmpc_app.core.params import SPEC_BY_KEY
from clmpc_app.core.records import StepRecord
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.controls import control_label
from clmpc_app.runner import SPEED_FASTEST, Runner

pytestmark = [pytest.mark.browser, pytest.mark.slow]

LAPTOP = {"width": 1366, "height": 768}


@pytest.fixture(scope="module")
def record_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("recordings")


@pytest.fixture(scope="module")
def served(record_dir: Path) -> Iterator[tuple[Runner, Dashboard, list[StepRecord]]]:
    with helpers.served_with_run_records("paper", {"record_dir": record_dir}) as served:
        yield served


@pytest.fixture(scope="module")
def page(served: tuple[Runner, Dashboard, list[StepRecord]]) -> Iterator[Any]:
    with helpers.dashboard_page(served[1].url, LAPTOP) as p:
        yield p


def run_to_end(runner: Runner) -> None:
    runner.reset()
    assert runner.wait_applied()
    runner.set_speed(SPEED_FASTEST)
    runner.play()
    assert wait_for(lambda: runner.snapshot().finished, 60.0)
    runner.set_speed(1.0)


def slider_mark_labels(page: Any, label: str) -> list[str]:
    """The mark labels the browser draws under the slider labelled ``label``."""
    return page.evaluate("""(label) => {
        const l = [...document.querySelectorAll('label')]
            .find(e => e.textContent.trim() === label);
        if (!l) return null;
        const root = document.getElementById(l.getAttribute('for'));
        return [...root.querySelectorAll('.mantine-Slider-markLabel')]
            .map(e => e.textContent.trim());
    }""", label)


# ---------------------------------------------------------------------- 1. time slider marks
def test_1_the_time_slider_marks_full_rank_and_the_switch(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, _, seen = served
    run_to_end(runner)
    kinds = {e.kind for r in seen for e in r.events}
    assert {"full_rank", "switch_to_mpc"} <= kinds
    assert wait_for(lambda: {"rank", "MPC"} <= set(slider_mark_labels(page, "Time [s]")
                                                    or ()), 10.0), \
        slider_mark_labels(page, "Time [s]")
    labels = slider_mark_labels(page, "Time [s]")
    assert labels[0] == "0" and labels[-1] == "60"
    runner.reset()                         # a new run: only the ends again
    assert runner.wait_applied()
    assert wait_for(lambda: slider_mark_labels(page, "Time [s]") == ["0", "60"], 10.0)


# ---------------------------------------------------------------------- 3. strict number boxes
def number_box(page: Any, key: str, folder: str) -> Any:
    """The number box of ``key``, its folder opened."""
    box = helpers.labelled_input(page, control_label(SPEC_BY_KEY[key]))
    if not box.is_visible():
        page.locator("form").get_by_text(folder, exact=True).first.click()
    box.wait_for(timeout=10_000)
    return box


def type_enter(box: Any, text: str) -> None:
    """Type ``text`` into ``box`` as a user does, then Enter."""
    box.scroll_into_view_if_needed()
    box.click()
    box.press("Control+a")
    box.press_sequentially(text, delay=30)
    assert wait_for(lambda: box.input_value() == text, 5.0), (text, box.input_value())
    box.press("Enter")


def test_3_number_boxes_read_scientific_notation_and_refuse_the_malformed(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, _ = served
    runner.pause()
    assert runner.wait_applied() and dash.controls.settled()
    time.sleep(0.3)                           # the UI thread has shown the last Reset
    eps = number_box(page, "mpc.eps", "MPC")
    type_enter(eps, "2e-6")
    assert wait_for(lambda: runner.params["mpc.eps"] == 2e-6, 5.0)
    assert wait_for(lambda: eps.input_value() == "2e-06", 5.0), eps.input_value()
    for typed in ("0.0.1", "1,5", "1e999", "abc", "nan", "  "):
        type_enter(eps, typed)
        assert wait_for(lambda: eps.input_value() == "2e-06", 5.0), (typed, eps.input_value())
        page.get_by_text("ε_OSQP stays 2e-06", exact=False).first.wait_for(timeout=5_000)
        assert runner.params["mpc.eps"] == 2e-6, typed
    type_enter(eps, "0.2e-1")                  # valid, but above 0.01: the range is named
    page.locator(':text("refused: mpc.eps"):visible', has_text="0.02").first.wait_for(
        timeout=5_000)
    assert wait_for(lambda: eps.input_value() == "2e-06", 5.0)
    noise = number_box(page, "plant.noise", "Plant & command")
    type_enter(noise, "0.1, 0.2")
    assert wait_for(lambda: runner.params["plant.noise"] == (0.1, 0.2), 5.0)
    type_enter(noise, "0.1; 0.2")
    page.get_by_text("cannot read '0.1; 0.2' as two numbers", exact=False).first.wait_for(
        timeout=5_000)
    assert wait_for(lambda: noise.input_value() == "0.1, 0.2", 5.0)
    for key in ("mpc.eps", "plant.noise"):
        runner.set_param(key, SPEC_BY_KEY[key].default, source="test")
    assert dash.controls.settled()


# ---------------------------------------------------------------------- 4. Reset in a lesson
def leave_lesson(runner: Runner, dash: Dashboard) -> None:
    """End a test that opened a lesson: paused at 1×, the paper preset, no lesson."""
    runner.pause()
    runner.set_speed(1.0)
    dash.session.load_preset("paper")
    assert wait_for(lambda: dash.lesson.view.lesson is None, 10.0)
    assert runner.wait_applied()


def test_4_reset_at_a_checkpoint_plays_the_step_again_and_15_the_line_reads(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, _ = served
    runner.set_speed(SPEED_FASTEST)
    try:
        dash.lesson.open(lessons.load("lesson_1_excitation"))
        dash.lesson.goto(3)                 # plays until full rank
        page.get_by_text(re.compile(r"paused at full rank of the history stack "
                                    r"\(t = \d+\.\d\d s\): press Next")).first.wait_for(
            timeout=30_000)
        assert page.get_by_text("paused at the history stack", exact=False).count() == 0
        page.get_by_role("button", name="Next", exact=True).click()   # step 4: until 10 s
        page.get_by_text("paused at t = 10.00 s", exact=False).first.wait_for(timeout=30_000)
        assert dash.lesson.view.t_reached == pytest.approx(10.0)
        page.get_by_role("button", name="Reset", exact=True).click()
        page.get_by_text("Step 4 of 5 · plays until t = 10.00 s", exact=False).first.wait_for(
            timeout=10_000)
        assert dash.lesson.view.status == "playing"
        page.get_by_role("button", name="Play", exact=True).click()
        assert wait_for(lambda: dash.lesson.view.status == "reached", 30.0)
        assert dash.lesson.view.t_reached == pytest.approx(10.0)   # paused at 10 s again
        assert wait_for(lambda: not runner.snapshot().playing, 5.0)
        assert runner.snapshot().t < 10.1
    finally:
        leave_lesson(runner, dash)


# ---------------------------------------------------------------------- 5. keyboard commands
def press(page: Any, key: str) -> None:
    """A key press on the page, not in a box (the status line has the focus)."""
    page.get_by_text(re.compile(r"^t = \d+\.\d{2} s")).first.click()
    page.keyboard.press(key)


def test_5_keyboard_commands_drive_the_run(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, _ = served
    runner.pause()
    runner.reset()
    assert runner.wait_applied()
    press(page, "s")                                        # Step
    assert wait_for(lambda: runner.snapshot().step == 1, 5.0)
    press(page, "Space")                                    # Play
    assert wait_for(lambda: runner.snapshot().playing, 5.0)
    press(page, "Space")                                    # Pause
    assert wait_for(lambda: not runner.snapshot().playing, 5.0)
    press(page, "e")                                        # Run to next event: full rank
    assert wait_for(lambda: not runner.snapshot().playing and runner.snapshot().t > 1.0, 20.0)
    press(page, "w")
    assert wait_for(lambda: dash.timeline.view.span is None, 5.0)
    press(page, "w")
    assert wait_for(lambda: dash.timeline.view.span == 20.0, 5.0)
    generation = runner.snapshot().generation
    press(page, "r")                                        # Reset
    assert wait_for(lambda: runner.snapshot().generation > generation, 5.0)
    assert runner.snapshot().t == 0.0
    # typing in a box is not a command
    box = number_box(page, "mpc.eps", "MPC")
    box.click()
    box.press("r")
    box.press("Space")
    assert not runner.snapshot().playing and runner.snapshot().generation == generation + 1
    box.press("Control+a")
    box.press_sequentially("1e-05")
    box.press("Enter")
    assert dash.controls.settled()
    # the palette lists them with their keys
    press(page, "Control+k")
    page.get_by_text("Run to next event", exact=True).last.wait_for(timeout=5_000)
    assert page.get_by_text("Previous step", exact=True).count() >= 1
    page.keyboard.press("Escape")
    # Space on a focused button (Pause, just clicked) is the command only, not a 2nd click
    page.get_by_role("button", name="Play", exact=True).click()
    assert wait_for(lambda: runner.snapshot().playing, 5.0)
    page.keyboard.press("Space")
    assert wait_for(lambda: not runner.snapshot().playing, 5.0)
    time.sleep(0.5)
    assert not runner.snapshot().playing
    # Next and Back only in a lesson (the last test's lesson is closed by its UI thread)
    assert wait_for(lambda: dash.commands.handles["Next step"].disabled, 5.0)
    press(page, "n")
    assert dash.lesson.view.lesson is None
    runner.set_speed(SPEED_FASTEST)
    try:
        dash.lesson.open(lessons.load("lesson_1_excitation"))
        assert wait_for(lambda: not dash.commands.handles["Next step"].disabled, 5.0)
        runner.play()
        assert wait_for(lambda: dash.lesson.view.status == "reached", 30.0)
        next_button = page.get_by_role("button", name="Next", exact=True)
        assert wait_for(next_button.is_enabled, 5.0)     # the page knows Next is on
        press(page, "n")
        assert wait_for(lambda: dash.lesson.view.number == 2, 5.0)
        back_button = page.get_by_role("button", name="Back", exact=True)
        assert wait_for(back_button.is_enabled, 5.0)
        press(page, "b")
        assert wait_for(lambda: dash.lesson.view.number == 1, 5.0)
    finally:
        leave_lesson(runner, dash)


# ---------------------------------------------------------------------- 6. log sliders
def open_folder(page: Any, name: str) -> None:
    folder = page.locator("form").get_by_text(name, exact=True).first
    folder.scroll_into_view_if_needed()
    folder.click()


def test_6_log_sliders_show_no_exponent_box_and_their_labels_do_not_overlap(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    _, dash, _ = served
    logs = [c for c in dash.controls.controls.values() if c.spec.log and c.spec.slider]
    assert {c.spec.key for c in logs} >= {"switch.eps_tol", "adaptive.kappa"}
    for viewport in (LAPTOP, {"width": 1280, "height": 720}):
        page.set_viewport_size(viewport)
        for group in sorted({c.spec.group for c in logs}):
            first = next(c for c in logs if c.spec.group == group)
            if not helpers.labelled_input(page, control_label(first.spec)).is_visible():
                open_folder(page, group)
        for control in logs:
            label = str(control.handles[1].label)
            found = page.evaluate("""(label) => {
                const l = [...document.querySelectorAll('label')]
                    .find(e => e.textContent.trim() === label);
                const root = document.getElementById(l.getAttribute('for'));
                const box = root.parentElement.querySelector('.mantine-NumberInput-root');
                const labels = [...root.querySelectorAll('.mantine-Slider-markLabel')]
                    .map(e => e.getBoundingClientRect())
                    .map(r => [r.left, r.right, r.width]);
                return {box: box ? box.getBoundingClientRect().width : 0, labels};
            }""", label)
            assert found["box"] == 0, label            # the exponent box is not shown
            spans = sorted(found["labels"])
            assert len(spans) >= 2 and all(w > 0 for _, _, w in spans), (label, spans)
            for (_, right, _), (left, _, _) in itertools.pairwise(spans):
                assert right <= left + 1, (label, viewport, spans)
        # the value is in the number box above the slider
        eps = helpers.labelled_input(page, control_label(SPEC_BY_KEY["switch.eps_tol"]))
        assert eps.input_value() == "0.03"
    page.set_viewport_size(LAPTOP)


# ---------------------------------------------------------------------- 9. one vocabulary
def test_9_the_modified_line_revert_and_events_name_the_symbol_first(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, _, seen = served
    runner.pause()
    runner.reset()
    assert runner.wait_applied()
    box = number_box(page, "limits.p_max", "Limits")
    type_enter(box, "40")
    assert wait_for(lambda: runner.params["limits.p_max"] == 40.0, 5.0)
    page.get_by_text("p_max (limits.p_max) 80 → 40", exact=True).wait_for(timeout=5_000)
    runner.step()
    assert runner.wait_applied()
    page.get_by_text("p_max (limits.p_max): 80 → 40 (dashboard)", exact=False).first.wait_for(
        timeout=15_000)
    # the recording's event text keeps its contract: the key only
    assert "limits.p_max: 80 -> 40 (dashboard)" in [e.text for r in seen for e in r.events]
    modified = helpers.labelled_input(page, "Modified")
    assert modified.input_value() == "p_max (limits.p_max)"
    assert page.get_by_text("limits.p_max 80 → 40", exact=True).count() == 0
    page.get_by_role("button", name="Revert", exact=True).click()
    assert wait_for(lambda: runner.params["limits.p_max"] == 80.0, 5.0)
    page.get_by_text("reverted p_max (limits.p_max) 40 → 80", exact=False).first.wait_for(
        timeout=5_000)


# ---------------------------------------------------------------------- 13. Record after the end
def test_13_record_ticked_after_the_end_records_the_next_run_to_the_named_file(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any,
        record_dir: Path) -> None:
    from clmpc_app.outputs.recording.reader import load_recording

    runner, dash, _ = served
    run_to_end(runner)
    target = record_dir / "after-end.rrd"
    name = helpers.labelled_input(page, "Recording file")
    if not name.is_visible():
        page.get_by_text("Save & record", exact=True).first.click()
    name.fill(str(target))
    assert wait_for(lambda: dash.panel.recording.record_file.value == str(target), 5.0)
    page.get_by_text("Record", exact=True).last.click()            # the checkbox
    page.get_by_text("starts with the next run", exact=False).first.wait_for(timeout=5_000)
    assert dash.panel.recording.armed == target
    assert not target.exists()                # nothing is written for the ended run
    generation = runner.snapshot().generation
    press(page, "Space")                      # Play restarts the run at t = 0
    # the new run, not the ended one (Play is on before its rebuild, with t still 60 s)
    assert wait_for(lambda: (s := runner.snapshot()).generation > generation and s.playing
                    and 0.5 < s.t < 30.0, 10.0)
    runner.pause()
    record = helpers.labelled_input(page, "Record")
    record.uncheck(timeout=10_000)             # stop (Playwright checks that it took)
    view = dash.panel.recording           # the view's state, not the (overwritable) line
    assert wait_for(lambda: view.recorder is None and not view.record.value
                    and view.armed is None, 20.0)
    assert not view.failure
    assert sorted(p.name for p in record_dir.iterdir()) == ["after-end.rrd"]
    loaded = load_recording(target)
    assert loaded.scalar_entities                     # the run's samples are in it
    assert min(e.t for e in loaded.events()) == 0.0   # from t = 0


# ---------------------------------------------------------------------- 14. presets
def choose(page: Any, dropdown: str, option: str) -> None:
    helpers.labelled_input(page, dropdown).click()
    page.get_by_role("option", name=option, exact=True).click()


def test_14_a_preset_load_over_unsaved_edits_asks_and_a_saved_preset_describes_itself(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, _ = served
    runner.pause()
    box = number_box(page, "limits.p_max", "Limits")
    type_enter(box, "40")
    assert wait_for(lambda: runner.params["limits.p_max"] == 40.0, 5.0)
    choose(page, "Preset", "chirp")
    dialog = page.get_by_role("dialog")
    dialog.get_by_text("p_max (limits.p_max) 80 → 40", exact=False).wait_for(timeout=5_000)
    assert runner.params["name"] == "paper" and runner.params["limits.p_max"] == 40.0
    dialog.get_by_role("button", name="Keep my changes").click()
    page.get_by_text("kept your changes; preset 'chirp' not loaded", exact=False).first \
        .wait_for(timeout=5_000)
    assert runner.params["limits.p_max"] == 40.0
    assert helpers.labelled_input(page, "Preset").input_value() == "paper"
    choose(page, "Preset", "chirp")
    page.get_by_role("dialog").get_by_role("button", name="Load chirp").click()
    assert wait_for(lambda: runner.params["name"] == "chirp", 10.0)
    assert runner.params["limits.p_max"] == 80.0
    assert wait_for(lambda: page.get_by_role("dialog").count() == 0, 5.0)
    choose(page, "Preset", "paper")                   # nothing modified: no question
    assert wait_for(lambda: runner.params["name"] == "paper", 10.0)
    # a saved preset describes its own values, not the preset it came from
    type_enter(box, "45")
    assert wait_for(lambda: runner.params["limits.p_max"] == 45.0, 5.0)
    path = dash.panel.presets.save_preset("polish-22")
    assert path is not None
    saved = presets.load("polish-22")
    assert saved["description"] == ("Saved in the dashboard from preset 'paper', with "
                                    "p_max (limits.p_max) 80 → 45.")
    path = dash.panel.presets.save_preset("polish-22b", description="My faster bound")
    assert path is not None and presets.load("polish-22b")["description"] == \
        "My faster bound"
    dash.session.load_preset("paper")
    assert runner.wait_applied()


# ---------------------------------------------------------------------- 15. texts
def test_15_the_badge_and_the_summary_say_the_switch_together(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    """The browser watches itself (a MutationObserver): never "● MPC" beside "switches:
    none yet"."""
    runner, _, _ = served
    runner.pause()
    runner.reset()
    assert runner.wait_applied()
    page.evaluate("""() => {
        window.__lag = 0; window.__mpc = false;
        const check = () => {
            const text = document.body.innerText;
            if (text.includes('● MPC')) {
                window.__mpc = true;
                if (text.includes('switches: none yet')) window.__lag += 1;
            }
        };
        new MutationObserver(check).observe(document.body,
            {subtree: true, childList: true, characterData: true});
    }""")
    runner.set_speed(10.0)
    runner.play()
    try:
        assert wait_for(lambda: page.evaluate("window.__mpc"), 30.0)
        runner.pause()
        assert page.evaluate("window.__lag") == 0
    finally:
        runner.pause()
        runner.set_speed(1.0)


# ---------------------------------------------------------------------- 11. toasts
def test_11_notifications_do_not_pile_up(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    _, dash, _ = served
    # viser's own "Software WebGL" warning is the browser's, not ours
    toasts = page.locator(".mantine-Notification-root").filter(has_not_text="WebGL")
    for i in range(5):            # five switches at 5×, each past the per-title rate limit
        dash.panel.messages.notify_all("Switch to MPC", f"switch number {i}", "orange",
                                       min_interval=0.0)
    page.get_by_text("switch number 4", exact=True).wait_for(timeout=5_000)
    assert wait_for(lambda: page.get_by_text("Switch to MPC", exact=True).count() == 1, 5.0)
    for title in ("Switch back to adaptive", "Plant change", "End of the run"):
        dash.panel.messages.notify_all(title, f"{title} body", "blue", min_interval=0.0)
    page.get_by_text("End of the run body", exact=True).wait_for(timeout=5_000)
    assert wait_for(lambda: toasts.count() <= 3, 5.0), toasts.count()
    assert page.get_by_text("switch number 4", exact=True).count() == 0   # the oldest went


# ---------------------------------------------------------------------- 12. figures
def test_12_the_figures_include_the_compared_runs(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any, tmp_path: Path) -> None:
    import zipfile

    runner, _, _ = served
    runner.pause()
    runner.set_compared(["clmrac"])
    try:
        runner.reset()
        assert runner.wait_applied()
        runner.set_speed(SPEED_FASTEST)
        runner.play()
        assert wait_for(lambda: runner.snapshot().t > 8.0, 30.0)
        runner.pause()
        runner.set_speed(1.0)
        with page.expect_download(timeout=60_000) as info:
            page.get_by_role("button", name="Figures").click()
        path = tmp_path / info.value.suggested_filename
        info.value.save_as(path)
        with zipfile.ZipFile(path) as z:
            index = next(n for n in z.namelist() if n.endswith("index.html"))
            text = z.read(index).decode()
        assert "clmrac" in text and "Compared: clmrac" in text
    finally:
        runner.set_compared([])
        runner.pause()
        runner.set_speed(1.0)


# ---------------------------------------------------------------------- 8. console errors
def test_8_no_update_reaches_a_removed_component(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    """Resets, lesson steps, preset loads and compare changes while playing: the browser
    never logs "Tried to update non-existent component"."""
    runner, dash, _ = served
    logged: list[str] = []
    page.on("console", lambda msg: logged.append(msg.text))
    runner.set_speed(5.0)
    runner.play()
    try:
        for round_ in range(2):
            time.sleep(0.6)
            page.get_by_role("button", name="Reset", exact=True).click()
            time.sleep(0.6)
            runner.set_compared(["clmrac"] if round_ == 0 else ["mrac", "clmrac"])
            time.sleep(0.6)
            dash.session.load_preset("chirp")
            time.sleep(0.6)
            runner.set_compared([])
            time.sleep(0.6)
            dash.lesson.open(lessons.load("lesson_3_switch"))
            runner.play()
            time.sleep(0.6)
            dash.lesson.next()
            time.sleep(0.6)
            dash.lesson.back()
            time.sleep(0.6)
            dash.session.load_preset("paper")
            runner.play()
        time.sleep(1.5)
    finally:
        runner.pause()
        runner.set_speed(1.0)
        runner.set_compared([])
        dash.session.load_preset("paper")
        assert runner.wait_applied()
    bad = [m for m in logged if "Tried to update non-existent" in m]
    assert not bad, (len(bad), bad[:3])


# ---------------------------------------------------------------------- 2. the Stack tab's chart
def x_range(page: Any, handle: Any) -> tuple[float, float] | None:
    """The x range the browser's uPlot draws for the chart of ``handle``."""
    got = page.evaluate("""(uuid) => {
        const tp = window.__viserTestpoints?.uplots?.[uuid];
        if (!tp) return null;
        const x = tp.chart.scales.x;
        return [x.min, x.max];
    }""", handle._impl.uuid)
    return None if got is None or got[0] is None else (float(got[0]), float(got[1]))


def test_2_the_stack_rate_chart_shows_the_run_after_a_reset_while_hidden(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, _ = served
    page.get_by_role("tab", name="Stack").click()
    runner.set_speed(10.0)
    try:
        runner.play()                          # the rate chart rescales while it is shown
        assert wait_for(lambda: runner.snapshot().t > 40.0, 30.0)
        page.get_by_role("tab", name="Plots").click()
        runner.set_speed(5.0)
        page.get_by_role("button", name="Reset", exact=True).click()   # Stack tab hidden
        assert wait_for(lambda: runner.snapshot().t < 40.0, 10.0)      # the Reset is in
        runner.play()                # again: on a loaded machine the run may have ended first
        assert wait_for(lambda: runner.snapshot().t > 10.0, 30.0)
        runner.pause()
        t = runner.snapshot().t
        page.get_by_role("tab", name="Stack").click()
        time.sleep(1.0)

        def right() -> bool:
            got = x_range(page, dash.inspector.rate)
            return got is not None and got[0] >= -0.5 and got[1] <= t + 0.5 and \
                got[1] - got[0] >= 0.8 * min(t, dash.inspector.rate_window_s)

        assert wait_for(right, 10.0), (x_range(page, dash.inspector.rate), t)
        page.get_by_role("tab", name="Plots").click()
        for chart in dash.charts.fast:                 # and the Plots tab's charts
            assert wait_for(lambda chart=chart: (r := x_range(page, chart.handle)) is not None
                            and r[1] <= t + 1.0 and r[1] - r[0] >= 0.8 * min(t, 20.0),
                            10.0), (chart.spec[0], x_range(page, chart.handle), t)
    finally:
        runner.pause()
        runner.set_speed(1.0)


# ---------------------------------------------------------------------- 7. axes
def chart_geometry(page: Any, handle: Any) -> dict[str, Any] | None:
    """What uPlot drew for ``handle``: the plot area and each axis' label and tick values."""
    return page.evaluate("""(uuid) => {
        const tp = window.__viserTestpoints?.uplots?.[uuid];
        if (!tp) return null;
        const u = tp.chart;
        return {left: u.bbox.left, width: u.bbox.width,
                axes: u.axes.map(a => ({label: a.label ?? null,
                                        values: (a._values ?? []).filter(v => v !== null)
                                                                  .map(String)}))};
    }""", handle._impl.uuid)


def test_7_the_axes_have_scales_units_and_line_up(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, _ = served
    page.get_by_role("tab", name="Plots").click()
    for viewport in (LAPTOP, {"width": 1280, "height": 720}, {"width": 1920, "height": 1080}):
        page.set_viewport_size(viewport)
        run_to_end(runner)                       # the Input chart's range: ±800 deg/s²
        time.sleep(1.0)
        geo = [chart_geometry(page, c.handle) for c in dash.charts.fast]
        assert all(g is not None for g in geo)
        for chart, g in zip(dash.charts.fast, geo, strict=True):
            left = g["axes"][1]
            assert len(left["values"]) >= 3, (chart.spec[0], viewport, left)
        assert geo[2]["axes"][2]["label"] == "ν plan [deg/s²]"
        assert len({round(g["left"]) for g in geo}) == 1, geo         # the time axes
        assert len({round(g["width"]) for g in geo}) == 1, geo        # line up
    page.set_viewport_size(LAPTOP)


# ---------------------------------------------------------------------- 10. layout
def test_10_a_lesson_keeps_play_above_the_fold_and_the_view_is_named(
        served: tuple[Runner, Dashboard, list[StepRecord]], page: Any) -> None:
    runner, dash, _ = served
    page.set_viewport_size(LAPTOP)
    try:
        dash.lesson.open(lessons.load("lesson_1_excitation"))
        page.get_by_text("Step 1 of 5", exact=False).first.wait_for(timeout=10_000)
        for name in ("Play", "Reset"):
            box = page.get_by_role("button", name=name, exact=True).bounding_box()
            assert box is not None and box["y"] + box["height"] <= LAPTOP["height"], name
        status = page.get_by_text(re.compile(r"^t = \d+\.\d{2} s")).first.bounding_box()
        assert status is not None and status["y"] >= 0
    finally:
        dash.session.load_preset("paper")
        assert wait_for(lambda: dash.lesson.view.lesson is None, 10.0)
    # the glossary under the learning summary and on the Stack tab
    shown_folder = ':text-is("What these mean"):visible'
    page.locator(shown_folder).first.click()           # under the learning summary
    page.locator(':text("Smallest singular value of Z"):visible').first.wait_for(
        timeout=5_000)
    page.get_by_role("tab", name="Stack").click()
    page.locator(shown_folder).first.click()           # on the Stack tab
    page.locator(':text("Convergence rate the theory predicts"):visible').first.wait_for(
        timeout=5_000)
    page.get_by_role("tab", name="Plots").click()
    page.get_by_role("button", name="Whole run").click()
    page.get_by_text("View: whole", exact=True).wait_for(timeout=5_000)
    page.get_by_role("button", name="Last 20 s").click()
    page.get_by_text("View: 20 s", exact=True).wait_for(timeout=5_000)
    assert runner.snapshot().t >= 0.0
